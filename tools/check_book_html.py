"""Check that a built HTML book reads as a book (run by ``make book`` after the build).

Fails (exit status 1, one line per problem) on, in each page's ``<main>``:

* an image that is not inside a ``<figure>`` whose caption carries a number ("Fig. 2.1");
* an image or a table wider than the text column (a width budget, below);
* a link to a page or an anchor that does not exist, and "chapter N" written as text where no
  chapter has the number N;
* words from the development process ("done-when", "(READY)", "issue 5", "engineer", "TODO").

Tables without a numbered caption are listed as warnings (they do not fail).

**In a browser** (``--browser``, the default when a ``chromium`` is on the PATH): each page is
loaded in headless Chromium at a 1440 x 900 window with every folded cell opened, and an
element overflows when it reaches past the text column or scrolls sideways: display equations,
tables, figures and cell outputs fail; code cells that scroll are counted (``--stats``).

**Width budget** (always; the only check where no browser is installed): widths are
estimated from the HTML. The theme's text column is about ``COLUMN_PX`` = 700 px wide (a 1440 px
window; measured on the built pages: figures are shrunk to 676-700 px). An image is drawn at its
intrinsic pixel width and shrunk to the column; shrinking it by more than ``1 / IMAGE_SLACK``
makes its text unreadable, so an image may be at most ``IMAGE_SLACK * COLUMN_PX`` = 840 px wide
(``FULL_WIDTH_PX`` for a figure of class ``full-width``, which extends into the margin). A table
cannot be narrower than the sum over its columns of its longest unbreakable word (text wraps
only at spaces) at ``CHAR_PX`` per character plus ``CELL_PAD_PX`` of padding; a table whose
narrowest layout is wider than the column overflows it. The estimate is a lower bound: it never
fails a table that fits.

Usage: ``python tools/check_book_html.py book/_build/html [--stats] [--browser|--no-browser]``;
``--stats`` also prints, per page, prose lines, shown and folded code lines, captioned figures,
code lines over 88 characters and, with a browser, code cells that scroll sideways.
"""
from __future__ import annotations

import argparse
import math
import json
import re
import shutil
import struct
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urlsplit

from bs4 import BeautifulSoup, Tag

COLUMN_PX = 700
IMAGE_SLACK = 1.2
FULL_WIDTH_PX = 1150
CHAR_PX = 8.0
CELL_PAD_PX = 16.0
CODE_LINE_CHARS = 88
PROSE_LINE_CHARS = 90

PROCESS_WORDS = re.compile(
    r"\bdone[- ]when\b|\(READY\)|\bissues?\s*#?\s*\d+\b|\bengineers?\b|\bTODO\b",
    re.IGNORECASE,
)
CHAPTER_TEXT = re.compile(
    r"\bchapters?\s+(\d+)(?:\s*(?:[-\u2013\u2014]|and|to|,)\s*(\d+))?", re.IGNORECASE
)
NOT_A_PAGE = {"genindex.html", "search.html", "py-modindex.html"}


@dataclass
class PageStats:
    page: str
    prose_lines: int = 0
    code_lines_shown: int = 0
    code_lines_folded: int = 0
    figures: int = 0
    figures_captioned: int = 0
    tables: int = 0
    tables_captioned: int = 0
    cells: int = 0
    cells_long_lines: int = 0
    outputs_long_lines: int = 0
    code_scrolls: int | None = None


@dataclass
class Report:
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    stats: list[PageStats] = field(default_factory=list)


