"""Results on disk, keyed by the spec and the code: the only state a sweep shares.

Layout under the store's root (default ``build/experiments``, or ``$PINNVS_STORE``)::

    <key[:2]>/<key>.parquet   the flown track: t, x, y, z (exact), tx, ty (the AGV), visible
    <key[:2]>/<key>.json      {"spec": ..., "key": ..., "code_hash": ..., "result": {...}}

The JSON is written last, so its presence means the entry is complete; both files are written
to a temporary file in the same folder and renamed (:func:`os.replace`), so a killed run
leaves the old entry or none, never half of one, and two workers writing the same entry leave
one whole copy. Floats go through JSON in Python's round-trip form (``inf`` as
``Infinity``), so what is read back equals what was written, bit for bit.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import pandas as pd

from ..atomic import write_atomic
from .spec import ExperimentSpec, code_hash

__all__ = ["ResultStore", "StoredResult", "default_store_root", "TRACK_COLUMNS"]

#: what the store keeps of a flight (enough to redraw it and recompute the metric)
TRACK_COLUMNS = ("t", "x", "y", "z", "tx", "ty", "visible")


def default_store_root() -> Path:
    """``$PINNVS_STORE`` if set, else ``build/experiments`` under the repository."""
    env = os.environ.get("PINNVS_STORE")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "build" / "experiments"


@dataclass
class StoredResult:
    """One entry: the spec, its metrics (``result``) and, if kept, the flown track."""

    spec: ExperimentSpec
    key: str
    code_hash: str
    result: dict[str, Any]
    track: pd.DataFrame | None = field(default=None, repr=False)
    info: dict[str, Any] = field(default_factory=dict)


def _write_atomic(path: Path, write) -> None:
    """``write(tmp_path)`` then rename onto ``path`` (:func:`pinnvs.atomic.write_atomic`),
    the folder created if missing."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, write)


class ResultStore:
    """A folder of results keyed by :meth:`ExperimentSpec.key` (see the module docstring).

    Args:
        root: the folder (created on first write); default :func:`default_store_root`.
        code: the code hash the keys use (default :func:`~pinnvs.experiments.spec.code_hash`).
    """

    def __init__(self, root: str | os.PathLike | None = None, code: str | None = None):
        self.root = Path(root) if root is not None else default_store_root()
        self.code = code_hash() if code is None else code

    def __repr__(self) -> str:
        return f"ResultStore({str(self.root)!r})"

    def key(self, spec: ExperimentSpec) -> str:
        return spec.key(self.code)

    def _paths(self, spec: ExperimentSpec) -> tuple[Path, Path]:
        k = self.key(spec)
        d = self.root / k[:2]
        return d / f"{k}.json", d / f"{k}.parquet"

    def __contains__(self, spec: ExperimentSpec) -> bool:
        return self._paths(spec)[0].exists()

    def put(self, spec: ExperimentSpec, result: dict[str, Any],
            track: pd.DataFrame | None = None, info: dict[str, Any] | None = None
            ) -> StoredResult:
        """Write one entry (the track first, the JSON last); returns it as read back.

        ``result`` holds what the spec determines (metrics: the same for the same spec and
        code); ``info`` what it does not (wall time, which worker), kept apart.
        """
        if not isinstance(spec, ExperimentSpec):
            raise TypeError(f"spec must be an ExperimentSpec, got {type(spec).__name__}")
        jpath, ppath = self._paths(spec)
        if track is not None:
            missing = [c for c in TRACK_COLUMNS if c not in track.columns]
            if missing:
                raise ValueError(f"the track lacks the column(s) {', '.join(missing)}")
            t = track.loc[:, list(TRACK_COLUMNS)].reset_index(drop=True)
            _write_atomic(ppath, lambda p: t.to_parquet(p, index=False))
        doc = {"spec": spec.to_dict(), "key": self.key(spec), "code_hash": self.code,
               "result": result, "has_track": track is not None,
               "info": info or {}}
        text = json.dumps(doc, indent=1, sort_keys=True)
        _write_atomic(jpath, lambda p: Path(p).write_text(text))
        return self.get(spec, track=track is not None)

    def get(self, spec: ExperimentSpec, track: bool = False) -> StoredResult | None:
        """The entry of ``spec`` (``None`` if absent); ``track=True`` also reads the track."""
        jpath, ppath = self._paths(spec)
        try:
            doc = json.loads(jpath.read_text())
        except FileNotFoundError:
            return None
        if ExperimentSpec.from_dict(doc["spec"]) != spec:   # pragma: no cover - a collision
            raise RuntimeError(f"store entry {jpath} holds another spec")
        tr = pd.read_parquet(ppath) if track and doc.get("has_track") else None
        return StoredResult(spec, doc["key"], doc["code_hash"], doc["result"], tr,
                            doc.get("info", {}))

    def entries(self) -> Iterator[StoredResult]:
        """Every complete entry made by this code (results of other code are skipped)."""
        for jpath in sorted(self.root.glob("??/*.json")):
            doc = json.loads(jpath.read_text())
            if doc.get("code_hash") == self.code:
                yield StoredResult(ExperimentSpec.from_dict(doc["spec"]), doc["key"],
                                   doc["code_hash"], doc["result"], None, doc.get("info", {}))

    def paths(self, spec: ExperimentSpec) -> tuple[Path, Path]:
        """``(json, parquet)`` paths of ``spec``'s entry (they may not exist)."""
        return self._paths(spec)
