"""Check that a built HTML book reads as a book (run by ``make book`` after the build).

Fails (exit status 1, one line per problem) on, in each page's ``<main>``:

* an image that is not inside a ``<figure>`` whose caption carries a number ("Fig. 2.1");
* an image or a table wider than the text column (a width budget, below);
* a link to a page or an anchor that does not exist, and "chapter N" written as text where no
  chapter has the number N;
* words from the development process ("done-when", "(READY)", "issue 5", "engineer", "TODO").

Tables without a numbered caption are listed as warnings (they do not fail).

**Width budget.** Headless Chromium is not installed here, so nothing is laid out; widths are
estimated from the HTML. The theme's text column is about ``COLUMN_PX`` = 700 px wide (a 1440 px
window; measured on the built pages: figures are shrunk to 676-700 px). An image is drawn at its
intrinsic pixel width and shrunk to the column; shrinking it by more than ``1 / IMAGE_SLACK``
makes its text unreadable, so an image may be at most ``IMAGE_SLACK * COLUMN_PX`` = 840 px wide
(``FULL_WIDTH_PX`` for a figure of class ``full-width``, which extends into the margin). A table
cannot be narrower than the sum over its columns of its longest unbreakable word (text wraps
only at spaces) at ``CHAR_PX`` per character plus ``CELL_PAD_PX`` of padding; a table whose
narrowest layout is wider than the column overflows it. The estimate is a lower bound: it never
fails a table that fits.

Usage: ``python tools/check_book_html.py book/_build/html [--stats]``; ``--stats`` also prints,
per page, prose lines, shown and folded code lines, captioned figures, long code lines.
"""
from __future__ import annotations

import argparse
import math
import re
import struct
import sys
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
        h1 = soup.select_one("main h1")
        if h1 is None:
            continue
        m = re.match(r"\s*(\d+)\.?\s", h1.get_text(" "))
        if m:
            numbers.add(int(m.group(1)))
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
        if el.find_parent("div", class_="cell") is not None or el.find(["p", "li"]):
            continue
        words = el.get_text(" ", strip=True)
        if words:
            st.prose_lines += math.ceil(len(words) / PROSE_LINE_CHARS)
    report.stats.append(st)


def check_book(root: Path) -> Report:
    report = Report()
    chapters = chapter_numbers(root)
    id_cache: dict[Path, set[str]] = {}
    for path in sorted(root.glob("*.html")):
        if path.name in NOT_A_PAGE:
            continue
        check_page(root, path, chapters, id_cache, report)
    return report


def format_stats(stats: list[PageStats]) -> str:
    head = ("page", "prose", "code shown", "code folded", "figures", "captioned",
            "tables", "captioned", "cells", ">88 in", ">88 out")
    rows = [head] + [(s.page, s.prose_lines, s.code_lines_shown, s.code_lines_folded,
                      s.figures, s.figures_captioned, s.tables, s.tables_captioned, s.cells,
                      s.cells_long_lines, s.outputs_long_lines) for s in stats]
    w = [max(len(str(r[i])) for r in rows) for i in range(len(head))]
    return "\n".join("  ".join(str(v).rjust(w[i]) if i else str(v).ljust(w[i])
                               for i, v in enumerate(r)) for r in rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("html_root")
    ap.add_argument("--stats", action="store_true", help="print per-page measurements")
    args = ap.parse_args(argv)
    root = Path(args.html_root)
    if not list(root.glob("*.html")):
        print(f"no HTML found under {root}", file=sys.stderr)
        return 1
    report = check_book(root)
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