# ---------------------------------------------------------------- image sizes
def image_width_px(path: Path) -> int | None:
    """Intrinsic width [px] of a PNG, JPEG, GIF or SVG file; None if it cannot be read."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
        return struct.unpack(">I", data[16:20])[0]
    if data[:6] in (b"GIF87a", b"GIF89a"):
        return struct.unpack("<H", data[6:8])[0]
    if data[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(data):
            if data[i] != 0xFF:
                i += 1
                continue
            marker = data[i + 1]
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                return struct.unpack(">H", data[i + 7:i + 9])[0]
            i += 2 + struct.unpack(">H", data[i + 2:i + 4])[0]
        return None
    if path.suffix.lower() == ".svg":
        head = data[:4000].decode("utf-8", "replace")
        m = re.search(r"<svg[^>]*\swidth=\"([\d.]+)(px|pt)?\"", head)
        if m:
            return round(float(m.group(1)) * (4 / 3 if m.group(2) == "pt" else 1))
    return None


# ---------------------------------------------------------------- widths
def _token_chars(text: str) -> int:
    """Characters of the longest unbreakable run in ``text`` (math source shortened)."""
    text = re.sub(r"\\[a-zA-Z]+", "x", text)          # \alpha -> one glyph
    text = re.sub(r"[{}^_$]|\\[()\[\]]", "", text)
    return max((len(t) for t in text.split()), default=0)


def table_min_width_px(table: Tag) -> float:
    """Lower bound of a table's rendered width [px] (see the module docstring)."""
    widths: list[float] = []
    for row in table.find_all("tr"):
        col = 0
        for cell in row.find_all(["td", "th"], recursive=False):
            span = int(cell.get("colspan", 1) or 1)
            w = _token_chars(cell.get_text(" ")) * CHAR_PX + CELL_PAD_PX
            per = w / span
            for k in range(col, col + span):
                if k >= len(widths):
                    widths.append(0.0)
                widths[k] = max(widths[k], per)
            col += span
    return sum(widths)


def _classes(tag: Tag) -> set[str]:
    out: set[str] = set()
    for parent in [tag, *tag.parents]:
        if isinstance(parent, Tag):
            out.update(parent.get("class") or [])
    return out


# ---------------------------------------------------------------- the checks
def chapter_numbers(root: Path) -> set[int]:
    """Numbers the built book gives its chapters (from each page's numbered title)."""
    numbers: set[int] = set()
    for path in root.glob("*.html"):
        soup = BeautifulSoup(path.read_text(encoding="utf-8", errors="replace"), "html.parser")
        for h1 in soup.select("main h1"):      # the theme may add an unnumbered title too
            m = re.match(r"\s*(\d+)\.?\s", h1.get_text(" "))
            if m:
                numbers.add(int(m.group(1)))
                break
    return numbers


def _ids(root: Path, cache: dict[Path, set[str]], page: Path) -> set[str] | None:
    if page not in cache:
        if not page.exists():
            return None
        soup = BeautifulSoup(page.read_text(encoding="utf-8", errors="replace"), "html.parser")
        cache[page] = {t["id"] for t in soup.find_all(id=True)} | {
            t["name"] for t in soup.find_all("a", attrs={"name": True})}
    return cache[page]


