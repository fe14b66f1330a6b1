"""Check that a built HTML book loads nothing from outside its own folder.

Every ``<script src>``, ``<link href>`` (stylesheets, fonts, preloads, icons), ``<img src>``,
``<iframe src>``, CSS ``url(...)`` and ``@import`` must be relative (or ``data:``). Links
the reader clicks (``<a href>``) may point anywhere. Exit status 1 lists each offender.

Usage: ``python tools/check_offline_html.py book/_build/html``
"""
from __future__ import annotations

import re
import sys
from html.parser import HTMLParser
from pathlib import Path

EXTERNAL = re.compile(r"^\s*(?:[a-zA-Z][a-zA-Z0-9+.-]*:)?//")
CSS_URL = re.compile(r"url\(\s*['\"]?([^'\")]+)['\"]?\s*\)|@import\s+['\"]([^'\"]+)['\"]")
LOADING = {("script", "src"), ("link", "href"), ("img", "src"), ("iframe", "src"),
           ("source", "src"), ("video", "src"), ("audio", "src"), ("embed", "src"),
           ("object", "data")}


def is_external(url: str) -> bool:
    return bool(EXTERNAL.match(url)) and not url.strip().startswith("data:")


class _Finder(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.found: list[str] = []
        self._in_style = False

    def handle_starttag(self, tag, attrs):
        d = dict(attrs)
        if tag == "link" and d.get("rel") in ("canonical",):
            return
        for (t, a) in LOADING:
            if t == tag and d.get(a) and is_external(d[a]):
                self.found.append(f"<{tag} {a}={d[a]!r}>")
        if d.get("style"):
            self.found += [f"style url {u}" for u in css_urls(d["style"]) if is_external(u)]
        self._in_style = tag == "style"

    def handle_endtag(self, tag):
        if tag == "style":
            self._in_style = False

    def handle_data(self, data):
        if self._in_style:
            self.found += [f"<style> url {u}" for u in css_urls(data) if is_external(u)]


def css_urls(text: str) -> list[str]:
    return [a or b for a, b in CSS_URL.findall(text)]


def external_references(root: Path) -> list[str]:
    """All (file, reference) pairs that load something from outside ``root``."""
    problems: list[str] = []
    for path in sorted(root.rglob("*.html")):
        f = _Finder()
        f.feed(path.read_text(encoding="utf-8", errors="replace"))
        problems += [f"{path.relative_to(root)}: {x}" for x in f.found]
    for path in sorted(root.rglob("*.css")):
        for u in css_urls(path.read_text(encoding="utf-8", errors="replace")):
            if is_external(u):
                problems.append(f"{path.relative_to(root)}: url {u}")
    return problems


def main(root: str) -> int:
    base = Path(root)
    if not (base / "index.html").exists() and not list(base.glob("*.html")):
        print(f"no HTML found under {base}", file=sys.stderr)
        return 1
    problems = external_references(base)
    for p in problems:
        print("external:", p)
    print(f"{len(problems)} external reference(s) in {base}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
