"""The chapters' MyST sources as jupytext reads them: no code cell silently lost.

A ``{table}`` caption with a backtick (e.g. a ``{numref}`` role) on the directive line makes
jupytext drop every later cell without a word (book/CONVENTIONS.md); the lost cells then run in
neither nbval nor the book, and the labels they define are missing. Chapter 7 lost one this
way. Here every ``{code-cell}`` fence of a source must arrive as a code cell.
"""
import re
from pathlib import Path

import jupytext
import pytest

BOOK = Path(__file__).resolve().parents[1] / "book"
CHAPTERS = sorted(p for p in BOOK.glob("*.md") if p.read_text().startswith("---\njupytext"))


@pytest.mark.parametrize("path", CHAPTERS, ids=lambda p: p.name)
def test_every_code_cell_survives_jupytext(path):
    text = path.read_text()
    fences = len(re.findall(r"(?m)^```\{code-cell\}", text))
    nb = jupytext.reads(text, fmt="md:myst")
    cells = sum(c.cell_type == "code" for c in nb.cells)
    assert cells == fences, f"{path.name}: {fences} code-cell fences, jupytext reads {cells}"


@pytest.mark.parametrize("path", sorted(BOOK.glob("*.md")), ids=lambda p: p.name)
def test_no_backtick_in_a_table_caption(path):
    bad = [(i + 1, line) for i, line in enumerate(path.read_text().splitlines())
           if re.match(r"^(`{3,}|:{3,})\{table\}", line) and "`" in line.split("}", 1)[1]]
    assert not bad, f"{path.name}: a backtick in a table caption (line {bad[0][0]})"