def check_page(root: Path, path: Path, chapters: set[int],
               id_cache: dict[Path, set[str]], report: Report) -> None:
    rel = path.relative_to(root).as_posix()
    soup = BeautifulSoup(path.read_text(encoding="utf-8", errors="replace"), "html.parser")
    main = soup.find("main")
    if main is None:
        return
    st = PageStats(rel)

    def problem(msg: str) -> None:
        report.problems.append(f"{rel}: {msg}")

    # figures
    for img in main.find_all("img"):
        st.figures += 1
        fig = img.find_parent("figure")
        number = fig.select_one("figcaption .caption-number") if fig else None
        src = img.get("src", "")
        if number is None:
            problem(f"image {src!r} has no numbered caption (use {{glue:figure}} with :name:)")
        else:
            st.figures_captioned += 1
        if urlsplit(src).scheme or src.startswith("data:"):
            continue
        width = image_width_px((path.parent / unquote(src)).resolve())
        budget = FULL_WIDTH_PX if "full-width" in _classes(img) else IMAGE_SLACK * COLUMN_PX
        if width is not None and width > budget:
            label = number.get_text(" ", strip=True) if number else src
            problem(f"image {label} is {width} px wide, over the {budget:.0f} px budget "
                    f"(figsize width <= 7 in, or a grid of panels)")

    # tables
    for table in main.find_all("table"):
        st.tables += 1
        cap = table.find("caption")
        number = cap.select_one(".caption-number") if cap else None
        fig_number = table.find_parent("figure")
        if number is None and fig_number is None:
            report.warnings.append(f"{rel}: a table without a numbered caption "
                                   f"({table.get_text(' ', strip=True)[:60]!r})")
        else:
            st.tables_captioned += 1
        width = table_min_width_px(table)
        budget = FULL_WIDTH_PX if "full-width" in _classes(table) else COLUMN_PX
        if width > budget:
            label = number.get_text(" ", strip=True) if number else "a table"
            problem(f"{label} needs at least {width:.0f} px, over the {budget} px column "
                    f"({len(table.find('tr').find_all(['td', 'th']))} columns)")

    # links
    for a in main.find_all("a", href=True):
        href = a["href"]
        parts = urlsplit(href)
        if parts.scheme or href.startswith(("mailto:", "//")):
            continue
        target = path if not parts.path else (path.parent / unquote(parts.path)).resolve()
        if target.suffix != ".html":
            if parts.path and not target.exists():
                problem(f"link to missing file {href!r}")
            continue
        ids = _ids(root, id_cache, target)
        if ids is None:
            problem(f"link to missing page {href!r} ({a.get_text(' ', strip=True)!r})")
        elif parts.fragment and unquote(parts.fragment) not in ids:
            problem(f"link to missing anchor {href!r}")

    # text: chapter numbers and process words (the whole main, code included)
    text = main.get_text(" ")
    for m in CHAPTER_TEXT.finditer(text):
        for g in m.groups():
            if g is not None and int(g) not in chapters:
                problem(f"{m.group(0)!r}: no chapter has the number {g}")
    for m in PROCESS_WORDS.finditer(text):
        ctx = text[max(0, m.start() - 30):m.end() + 30].replace("\n", " ")
        problem(f"process word {m.group(0)!r} on the page: ...{ctx}...")

    # statistics
    for cell in main.select("div.cell"):
        st.cells += 1
        for pre in cell.select("div.cell_input pre"):
            lines = pre.get_text().rstrip("\n").split("\n")
            if pre.find_parent("details") is not None:
                st.code_lines_folded += len(lines)
            else:
                st.code_lines_shown += len(lines)
            if any(len(x) > CODE_LINE_CHARS for x in lines):
                st.cells_long_lines += 1
        for pre in cell.select("div.cell_output pre"):
            if any(len(x) > CODE_LINE_CHARS for x in pre.get_text().split("\n")):
                st.outputs_long_lines += 1
    for el in main.find_all(["p", "li", "dt", "dd"]):
        if (el.find_parent("div", class_="cell") is not None or el.find(["p", "li"])
                or el.find_parent(["table", "figure"]) is not None):
            continue                            # prose: not code, tables or captions
        words = el.get_text(" ", strip=True)
        if words:
            st.prose_lines += math.ceil(len(words) / PROSE_LINE_CHARS)
    report.stats.append(st)


# ---------------------------------------------------------------- in a browser
BROWSER_WINDOW = (1440, 900)
_PROBE = """<script>
window.addEventListener('load', function () { setTimeout(function () {
  document.querySelectorAll('details').forEach(function (d) { d.open = true; });
  setTimeout(function () {
    var main = document.querySelector('main article') || document.querySelector('main');
    var col = main.getBoundingClientRect(), out = [];
    var sel = 'figure, img, table, .pst-scrollable-table-container, div.math, '
            + 'div.cell_output pre, div.output pre, div.cell_input pre';
    main.querySelectorAll(sel).forEach(function (el) {
      var r = el.getBoundingClientRect();
      if (r.width === 0) return;
      if (el.matches('table') && el.closest('.pst-scrollable-table-container')) return;
      var scroll = el.scrollWidth - el.clientWidth, past = r.right - col.right;
      if (scroll > 2 || past > 2) {
        var kind = el.closest('div.cell_input') ? 'code' :
                   el.closest('div.cell_output, div.output') ? 'output' :
                   el.matches('div.math') ? 'equation' :
                   el.matches('figure, img') ? 'figure' : 'table';
        var cap = el.closest('figure, table') || el.querySelector('table');
        cap = cap && cap.querySelector('.caption-number');
        out.push({kind: kind, scroll: scroll, past: Math.round(past),
                  label: cap ? cap.textContent.trim() : (el.textContent || '').trim().slice(0, 50)});
      }
    });
    document.body.setAttribute('data-overflow',
                               JSON.stringify({column: Math.round(col.width), items: out}));
  }, 1500);
}, 3000); });
</script>"""


