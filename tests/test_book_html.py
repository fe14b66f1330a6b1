"""The book's HTML checker (tools/check_book_html.py) on small hand-written pages.

Each test writes a tiny "built book" (HTML as Sphinx and the book theme write it, with real
PNG/JPEG/SVG images) and asserts that the checker finds exactly the problem put there, and
nothing on the page that is right.
"""
from __future__ import annotations

import importlib.util
import re
import struct
import sys
import zlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("check_book_html",
                                               ROOT / "tools" / "check_book_html.py")
chk = importlib.util.module_from_spec(_spec)
sys.modules["check_book_html"] = chk            # dataclasses look their module up
_spec.loader.exec_module(chk)


def png_bytes(width: int, height: int = 4) -> bytes:
    """A valid grey PNG of the given size (written by hand, read by any viewer)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    raw = b"".join(b"\x00" + b"\x80" * width for _ in range(height))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height,
                                                             8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


FIGURE = """<figure class="align-default" id="fig-a">
<img alt="_images/{src}" src="_images/{src}" />
<figcaption><p><span class="caption-number">Fig. 1.{n} </span>
<span class="caption-text">Error [px] against time [s]. <strong>It falls.</strong></span></p>
</figcaption></figure>"""

TABLE = """<table class="table" id="tab-a"><caption><span class="caption-number">Table 1.1 </span>
<span class="caption-text">Errors.</span></caption><thead><tr>{head}</tr></thead>
<tbody><tr>{row}</tr></tbody></table>"""


def page(title: str, body: str) -> str:
    return (f"<html><head><title>{title}</title></head><body><nav>chapter 99 in the nav "
            f"is not checked</nav><main><article><section id='top'><h1>{title}</h1>"
            f"<span id='sec-x'></span>{body}"
            f"</section></article></main></body></html>")


@pytest.fixture
def book(tmp_path: Path):
    """A two-chapter book that passes; ``write(name, body)`` adds or replaces a page."""
    (tmp_path / "_images").mkdir()
    (tmp_path / "_images" / "small.png").write_bytes(png_bytes(640))
    (tmp_path / "_images" / "wide.png").write_bytes(png_bytes(1000))

    def write(name: str, body: str, title: str | None = None) -> None:
        (tmp_path / name).write_text(page(title or name, body), encoding="utf-8")

    write("01-a.html", FIGURE.format(src="small.png", n=1)
          + TABLE.format(head="<th>t [s]</th><th>error [px]</th>",
                         row="<td>1.0</td><td>0.25</td>")
          + "<p>As chapters 1 and 2 show, see <a href='02-b.html#sec-x'>there</a> and "
            "<a href='#fig-a'>Fig. 1.1</a>; engineering units; an issue with the sign.</p>",
          title="1. The first chapter")
    write("02-b.html", "<section id='sec-x'><h2>x</h2><p>Chapter 1 again.</p></section>",
          title="2. The second chapter")
    write("intro.html", "<p>What the book is. <a href='https://example.org'>out</a></p>",
          title="The book")
    write("genindex.html", "<p>issue 3 engineer (not a page of the book)</p>")
    return tmp_path, write


def problems(root: Path) -> list[str]:
    return chk.check_book(root).problems


def test_a_good_book_passes(book):
    root, _ = book
    report = chk.check_book(root)
    assert report.problems == [] and report.warnings == []
    assert chk.main([str(root)]) == 0
    by_page = {s.page: s for s in report.stats}
    assert by_page["01-a.html"].figures == by_page["01-a.html"].figures_captioned == 1
    assert chk.chapter_numbers(root) == {1, 2}


def test_image_without_numbered_caption_fails(book):
    root, write = book
    write("02-b.html", "<p><img src='_images/small.png'/></p>", title="2. B")
    assert len(problems(root)) == 1 and "no numbered caption" in problems(root)[0]
    write("02-b.html", "<figure><img src='_images/small.png'/><figcaption><p>words only</p>"
                       "</figcaption></figure>", title="2. B")
    assert len(problems(root)) == 1 and "no numbered caption" in problems(root)[0]
    assert chk.main([str(root)]) == 1


def test_wide_image_fails_unless_full_width(book):
    root, write = book
    write("02-b.html", FIGURE.format(src="wide.png", n=2), title="2. B")
    found = problems(root)
    assert len(found) == 1 and "1000 px wide" in found[0]
    write("02-b.html", "<div class='full-width'>" + FIGURE.format(src="wide.png", n=2)
          + "</div>", title="2. B")
    assert problems(root) == []


def test_image_width_read_from_png_jpeg_svg(tmp_path):
    (tmp_path / "a.png").write_bytes(png_bytes(777))
    assert chk.image_width_px(tmp_path / "a.png") == 777
    from PIL import Image                      # a JPEG written by a library, not by us
    Image.new("RGB", (913, 20)).save(tmp_path / "b.jpg")
    assert chk.image_width_px(tmp_path / "b.jpg") == 913
    (tmp_path / "c.svg").write_text('<?xml version="1.0"?>\n<svg xmlns="http://www.w3.org/'
                                    '2000/svg" width="432pt" height="10pt"></svg>')
    assert chk.image_width_px(tmp_path / "c.svg") == 576
    assert chk.image_width_px(tmp_path / "missing.png") is None


def test_wide_table_fails_and_wrapping_prose_table_does_not(book):
    root, write = book
    head = "".join(f"<th>error_component_{i}</th>" for i in range(8))
    row = "".join(f"<td>{1234.5678 * i:.4f}</td>" for i in range(8))
    write("02-b.html", TABLE.format(head=head, row=row), title="2. B")
    found = problems(root)
    assert len(found) == 1 and "Table 1.1 needs at least" in found[0] and "8 columns" in found[0]
    # the same width of text, but in words that wrap: fits
    words = " ".join(["short words wrap in a cell"] * 8)
    write("02-b.html", TABLE.format(head="<th>what</th><th>why</th>",
                                    row=f"<td>{words}</td><td>{words}</td>"), title="2. B")
    assert problems(root) == []


def test_table_min_width_is_the_sum_of_longest_words():
    from bs4 import BeautifulSoup
    t = BeautifulSoup("<table><tr><th>abc de</th><th>x</th></tr>"
                      "<tr><td>1.5</td><td>12345</td></tr></table>", "html.parser").table
    assert chk.table_min_width_px(t) == (3 + 5) * chk.CHAR_PX + 2 * chk.CELL_PAD_PX


def test_uncaptioned_table_is_a_warning_only(book):
    root, write = book
    write("02-b.html", "<table><tr><td>1</td></tr></table>", title="2. B")
    report = chk.check_book(root)
    assert report.problems == [] and len(report.warnings) == 1


def test_dead_links_fail(book):
    root, write = book
    write("02-b.html", "<p><a href='08-nmpc.html'>the NMPC</a>, "
                       "<a href='01-a.html#nowhere'>x</a>, <a href='#top'>ok</a></p>",
          title="2. B")
    found = problems(root)
    assert len(found) == 2
    assert any("missing page '08-nmpc.html'" in p for p in found)
    assert any("missing anchor '01-a.html#nowhere'" in p for p in found)


@pytest.mark.parametrize("text, bad", [
    ("see chapter 8", ["8"]),
    ("chapters 6–8 use it", ["6", "8"]),
    ("Chapter 2 and chapters 1-2", []),
])
def test_chapter_numbers_written_as_text_must_exist(book, text, bad):
    root, write = book
    write("02-b.html", f"<p>{text}</p>", title="2. B")
    found = problems(root)
    assert len(found) == len(bad)
    for number, p in zip(bad, found):
        assert f"no chapter has the number {number}" in p


@pytest.mark.parametrize("text", ["the done-when asks", "done when it halves",
                                  "Status (READY)", "by issue 5's criterion", "Issue 14",
                                  "engineer C wrote", "TODO: plot"])
def test_process_words_fail(book, text):
    root, write = book
    write("02-b.html", f"<div class='cell'><pre>{text}</pre></div>", title="2. B")
    found = problems(root)
    assert len(found) == 1 and "process word" in found[0]


def test_stats_count_shown_and_folded_code(book):
    root, write = book
    long = "x = " + "1 + " * 30 + "1"
    write("02-b.html", "<div class='cell'><div class='cell_input'><pre>a = 1\nb = 2</pre>"
                       "</div></div><div class='cell'><details class='hide'><summary>s"
                       f"</summary><div class='cell_input'><pre>{long}\nc</pre></div>"
                       "</details></div><p>" + "word " * 40 + "</p>", title="2. B")
    st = {s.page: s for s in chk.check_book(root).stats}["02-b.html"]
    assert (st.code_lines_shown, st.code_lines_folded, st.cells, st.cells_long_lines) \
        == (2, 2, 2, 1)
    assert st.prose_lines == 3                # 200 characters at 90 a line
    assert "02-b.html" in chk.format_stats([st])


@pytest.mark.skipif(chk.find_browser() is None, reason="no headless Chromium on the PATH")
def test_browser_finds_what_overflows_and_nothing_else(tmp_path):
    """Laid out by Chromium: a wide output and a wide table overflow; a short one does not."""
    style = ("<style>main article { width: 600px; } pre { overflow-x: auto; } "
             ".pst-scrollable-table-container { overflow-x: auto; }</style>")
    wide_row = "".join(f"<td>{'x' * 12}{i}</td>" for i in range(12))
    body = (f"<div class='cell'><div class='cell_output'><pre>{'y' * 300}</pre></div></div>"
            f"<div class='cell'><div class='cell_output'><pre>short</pre></div></div>"
            f"<div class='pst-scrollable-table-container'><table><caption>"
            f"<span class='caption-number'>Table 1.1 </span></caption><tr>{wide_row}</tr>"
            f"</table></div>"
            f"<div class='cell'><details><summary>s</summary><div class='cell_input'>"
            f"<pre>{'z' * 200}</pre></div></details></div>")
    page_html = page("1. A", body).replace("<head>", "<head>" + style)
    (tmp_path / "01-a.html").write_text(page_html, encoding="utf-8")
    (tmp_path / "index.html").write_text('<meta http-equiv="Refresh" content="0; url=01-a.html"'
                                         ' />', encoding="utf-8")
    report = chk.check_book(tmp_path, chk.find_browser())
    in_browser = [p for p in report.problems if "in the browser" in p]
    kinds = sorted(p.split(": ", 1)[1].split(" ", 1)[0] for p in in_browser)
    assert kinds == ["output", "table"], report.problems
    assert report.stats[0].code_scrolls == 1          # the folded code cell, opened


def test_every_cited_key_is_in_the_bibliography_and_entries_are_complete():
    """{cite} keys in the book's pages exist in references.bib; each entry names its work."""
    from pybtex.database import parse_file
    bib = parse_file(ROOT / "book" / "references.bib")
    cited = set()
    for md in sorted((ROOT / "book").glob("*.md")):
        if md.name == "CONVENTIONS.md":           # its examples cite a placeholder key
            continue
        for keys in re.findall(r"\{cite(?::[pt])?\}`([^`]+)`", md.read_text(encoding="utf-8")):
            cited |= {k.strip() for k in keys.split(",")}
    assert cited, "the book cites nothing"
    assert cited <= set(bib.entries), sorted(cited - set(bib.entries))
    for key, entry in bib.entries.items():
        assert entry.persons.get("author") and entry.fields.get("title"), key
        assert entry.fields.get("year") or entry.fields.get("howpublished"), key


def test_book_config_has_no_thebe_and_loads_the_bibliography():
    import yaml
    cfg = yaml.safe_load((ROOT / "book" / "_config.yml").read_text())
    extensions = cfg["sphinx"]["config"]["extensions"]
    assert "sphinx_thebe" not in extensions          # it declared THEBE_JS_URL twice a page
    assert {"sphinxcontrib.bibtex", "sphinx-mathjax-offline", "myst_nb"} <= set(extensions)
    assert cfg["bibtex_bibfiles"] == ["references.bib"]
    toc = yaml.safe_load((ROOT / "book" / "_toc.yml").read_text())
    numbered = [part.get("numbered") for part in toc["parts"]]
    assert numbered[:-1] and all(numbered[:-1]) and not numbered[-1]   # the appendix is not


def test_chapter_number_read_past_an_unnumbered_title(book):
    """The theme can put an unnumbered copy of the title before the numbered one (as the
    built book does): the chapter's number is still found."""
    root, write = book
    write("03-c.html", "<h1>3. The third chapter</h1><p>As chapter 3 says.</p>",
          title="The third chapter")
    assert chk.chapter_numbers(root) == {1, 2, 3}
    assert problems(root) == []
