"""Flight logs: one schema for everything measured, simulated or imported.

A log is a table (Parquet or CSV), one row per sample, SI units, world frame ENU (z up),
body frame FLU, plus a JSON sidecar ``<log>.json`` with what a user's model is told about
the vehicle (nominal mass, inertia, camera), never the simulator's truth.

Columns (see ``ROADMAP.md``):

================  =======  =====================================================
column            unit     meaning
================  =======  =====================================================
t                 s        time, strictly increasing
x y z             m        position, world ENU
vx vy vz          m/s      velocity, world ENU
qw qx qy qz       -        body-to-world unit quaternion, scalar first
wx wy wz          rad/s    body angular rate, body FLU
thrust            N        commanded collective thrust along body +z
mx my mz          N m      commanded body moments, body FLU
u1 v1 ... u4 v4   px       optional image features, relative to the principal point
visible           0/1      optional: marker detected in this sample
depth             m        optional: range along the camera axis
tx ty tz tvx tvy  m, m/s   optional: target (ground vehicle) position and velocity
================  =======  =====================================================

Sidecar keys: ``mass`` [kg], ``inertia`` [Jx, Jy, Jz] [kg m^2], ``g`` [m/s^2], ``dt`` [s],
and, when image columns are present, ``f`` [px], ``width``, ``height`` [px]. Other keys
are kept (``source``, ``seed``, ``controller`` ...).

:func:`load_log` validates and fails with :class:`LogError`, whose message names the
column, the row and the unit of what is wrong.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["REQUIRED_COLUMNS", "IMAGE_COLUMNS", "TARGET_COLUMNS", "OPTIONAL_COLUMNS", "UNITS",
           "FlightLog", "LogError", "load_log", "save_log", "validate_frame", "validate_meta",
           "validate_units", "sidecar_path", "QUAT_NORM_TOL", "DT_TOL", "HOVER_RATIO_RANGE"]

REQUIRED_COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz",
                    "wx", "wy", "wz", "thrust", "mx", "my", "mz")
IMAGE_COLUMNS = tuple(f"{c}{i}" for i in range(1, 5) for c in ("u", "v"))
TARGET_COLUMNS = ("tx", "ty", "tz", "tvx", "tvy")
OPTIONAL_COLUMNS = IMAGE_COLUMNS + ("visible", "depth") + TARGET_COLUMNS

UNITS = {"t": "s", "x": "m", "y": "m", "z": "m", "vx": "m/s", "vy": "m/s", "vz": "m/s",
         "qw": "-", "qx": "-", "qy": "-", "qz": "-", "wx": "rad/s", "wy": "rad/s",
         "wz": "rad/s", "thrust": "N", "mx": "N m", "my": "N m", "mz": "N m",
         "visible": "0/1", "depth": "m", "tx": "m", "ty": "m", "tz": "m",
         "tvx": "m/s", "tvy": "m/s", **{c: "px" for c in IMAGE_COLUMNS}}

#: Largest accepted deviation of |q| from 1.
QUAT_NORM_TOL = 1e-3
#: The sidecar's ``dt`` must be within this factor of the median step of ``t``.
DT_TOL = 1.5
#: Accepted range of the median of thrust / (mass g) over the rows with thrust > 0: a flying
#: multirotor hovers near 1; far outside means a unit error (mass in grams, thrust normalised).
HOVER_RATIO_RANGE = (0.2, 5.0)

_REQUIRED_META = {"mass": "kg", "inertia": "kg m^2 (list [Jx, Jy, Jz])", "g": "m/s^2",
                  "dt": "s"}
_CAMERA_META = {"f": "px", "width": "px", "height": "px"}


class LogError(ValueError):
    """A flight log or its sidecar does not follow the schema."""


def sidecar_path(log_path: str | os.PathLike) -> Path:
    """``run.parquet`` -> ``run.json`` (the sidecar lives beside the log)."""
    return Path(log_path).with_suffix(".json")


@dataclass
class FlightLog:
    """A validated flight log: ``data`` (one row per sample) and ``meta`` (the sidecar)."""

    data: pd.DataFrame
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        validate_frame(self.data)
        validate_meta(self.meta, has_image=self.has_image)
        validate_units(self.data, self.meta)

    # -- convenience views -------------------------------------------------------------
    @property
    def has_image(self) -> bool:
        """True when all eight image-feature columns are present."""
        return all(c in self.data.columns for c in IMAGE_COLUMNS)

    @property
    def has_target(self) -> bool:
        return all(c in self.data.columns for c in TARGET_COLUMNS)

    def __len__(self) -> int:
        return len(self.data)

    def col(self, *names: str) -> np.ndarray:
        """Columns as a float array ``(N,)`` for one name, ``(N, k)`` for several."""
        arr = self.data.loc[:, list(names)].to_numpy(dtype=float)
        return arr[:, 0] if len(names) == 1 else arr

    @property
    def t(self) -> np.ndarray:
        return self.col("t")

    @property
    def p_world(self) -> np.ndarray:
        return self.col("x", "y", "z")

    @property
    def v_world(self) -> np.ndarray:
        return self.col("vx", "vy", "vz")

    @property
    def q_wb(self) -> np.ndarray:
        return self.col("qw", "qx", "qy", "qz")

    @property
    def w_body(self) -> np.ndarray:
        return self.col("wx", "wy", "wz")

    @property
    def thrust_N(self) -> np.ndarray:
        return self.col("thrust")

    @property
    def moments_body(self) -> np.ndarray:
        return self.col("mx", "my", "mz")

    @property
    def pixels(self) -> np.ndarray:
        """Image features ``(N, 4, 2)`` [px] relative to the principal point."""
        return self.col(*IMAGE_COLUMNS).reshape(-1, 4, 2)

    def split_time(self, fraction: float) -> tuple["FlightLog", "FlightLog"]:
        """First ``fraction`` of the samples in time, and the rest (for held-out checks)."""
        k = int(round(len(self) * fraction))
        a = self.data.iloc[:k].reset_index(drop=True)
        b = self.data.iloc[k:].reset_index(drop=True)
        return FlightLog(a, dict(self.meta)), FlightLog(b, dict(self.meta))

    def save(self, path: str | os.PathLike) -> Path:
        return save_log(self, path)


def _fmt_row(i: int) -> str:
    return f"row {i} (0-based, header excluded)"


def _numbers_fine(df: pd.DataFrame, columns: tuple[str, ...]) -> bool:
    """True when ``columns`` are all of numeric dtype and pass :func:`validate_frame`'s
    finiteness rule (NaN allowed only in image columns where not visible and in ``depth``),
    checked on one array (a simulator's log: ~10x faster than column by column); False means
    "check column by column" (which then names the first bad column and row)."""
    if not df.columns.is_unique:
        return False
    if not all(dt.kind in "biuf" for dt in df.dtypes):
        return False
    a = df.to_numpy(dtype=float)[:, df.columns.get_indexer(list(columns))]
    nan_ok = np.array([c in IMAGE_COLUMNS or c == "depth" for c in columns])
    if np.isinf(a).any() or np.isnan(a[:, ~nan_ok]).any():
        return False
    img = np.array([c in IMAGE_COLUMNS for c in columns])
    if img.any() and "visible" in df.columns:
        vis = df["visible"].to_numpy(dtype=float) == 1
        if np.isnan(a[vis][:, img]).any():
            return False
    return True


def validate_frame(df: pd.DataFrame) -> None:
    """Check columns, finiteness, time order and quaternion norm; raise :class:`LogError`."""
    if not isinstance(df, pd.DataFrame):
        raise LogError(f"a flight log must be a pandas DataFrame, got {type(df).__name__}")
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise LogError("missing required column(s): "
                       + ", ".join(f"'{c}' [{UNITS[c]}]" for c in missing))
    if len(df) < 2:
        raise LogError(f"a flight log needs at least 2 rows, got {len(df)}")
    present_img = [c for c in IMAGE_COLUMNS if c in df.columns]
    if present_img and len(present_img) != len(IMAGE_COLUMNS):
        absent = [c for c in IMAGE_COLUMNS if c not in df.columns]
        raise LogError("image columns must come as a full set u1 v1 ... u4 v4 [px]; missing: "
                       + ", ".join(absent))
    numeric = REQUIRED_COLUMNS + tuple(c for c in OPTIONAL_COLUMNS if c in df.columns)
    for c in (() if _numbers_fine(df, numeric) else numeric):   # the loop names the bad one
        try:
            col = pd.to_numeric(df[c], errors="raise").to_numpy(dtype=float)
        except (ValueError, TypeError) as exc:
            raise LogError(f"column '{c}' [{UNITS[c]}] is not numeric: {exc}") from None
        if c in IMAGE_COLUMNS or c == "depth":
            # Image features may be NaN where the marker is not visible.
            bad = ~np.isfinite(col) & ~np.isnan(col)
            if "visible" in df.columns and c in IMAGE_COLUMNS:
                vis = pd.to_numeric(df["visible"], errors="coerce").to_numpy(dtype=float)
                bad |= np.isnan(col) & (vis == 1)
        else:
            bad = ~np.isfinite(col)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise LogError(f"column '{c}' [{UNITS[c]}] has a non-finite value ({col[i]!r}) at "
                           f"{_fmt_row(i)}; {int(bad.sum())} such row(s) in all")
    t = df["t"].to_numpy(dtype=float)
    dt = np.diff(t)
    if (dt <= 0).any():
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise LogError(f"column 't' [s] must be strictly increasing: t = {t[i]!r} at "
                       f"{_fmt_row(i)} follows t = {t[i - 1]!r}")
    q = np.column_stack([df[c].to_numpy(dtype=float) for c in ("qw", "qx", "qy", "qz")])
    err = np.abs(np.linalg.norm(q, axis=1) - 1.0)
    if (err > QUAT_NORM_TOL).any():
        i = int(np.argmax(err > QUAT_NORM_TOL))
        raise LogError(f"columns 'qw qx qy qz' must be a unit quaternion: |q| = "
                       f"{np.linalg.norm(q[i]):.6f} at {_fmt_row(i)} (tolerance {QUAT_NORM_TOL})")
    partial_target = [c for c in TARGET_COLUMNS if c in df.columns]
    if partial_target and len(partial_target) != len(TARGET_COLUMNS):
        absent = [c for c in TARGET_COLUMNS if c not in df.columns]
        raise LogError("target columns must come as a full set tx ty tz [m] tvx tvy [m/s]; "
                       "missing: " + ", ".join(absent))
    if "visible" in df.columns:
        vis = df["visible"].to_numpy(dtype=float)
        bad = ~np.isin(vis, (0.0, 1.0))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise LogError(f"column 'visible' [0/1] must be 0 or 1: {vis[i]!r} at {_fmt_row(i)}")


def validate_meta(meta: Any, has_image: bool = False) -> None:
    """Check the sidecar's keys, types and units; raise :class:`LogError`."""
    if not isinstance(meta, dict):
        raise LogError(f"the sidecar must be a JSON object, got {type(meta).__name__}")
    need = dict(_REQUIRED_META)
    if has_image:
        need.update(_CAMERA_META)
    for key, unit in need.items():
        if key not in meta:
            raise LogError(f"sidecar is missing key '{key}' [{unit}]")
    inertia = meta["inertia"]
    if (not isinstance(inertia, (list, tuple)) or len(inertia) != 3
            or not all(isinstance(j, (int, float)) and not isinstance(j, bool) for j in inertia)):
        raise LogError(f"sidecar key 'inertia' must be a list of three numbers [Jx, Jy, Jz] "
                       f"[kg m^2], got {inertia!r}")
    scalars = ["mass", "g", "dt"] + (["f", "width", "height"] if has_image else [])
    for key in scalars + ["inertia"]:
        vals = meta[key] if key == "inertia" else [meta[key]]
        for v in vals:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v <= 0:
                unit = {**_REQUIRED_META, **_CAMERA_META}[key]
                raise LogError(f"sidecar key '{key}' [{unit}] must be a positive finite number, "
                               f"got {meta[key]!r}")


def validate_units(df: pd.DataFrame, meta: dict[str, Any]) -> None:
    """Cross-check the table against the sidecar for unit errors; raise :class:`LogError`.

    * the sidecar's ``dt`` [s] against the median step of ``t`` [s] (catches ``t`` in ms, or a
      wrong ``dt``), within a factor :data:`DT_TOL`;
    * the median of ``thrust / (mass g)`` over rows with positive thrust within
      :data:`HOVER_RATIO_RANGE` (catches mass in grams, or a normalised thrust column).
    """
    t = df["t"].to_numpy(dtype=float)
    step = float(np.median(np.diff(t)))
    dt = float(meta["dt"])
    if not (dt / DT_TOL <= step <= dt * DT_TOL):
        raise LogError(f"column 't' [s] advances by a median {step:g} per row but the sidecar's "
                       f"'dt' [s] is {dt:g}: is 't' in seconds (not ms or us), and 'dt' right?")
    thrust = df["thrust"].to_numpy(dtype=float)
    flying = thrust > 0
    if flying.sum() >= 2:
        ratio = float(np.median(thrust[flying])) / (float(meta["mass"]) * float(meta["g"]))
        lo, hi = HOVER_RATIO_RANGE
        if not lo <= ratio <= hi:
            raise LogError(f"column 'thrust' [N] has a median {np.median(thrust[flying]):.4g} N, "
                           f"{ratio:.3g} times the sidecar's weight mass * g = "
                           f"{meta['mass']} kg * {meta['g']} m/s^2 (expected about 1 in flight): "
                           f"is 'mass' in kg and 'thrust' in newtons (not normalised)?")


def _read_table(path: Path) -> pd.DataFrame:
    suffix = path.suffix.lower()
    if suffix == ".parquet":
        return pd.read_parquet(path)
    if suffix in (".csv", ".txt"):
        return pd.read_csv(path)
    raise LogError(f"unknown log format '{path.suffix}' for {path}: use .parquet or .csv")


def load_log(path: str | os.PathLike, meta: str | os.PathLike | dict | None = None) -> FlightLog:
    """Read and validate a log (``.parquet`` or ``.csv``) and its sidecar.

    Args:
        path: the log file.
        meta: the sidecar path, or the sidecar dict; defaults to ``<log>.json`` beside it.
    Raises:
        LogError: naming the column, row or key that does not follow the schema.
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"log file not found: {path}")
    df = _read_table(path)
    if isinstance(meta, dict):
        meta_dict = dict(meta)
    else:
        mpath = Path(meta) if meta is not None else sidecar_path(path)
        if not mpath.exists():
            raise LogError(f"sidecar not found: {mpath} (pass --meta, or write the JSON sidecar "
                           f"beside the log)")
        try:
            meta_dict = json.loads(mpath.read_text())
        except json.JSONDecodeError as exc:
            raise LogError(f"sidecar {mpath} is not valid JSON: {exc}") from None
    return FlightLog(df, meta_dict)


def save_log(log: FlightLog, path: str | os.PathLike, *, overwrite: bool = True) -> Path:
    """Write the table (format from the suffix) and the sidecar beside it.

    Both files are written to temporary names first and then renamed, so a failure never
    leaves a half-written log in place of a good one.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists (overwrite=False)")
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix.lower()
    if suffix not in (".parquet", ".csv"):
        raise LogError(f"unknown log format '{path.suffix}': use .parquet or .csv")
    tmp = path.with_name(path.name + ".tmp")
    tmp_meta = sidecar_path(path).with_name(sidecar_path(path).name + ".tmp")
    if suffix == ".parquet":
        log.data.to_parquet(tmp, index=False)
    else:
        log.data.to_csv(tmp, index=False, float_format="%.9g")
    tmp_meta.write_text(json.dumps(log.meta, indent=2, sort_keys=True, default=_json_default))
    os.replace(tmp, path)
    os.replace(tmp_meta, sidecar_path(path))
    return path


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
