"""Progress bars for long work: one place that picks the bar.

``tqdm.auto`` gives a widget bar in Jupyter, but in a kernel without ``ipywidgets`` (the
book's) importing it warns on stderr, which fails the book's ``-W`` build. :func:`tqdm` here
uses the widget bar only where ipywidgets is installed, else tqdm's text bar (on stderr, so
chapters pass ``progress=False``).
"""
from __future__ import annotations

__all__ = ["tqdm"]


def tqdm(*args, **kwargs):
    """A ``tqdm`` progress bar (arguments as :class:`tqdm.tqdm`)."""
    try:
        import ipywidgets  # noqa: F401
        from tqdm.auto import tqdm as bar
    except ImportError:
        from tqdm import tqdm as bar
    return bar(*args, **kwargs)
