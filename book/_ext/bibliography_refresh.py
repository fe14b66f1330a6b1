"""Re-read the bibliography page whenever another page is re-read.

sphinxcontrib-bibtex fills the ``{bibliography}`` directive from the citations of every page,
but its ``env-updated`` hook asks Sphinx to rewrite no page (it returns ``[]``). In an
incremental build (``make book`` keeps ``book/_build``) a citation added to one chapter then
links to an entry the unchanged bibliography page does not have. Re-reading that one short
page costs nothing and keeps the two in step.
"""
from __future__ import annotations

BIBLIOGRAPHY_DOCS = ("bibliography",)


def _outdated(app, env, added, changed, removed):
    if added or changed or removed:
        return [d for d in BIBLIOGRAPHY_DOCS if d in env.found_docs]
    return []


def setup(app):
    app.connect("env-get-outdated", _outdated)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
