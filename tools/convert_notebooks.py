"""Convert every MyST notebook of the book to .ipynb in a scratch folder (for nbval).

Only files with a jupytext header (``kernelspec``) are notebooks; plain Markdown pages are
skipped. Usage: ``python tools/convert_notebooks.py BOOK_DIR OUT_DIR``
"""
from __future__ import annotations

import sys
from pathlib import Path

import jupytext


def is_notebook(path: Path) -> bool:
    head = path.read_text(encoding="utf-8").split("\n---", 1)[0]
    return path.read_text(encoding="utf-8").startswith("---") and "kernelspec" in head


def main(book: str, out: str) -> int:
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    for stale in out_dir.glob("*.md"):
        stale.unlink()
    n = 0
    for md in sorted(Path(book).glob("*.md")):
        if not is_notebook(md):
            continue
        nb = jupytext.read(md)
        jupytext.write(nb, out_dir / (md.stem + ".ipynb"))
        n += 1
    print(f"converted {n} notebook(s) into {out_dir}")
    if n == 0:
        print("no notebooks found", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
