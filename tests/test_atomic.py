"""Atomic writes: the old file survives a failed write, no temporary is left, and the new file
has the permissions of any file the user creates (not mkstemp's 0600)."""
import os

import numpy as np
import pytest

from pinnvs.atomic import write_atomic, write_text_atomic


def test_new_file_gets_the_umask_permissions(tmp_path):
    umask = os.umask(0o022)
    try:
        p = write_text_atomic(tmp_path / "a.json", "{}")
        assert p.read_text() == "{}"
        assert (p.stat().st_mode & 0o777) == 0o644
    finally:
        os.umask(umask)


def test_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "w.npz"
    write_atomic(p, lambda tmp: np.savez(tmp, x=np.arange(3)), suffix=".tmp.npz")
    assert list(np.load(p)["x"]) == [0, 1, 2]

    def broken(tmp):
        open(tmp, "wb").write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_atomic(p, broken)
    assert list(np.load(p)["x"]) == [0, 1, 2]
    assert sorted(q.name for q in tmp_path.iterdir()) == ["w.npz"]


def test_missing_folder_is_an_error_not_created(tmp_path):
    with pytest.raises(FileNotFoundError):
        write_text_atomic(tmp_path / "no" / "such" / "x.txt", "x")
    assert not (tmp_path / "no").exists()
