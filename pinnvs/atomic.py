"""Atomic file writes: a temporary file in the same folder, then a rename.

Readers (and a later run) see the old file or the new one, never half of one; a failed write
leaves the old file and no temporary behind. The new file gets the usual permissions for the
user's umask (:func:`tempfile.mkstemp` alone would leave it 0600). Every writer of the package
that must not lose what is already saved (logs' JSON, model weights, data-set and result caches,
reports, ULogs) goes through :func:`write_atomic`.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable

__all__ = ["write_atomic", "write_text_atomic"]


def write_atomic(path: str | os.PathLike, write: Callable[[str], None],
                 suffix: str = ".tmp") -> Path:
    """Call ``write(tmp_path)`` and rename the result onto ``path``.

    Args:
        path: the file to create or replace (its folder must exist).
        write: writes the whole content to the temporary path it is given.
        suffix: the temporary file's suffix (e.g. ``".tmp.npz"`` for ``numpy.savez``, which
            adds ``.npz`` to any other name).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`write_atomic`)."""
    return write_atomic(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
