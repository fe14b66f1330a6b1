"""An on-disk cache of data sets: one Parquet file per set, keyed by its config and the code.

A set is stored as a table of named float/int/string columns with a JSON header in the Parquet
schema's metadata (``pinnvs`` key): the set's ``kind``, its ``config`` (canonical JSON), the
``code_hash`` of the ``pinnvs`` source that made it (:func:`pinnvs.experiments.spec.code_hash`)
and the ``key``, the SHA-256 of the three. The file is ``<root>/<kind>-<key[:20]>.parquet``,
written to a temporary file in the same folder and renamed (``os.replace``), so a reader sees
the old file or the new one, never half of one.

:func:`cached` returns the stored columns when a file with the same key exists and its header
agrees (same kind, config and code hash), else builds the set and stores it. :func:`load_table`
refuses a file whose header disagrees with what the caller expects (:class:`StaleCacheError`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..atomic import write_atomic

__all__ = ["StaleCacheError", "data_cache_root", "config_json", "cache_key", "cache_path",
           "save_table", "load_table", "cached"]


class StaleCacheError(ValueError):
    """A cached set was made from another config or by other code than the caller's."""


def data_cache_root() -> Path:
    """``$PINNVS_DATA`` if set, else ``build/data`` under the repository."""
    env = os.environ.get("PINNVS_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "build" / "data"


def _plain(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def config_json(config: Any) -> str:
    """Canonical JSON of a (nested) dataclass config: sorted keys, tuples as lists."""
    return json.dumps(_plain(config), sort_keys=True, separators=(",", ":"))


def _code_hash() -> str:
    from ..experiments.spec import code_hash
    return code_hash()


def cache_key(kind: str, config: Any, code: str | None = None) -> str:
    """SHA-256 of the kind, the canonical config and the code hash."""
    code = _code_hash() if code is None else code
    return hashlib.sha256(f"{kind}\0{config_json(config)}\0{code}".encode()).hexdigest()


def cache_path(kind: str, config: Any, root: str | os.PathLike | None = None,
               code: str | None = None) -> Path:
    """Where the set of this kind and config made by this code lives."""
    root = Path(root) if root is not None else data_cache_root()
    return root / f"{kind}-{cache_key(kind, config, code)[:20]}.parquet"


def save_table(path: str | os.PathLike, columns: dict[str, np.ndarray],
               header: dict[str, Any]) -> Path:
    """Write the columns (equal lengths) and the JSON header as one Parquet file, atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lengths = {k: len(v) for k, v in columns.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"columns of different lengths: {lengths}")
    table = pa.table({k: np.asarray(v) for k, v in columns.items()})
    table = table.replace_schema_metadata({b"pinnvs": json.dumps(header, sort_keys=True)})
    return write_atomic(path, lambda tmp: pq.write_table(table, tmp))


def load_table(path: str | os.PathLike, expect: dict[str, Any] | None = None
               ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The columns and header of a stored set.

    Args:
        expect: header entries the file must have (e.g. ``{"config": ..., "code_hash": ...}``);
            a difference raises :class:`StaleCacheError` naming the entry.
    """
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    meta = table.schema.metadata or {}
    if b"pinnvs" not in meta:
        raise StaleCacheError(f"{path} has no pinnvs header: not a cached data set")
    header = json.loads(meta[b"pinnvs"])
    for k, v in (expect or {}).items():
        if header.get(k) != v:
            raise StaleCacheError(f"{path}: cached set has a different {k} "
                                  f"({str(header.get(k))[:60]!r} != {str(v)[:60]!r}); "
                                  f"it was made from another config or by other code")
    # copies: Arrow's zero-copy views are read-only (torch warns on them, writes fail)
    cols = {name: np.array(table.column(name).to_numpy(), copy=True)
            for name in table.column_names}
    return cols, header


def cached(kind: str, config: Any, build: Callable[[], dict[str, np.ndarray]],
           root: str | os.PathLike | None = None, code: str | None = None,
           use_cache: bool = True) -> tuple[dict[str, np.ndarray], bool]:
    """The columns of the set ``kind`` for ``config``: from the cache, or built and stored.

    Returns ``(columns, hit)``; ``hit`` says whether the cache was used. A file at the key's
    path whose header disagrees (another config or code under a colliding name) is rebuilt.
    ``use_cache=False`` builds without reading or writing.
    """
    if not use_cache:
        return build(), False
    code = _code_hash() if code is None else code
    path = cache_path(kind, config, root, code)
    expect = {"kind": kind, "config": json.loads(config_json(config)), "code_hash": code}
    if path.exists():
        try:
            cols, _ = load_table(path, expect)
            return cols, True
        except StaleCacheError:
            pass
    cols = build()
    save_table(path, cols, {**expect, "key": cache_key(kind, config, code)})
    return cols, False