def find_browser() -> str | None:
    """A headless-capable Chromium on the PATH, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    return None


def browser_overflows(root: Path, pages: list[Path], browser: str) -> dict[str, dict]:
    """Lay each page out in headless Chromium; ``{page: {"column": px, "items": [...]}}``.

    The pages are copied with a probe script added (the build is not touched). A page whose
    probe did not report (a crash, a timeout) maps to ``{"error": ...}``.
    """
    from concurrent.futures import ThreadPoolExecutor
    from html import unescape

    def lay_out(target: Path) -> dict:
        cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu",
               f"--window-size={BROWSER_WINDOW[0]},{BROWSER_WINDOW[1]}",
               "--virtual-time-budget=20000", "--dump-dom", target.as_uri()]
        try:
            dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120).stdout
        except subprocess.TimeoutExpired:
            return {"error": "timed out"}
        m = re.search(r'data-overflow="([^"]*)"', dom)
        return json.loads(unescape(m.group(1))) if m else {"error": "no layout reported"}

    with tempfile.TemporaryDirectory(prefix="book-html-") as tmp:
        copy = Path(tmp) / "html"
        shutil.copytree(root, copy)
        targets = {}
        for page in pages:
            rel = page.relative_to(root).as_posix()
            text = (copy / rel).read_text(encoding="utf-8", errors="replace")
            if "<main" not in text:          # a redirect (index.html), not a page
                continue
            (copy / rel).write_text(text.replace("</body>", _PROBE + "</body>"),
                                    encoding="utf-8")
            targets[rel] = copy / rel
        with ThreadPoolExecutor(max_workers=2) as pool:
            laid_out = pool.map(lay_out, targets.values())
            return dict(zip(targets, laid_out))


def check_book(root: Path, browser: str | None = None) -> Report:
    report = Report()
    chapters = chapter_numbers(root)
    id_cache: dict[Path, set[str]] = {}
    pages = [p for p in sorted(root.glob("*.html")) if p.name not in NOT_A_PAGE]
    for path in pages:
        check_page(root, path, chapters, id_cache, report)
    if browser:
        laid_out = browser_overflows(root, pages, browser)
        by_page = {s.page: s for s in report.stats}
        for page, res in laid_out.items():
            if "error" in res:
                report.problems.append(f"{page}: the browser check failed ({res['error']})")
                continue
            items = res["items"]
            if page in by_page:
                by_page[page].code_scrolls = sum(i["kind"] == "code" for i in items)
            for it in items:
                if it["kind"] == "code":
                    continue
                report.problems.append(
                    f"{page}: {it['kind']} {it['label']!r} overflows the {res['column']} px "
                    f"column in the browser (scrolls {it['scroll']} px, reaches "
                    f"{it['past']} px past the column)")
    return report


def format_stats(stats: list[PageStats]) -> str:
    head = ("page", "prose", "code shown", "code folded", "figures", "captioned",
            "tables", "captioned", "cells", ">88 in", ">88 out", "code scrolls")
    rows = [head] + [(s.page, s.prose_lines, s.code_lines_shown, s.code_lines_folded,
                      s.figures, s.figures_captioned, s.tables, s.tables_captioned, s.cells,
                      s.cells_long_lines, s.outputs_long_lines,
                      "-" if s.code_scrolls is None else s.code_scrolls) for s in stats]
    w = [max(len(str(r[i])) for r in rows) for i in range(len(head))]
    return "\n".join("  ".join(str(v).rjust(w[i]) if i else str(v).ljust(w[i])
                               for i, v in enumerate(r)) for r in rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("html_root")
    ap.add_argument("--stats", action="store_true", help="print per-page measurements")
    ap.add_argument("--browser", dest="browser", action="store_true", default=None,
                    help="also lay the pages out in headless Chromium (default: if found)")
    ap.add_argument("--no-browser", dest="browser", action="store_false")
    args = ap.parse_args(argv)
    root = Path(args.html_root)
    if not list(root.glob("*.html")):
        print(f"no HTML found under {root}", file=sys.stderr)
        return 1
    browser = find_browser() if args.browser is not False else None
    if args.browser and browser is None:
        print("--browser: no chromium on the PATH", file=sys.stderr)
        return 1
    if browser is None:
        why = "--no-browser" if args.browser is False else "no headless Chromium on the PATH"
        print(f"{why}: widths checked by the width budget only")
    report = check_book(root, browser)
    if args.stats:
        print(format_stats(report.stats))
    for w in report.warnings:
        print("warning:", w)
    for p in report.problems:
        print("problem:", p)
    print(f"{len(report.problems)} problem(s), {len(report.warnings)} warning(s) in {root}")
    return 1 if report.problems else 0


if __name__ == "__main__":
    sys.exit(main())
