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
and, when image columns are present, ``f`` [px], ``width``, ``height`` [px]. Optional keys the
diagnosis reads are validated too (:data:`OPTIONAL_META`: ``arm_length``, ``max_rotor_thrust``,
``R_body_cam`` ...), ``airborne`` (``false``: a log on the ground, e.g. a PX4 log before
take-off, whose thrust need not be positive and on which nothing is diagnosed), and
``estimator``, the state estimator whose errors are in the logged states
(:data:`ESTIMATOR_KINDS`): ``{"kind": "ekf", "correlation_time_s": 0.5}`` declares errors
correlated over that time [s] (an EKF or complementary filter integrating the IMU between
its corrections), ``{"kind": "white"}`` white ones (what the diagnosis assumes without the
key). The diagnosis's verdict then counts a noise floor that is mostly random walk as the
estimator's (:mod:`pinnvs.diagnose.verdict`). Other keys
are kept (``source``, ``seed``, ``controller`` ...). A PX4 ``.ulg`` file is read by
:func:`pinnvs.px4.ulog.ulog_to_log` (no sidecar needed).

:func:`load_log` validates and fails with :class:`LogError`, whose message names the
column, the row and the unit of what is wrong.
"""
from __future__ import annotations

import json
import math
import os
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .atomic import write_atomic, write_text_atomic

__all__ = ["REQUIRED_COLUMNS", "IMAGE_COLUMNS", "TARGET_COLUMNS", "OPTIONAL_COLUMNS", "UNITS",
           "FlightLog", "LogError", "load_log", "save_log", "validate_frame", "validate_meta",
           "validate_units", "sidecar_path", "QUAT_NORM_TOL", "DT_TOL", "HOVER_RATIO_RANGE",
           "PLAUSIBLE_ABS", "META_RANGE", "OPTIONAL_META", "write_text_atomic",
           "read_sidecar", "vehicle_sidecar", "params_from_sidecar", "ESTIMATOR_KINDS",
           "ESTIMATOR_CORRELATION_RANGE_S"]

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

#: Largest plausible magnitude per unit of a log column: a finite value beyond it is a unit or
#: encoding error (a timestamp in nanoseconds, a position in millimetres, garbage), not a
#: flight. Generous bounds for any multirotor: 1000 km of travel, 300 m/s (faster than any
#: multirotor), 200 rad/s (11 500 deg/s, beyond a gyroscope's range), 10^5 px.
PLAUSIBLE_ABS = {"s": 1e9, "m": 1e6, "m/s": 300.0, "rad/s": 200.0, "px": 1e5}
#: The commanded thrust and moments are judged against the sidecar's vehicle: thrust at most
#: this many times its weight ``mass g`` [N], moments at most that thrust times 10 m of lever
#: arm [N m] (a multirotor's is < 1 m).
PLAUSIBLE_THRUST_TO_WEIGHT = 50.0
PLAUSIBLE_MOMENT_ARM_M = 10.0

_REQUIRED_META = {"mass": "kg", "inertia": "kg m^2 (list [Jx, Jy, Jz])", "g": "m/s^2",
                  "dt": "s"}
_CAMERA_META = {"f": "px", "width": "px", "height": "px"}
#: Plausible range of each numeric sidecar key (a value outside is a unit error or garbage):
#: a 1 g micro drone to a 10 t vehicle; principal inertia from a 25 mm micro quad's 1e-7 kg m^2;
#: g on any body a multirotor flies on (Mars 3.7) up to 30 m/s^2; 10 us to 100 s log steps.
META_RANGE = {"mass": (1e-3, 1e4), "inertia": (1e-8, 1e4), "g": (1.0, 30.0),
              "dt": (1e-5, 100.0), "f": (1.0, 1e6), "width": (1.0, 1e5), "height": (1.0, 1e5)}
#: Optional sidecar keys the diagnosis reads: key -> (unit, shape, (low, high) or None).
#: ``shape`` () is a number, (3,) a 3-vector, (3, 3) a rotation matrix.
OPTIONAL_META = {
    "arm_length": ("m", (), (1e-3, 10.0)),
    "yaw_moment_coeff": ("m", (), (1e-5, 1.0)),
    "max_rotor_thrust": ("N", (), (1e-3, 1e5)),
    "marker_size": ("m", (), (1e-3, 100.0)),
    "ground_z_m": ("m", (), (-1e4, 1e4)),
    "R_body_cam": ("-", (3, 3), None),
    "t_body_cam": ("m", (3,), (-10.0, 10.0)),
    "t_body_cam_m": ("m", (3,), (-10.0, 10.0)),
    "t_body_range": ("m", (3,), (-10.0, 10.0)),
}
#: The sidecar's ``estimator`` key: kind -> what it declares. ``correlation_time_s`` [s], in
#: :data:`ESTIMATOR_CORRELATION_RANGE_S`, is required for ``"ekf"``.
ESTIMATOR_KINDS = {
    "white": "the logged states' errors are white (the default without the key)",
    "ekf": "the logged states' errors are correlated over correlation_time_s [s] (an EKF or "
           "complementary filter integrating the IMU between its corrections)",
}
ESTIMATOR_CORRELATION_RANGE_S = (1e-3, 600.0)
#: Relative tolerance of the rigid body's triangle inequality on the principal inertia.
INERTIA_TRIANGLE_TOL = 0.01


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
    if not df.columns.is_unique:
        dup = sorted({str(c) for c in df.columns[df.columns.duplicated()]})
        raise LogError(f"column name(s) {', '.join(dup)} appear more than once")
    for c in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
        # a True/False column is not a measurement (only 'visible' is a flag, 0/1)
        if c in df.columns and c != "visible" and (
                df[c].dtype.kind == "b" or (df[c].dtype.kind == "O" and len(df[c]) and
                                            any(isinstance(v, (bool, np.bool_))
                                                for v in df[c].iloc[:50]))):
            raise LogError(f"column '{c}' [{UNITS[c]}] holds True/False values, not numbers")
    present_img = [c for c in IMAGE_COLUMNS if c in df.columns]
    if present_img and len(present_img) != len(IMAGE_COLUMNS):
        absent = [c for c in IMAGE_COLUMNS if c not in df.columns]
        raise LogError("image columns must come as a full set u1 v1 ... u4 v4 [px]; missing: "
                       + ", ".join(absent))
    numeric = REQUIRED_COLUMNS + tuple(c for c in OPTIONAL_COLUMNS if c in df.columns)
    for c in (() if _numbers_fine(df, numeric) else numeric):   # the loop names the bad one
        try:
            col = pd.to_numeric(df[c], errors="raise").to_numpy(dtype=float)
        except (ValueError, TypeError, OverflowError) as exc:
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
    for c in numeric:
        lim = PLAUSIBLE_ABS.get(UNITS[c])
        if lim is None or c == "visible":
            continue
        col = df[c].to_numpy(dtype=float)
        bad = np.abs(col) > lim              # NaN compares False: allowed NaNs pass
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise LogError(f"column '{c}' [{UNITS[c]}] has an implausible value {col[i]:.6g} at "
                           f"{_fmt_row(i)} (beyond +-{lim:g} {UNITS[c]}): is the unit right?")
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


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _meta_number(key: str, v: Any, unit: str, rng: tuple[float, float] | None) -> float:
    """A finite number within ``rng`` (LogError naming the key, unit and range otherwise)."""
    if not _number(v):
        raise LogError(f"sidecar key '{key}' [{unit}] must be a number, got {v!r:.80}")
    try:
        x = float(v)
    except OverflowError:
        raise LogError(f"sidecar key '{key}' [{unit}] is too large for a number") from None
    if not math.isfinite(x):
        raise LogError(f"sidecar key '{key}' [{unit}] must be finite, got {v!r}")
    if rng is not None and not rng[0] <= x <= rng[1]:
        raise LogError(f"sidecar key '{key}' [{unit}] = {x:.6g} is outside the plausible range "
                       f"[{rng[0]:g}, {rng[1]:g}] {unit}: is the unit right?")
    return x


def _meta_array(key: str, v: Any, unit: str, shape: tuple[int, ...]) -> np.ndarray:
    """A finite array of ``shape`` from a JSON list (LogError naming the key otherwise)."""
    def ok(x, shp):
        if not shp:
            return _number(x)
        return isinstance(x, (list, tuple)) and len(x) == shp[0] and all(ok(e, shp[1:])
                                                                          for e in x)
    if not ok(v, shape):
        raise LogError(f"sidecar key '{key}' [{unit}] must be a {'x'.join(map(str, shape))} "
                       f"array of numbers, got {v!r:.80}")
    try:
        a = np.asarray(v, dtype=float)
    except OverflowError:
        raise LogError(f"sidecar key '{key}' [{unit}] holds a number too large") from None
    if not np.all(np.isfinite(a)):
        raise LogError(f"sidecar key '{key}' [{unit}] must be finite, got {v!r:.80}")
    return a


def validate_meta(meta: Any, has_image: bool = False) -> None:
    """Check the sidecar's keys, types, shapes, finiteness and plausible ranges (required keys
    :data:`META_RANGE`, optional ones :data:`OPTIONAL_META`); raise :class:`LogError`.

    The principal inertia must also obey a rigid body's triangle inequality (``J_x + J_y >=
    J_z`` and its permutations, within :data:`INERTIA_TRIANGLE_TOL`).
    """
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
            or not all(_number(j) for j in inertia)):
        raise LogError(f"sidecar key 'inertia' must be a list of three numbers [Jx, Jy, Jz] "
                       f"[kg m^2], got {inertia!r:.80}")
    scalars = ["mass", "g", "dt"] + (["f", "width", "height"] if has_image else [])
    for key in scalars + ["inertia"]:
        vals = meta[key] if key == "inertia" else [meta[key]]
        unit = {**_REQUIRED_META, **_CAMERA_META}[key]
        for v in vals:
            if not _number(v) or not _finite_float(v) or v <= 0:
                raise LogError(f"sidecar key '{key}' [{unit}] must be a positive finite "
                               f"number, got {meta[key]!r:.80}")
            _meta_number(key, v, unit.split(" (")[0], META_RANGE[key])
    J = np.asarray(inertia, dtype=float)
    for i in range(3):
        if J[i] > (J.sum() - J[i]) * (1.0 + INERTIA_TRIANGLE_TOL):
            raise LogError(f"sidecar key 'inertia' [kg m^2] = {list(map(float, J))} violates a "
                           f"rigid body's triangle inequality (J{'xyz'[i]} > the sum of the "
                           f"other two): no physical body has these principal moments")
    for key, (unit, shape, rng) in OPTIONAL_META.items():
        if key not in meta:
            continue
        if shape == ():
            _meta_number(key, meta[key], unit, rng)
            continue
        a = _meta_array(key, meta[key], unit, shape)
        if shape == (3, 3):
            if (not np.allclose(a @ a.T, np.eye(3), atol=1e-3)
                    or abs(np.linalg.det(a) - 1.0) > 1e-3):
                raise LogError(f"sidecar key '{key}' must be a rotation matrix (orthonormal, "
                               f"determinant +1), got {meta[key]!r:.120}")
        elif rng is not None and np.any((a < rng[0]) | (a > rng[1])):
            raise LogError(f"sidecar key '{key}' [{unit}] = {a.tolist()} is outside the "
                           f"plausible range [{rng[0]:g}, {rng[1]:g}] {unit} per component")
    if "estimator" in meta:
        _validate_estimator(meta["estimator"])


def _validate_estimator(est: Any) -> None:
    """The sidecar's ``estimator`` key (:data:`ESTIMATOR_KINDS`); raise :class:`LogError`."""
    if not isinstance(est, dict):
        raise LogError(f"sidecar key 'estimator' must be an object such as {{\"kind\": \"ekf\", "
                       f"\"correlation_time_s\": 0.5}}, got {est!r:.80}")
    kind = est.get("kind")
    if kind not in ESTIMATOR_KINDS:
        raise LogError(f"sidecar key 'estimator': 'kind' must be one of "
                       f"{', '.join(map(repr, ESTIMATOR_KINDS))}, got {kind!r:.40}")
    extra = set(est) - {"kind", "correlation_time_s"}
    if extra:
        raise LogError(f"sidecar key 'estimator' has unknown key(s) {sorted(extra)!r:.80}; "
                       f"known: 'kind', 'correlation_time_s' [s]")
    if kind == "ekf":
        if "correlation_time_s" not in est:
            raise LogError("sidecar key 'estimator' of kind 'ekf' needs 'correlation_time_s' "
                           "[s]: the time over which the estimator's errors are correlated")
        _meta_number("estimator.correlation_time_s", est["correlation_time_s"], "s",
                     ESTIMATOR_CORRELATION_RANGE_S)
    elif "correlation_time_s" in est:
        raise LogError("sidecar key 'estimator' of kind 'white' takes no 'correlation_time_s'")


def _finite_float(v: Any) -> bool:
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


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
    if "airborne" in meta and not isinstance(meta["airborne"], bool):
        raise LogError(f"sidecar key 'airborne' must be true or false, got {meta['airborne']!r:.40}")
    if meta.get("airborne", True) is False:
        # a log its sidecar marks as never airborne (a PX4 log on the ground): its thrust
        # need not be positive, and nothing is diagnosed on it
        return
    if flying.sum() < 2:
        raise LogError(f"column 'thrust' [N] is positive in {int(flying.sum())} of {len(thrust)} "
                       f"rows: a multirotor in flight pushes up (thrust > 0 along body +z); is "
                       f"the sign or the frame (FLU, not FRD) right, and is it a flight?")
    weight = float(meta["mass"]) * float(meta["g"])
    big = np.abs(thrust) > PLAUSIBLE_THRUST_TO_WEIGHT * weight
    if big.any():
        i = int(np.flatnonzero(big)[0])
        raise LogError(f"column 'thrust' [N] has an implausible value {thrust[i]:.6g} at "
                       f"{_fmt_row(i)}: more than {PLAUSIBLE_THRUST_TO_WEIGHT:g} times the "
                       f"sidecar's weight {weight:.4g} N")
    lim_m = PLAUSIBLE_THRUST_TO_WEIGHT * weight * PLAUSIBLE_MOMENT_ARM_M
    for c in ("mx", "my", "mz"):
        m = df[c].to_numpy(dtype=float)
        big = np.abs(m) > lim_m
        if big.any():
            i = int(np.flatnonzero(big)[0])
            raise LogError(f"column '{c}' [N m] has an implausible value {m[i]:.6g} at "
                           f"{_fmt_row(i)} (beyond +-{lim_m:.4g} N m for a vehicle of "
                           f"{weight:.4g} N)")
    ratio = float(np.median(thrust[flying])) / weight
    lo, hi = HOVER_RATIO_RANGE
    if not lo <= ratio <= hi:
        raise LogError(f"column 'thrust' [N] has a median {np.median(thrust[flying]):.4g} N, "
                       f"{ratio:.3g} times the sidecar's weight mass * g = "
                       f"{meta['mass']} kg * {meta['g']} m/s^2 (expected about 1 in flight): "
                       f"is 'mass' in kg and 'thrust' in newtons (not normalised)?")


#: Largest sidecar accepted [bytes]: a sidecar is a few hundred bytes of JSON.
MAX_SIDECAR_BYTES = 1_000_000


def _read_table(path: Path) -> pd.DataFrame:
    """The table of a ``.parquet`` or ``.csv`` log; any reading failure becomes a
    :class:`LogError` naming the file (a corrupt Parquet file, a text file in UTF-16, ...)."""
    suffix = path.suffix.lower()
    if suffix not in (".parquet", ".csv", ".txt"):
        raise LogError(f"unknown log format '{path.suffix}' for {path}: use .parquet, .csv or "
                       f".ulg (PX4)")
    try:
        if suffix == ".parquet":
            df = pd.read_parquet(path)
        else:
            df = pd.read_csv(path, encoding="utf-8", encoding_errors="strict")
    except (UnicodeError, MemoryError, RecursionError) as exc:
        raise LogError(f"cannot read log {path}: {type(exc).__name__}: {exc!s:.200} (a CSV log "
                       f"must be UTF-8 text)") from None
    except Exception as exc:  # noqa: BLE001 - pyarrow/pandas raise many kinds on a bad file
        raise LogError(f"cannot read log {path} as {suffix[1:]}: {type(exc).__name__}: "
                       f"{exc!s:.200}") from None
    if not isinstance(df, pd.DataFrame):
        raise LogError(f"cannot read log {path}: not a table")
    df.columns = [str(c) for c in df.columns]
    return df


def read_sidecar(mpath: str | os.PathLike) -> dict[str, Any]:
    """The sidecar's JSON object; every reading failure (a directory, not UTF-8, too deep, a
    5000-digit number, not an object) becomes a :class:`LogError` naming the file."""
    mpath = Path(mpath)
    if not mpath.exists():
        raise LogError(f"sidecar not found: {mpath} (pass --meta, or write the JSON sidecar "
                       f"beside the log)")
    if not mpath.is_file():
        raise LogError(f"sidecar {mpath} is not a file")
    try:
        if mpath.stat().st_size > MAX_SIDECAR_BYTES:
            raise LogError(f"sidecar {mpath} is {mpath.stat().st_size} bytes; a sidecar is a "
                           f"small JSON object (at most {MAX_SIDECAR_BYTES} bytes)")
        text = mpath.read_bytes().decode("utf-8")
        meta = json.loads(text)
    except LogError:
        raise
    except UnicodeDecodeError as exc:
        raise LogError(f"sidecar {mpath} is not UTF-8 text: {exc}") from None
    except json.JSONDecodeError as exc:
        raise LogError(f"sidecar {mpath} is not valid JSON: {exc}") from None
    except RecursionError:
        raise LogError(f"sidecar {mpath} is nested too deeply to be a sidecar") from None
    except (ValueError, OSError, MemoryError) as exc:   # 5000-digit integers, I/O errors
        raise LogError(f"cannot read sidecar {mpath}: {type(exc).__name__}: {exc!s:.200}"
                       ) from None
    if not isinstance(meta, dict):
        raise LogError(f"sidecar {mpath} must hold a JSON object, got {type(meta).__name__}")
    return meta


def load_log(path: str | os.PathLike, meta: str | os.PathLike | dict | None = None) -> FlightLog:
    """Read and validate a log (``.parquet``, ``.csv``, or a PX4 ``.ulg``) and its sidecar.

    Args:
        path: the log file.
        meta: the sidecar path, or the sidecar dict; defaults to ``<log>.json`` beside it (a
            ``.ulg`` file needs none: :func:`pinnvs.px4.ulog.ulog_to_log` builds it from the
            log's parameters; a dict given here overrides its keys).
    Raises:
        LogError: naming the file, or the column, row or key that does not follow the schema.
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"log file not found: {path}")
    if not path.is_file():
        raise LogError(f"log {path} is not a file")
    if path.suffix.lower() == ".ulg":
        from .px4.ulog import ulog_to_log
        over = dict(meta) if isinstance(meta, dict) else (
            read_sidecar(meta) if meta is not None else {})
        return ulog_to_log(path, meta=over)
    df = _read_table(path)
    if isinstance(meta, dict):
        meta_dict = dict(meta)
    else:
        meta_dict = read_sidecar(Path(meta) if meta is not None else sidecar_path(path))
    try:
        return FlightLog(df, meta_dict)
    except LogError as exc:
        raise LogError(f"{path}: {exc}") from None


def save_log(log: FlightLog, path: str | os.PathLike, *, overwrite: bool = True) -> Path:
    """Write the table (format from the suffix) and the sidecar beside it.

    Each file is written to a temporary file of its own (a unique name) and renamed onto its
    place (:func:`~pinnvs.atomic.write_atomic`): a failure never leaves a half-written log or
    sidecar in place of a good one, nor a temporary behind. The sidecar is serialised before
    anything is written (a value JSON cannot hold fails with the old files untouched), and
    concurrent writers of the same folder take turns (an exclusive lock on the folder, where
    the OS has ``fcntl``), so the table and its sidecar on disk are always one writer's pair.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists (overwrite=False)")
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix.lower()
    if suffix not in (".parquet", ".csv"):
        raise LogError(f"unknown log format '{path.suffix}': use .parquet or .csv")
    meta_text = json.dumps(log.meta, indent=2, sort_keys=True, default=_json_default)
    if suffix == ".parquet":
        def write_table(tmp: str) -> None:
            log.data.to_parquet(tmp, index=False)
    else:
        def write_table(tmp: str) -> None:
            log.data.to_csv(tmp, index=False, float_format="%.9g")
    with _folder_lock(path.parent):
        write_atomic(path, write_table, suffix=".tmp" + suffix)
        write_text_atomic(sidecar_path(path), meta_text)
    return path


@contextmanager
def _folder_lock(folder: Path):
    """An exclusive ``flock`` on the folder itself (no lock file left behind); none where the
    OS has no ``fcntl``."""
    try:
        import fcntl
    except ImportError:                 # Windows: atomic renames only
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)                    # releases the lock


def vehicle_sidecar(params) -> dict[str, Any]:
    """The sidecar keys of a vehicle (:class:`pinnvs.params.MultirotorParams`): the one place
    where the mapping between the two is written (:func:`params_from_sidecar` inverts it)."""
    return {"mass": params.mass_kg, "inertia": list(params.inertia_kgm2), "g": params.g_mps2,
            "arm_length": params.arm_length_m, "yaw_moment_coeff": params.yaw_moment_coeff_m,
            "max_rotor_thrust": params.max_rotor_thrust_N}


def params_from_sidecar(meta: dict[str, Any]):
    """The nominal vehicle a sidecar describes, as :class:`pinnvs.params.MultirotorParams`
    (Table I's values for the optional geometry keys a sidecar leaves out)."""
    from .params import TABLE_I
    J = [float(j) for j in meta.get("inertia", TABLE_I.inertia_kgm2)]
    return TABLE_I.with_(
        mass_kg=float(meta.get("mass", TABLE_I.mass_kg)),
        g_mps2=float(meta.get("g", TABLE_I.g_mps2)),
        Jx_kgm2=J[0], Jy_kgm2=J[1], Jz_kgm2=J[2],
        arm_length_m=float(meta.get("arm_length", TABLE_I.arm_length_m)),
        yaw_moment_coeff_m=float(meta.get("yaw_moment_coeff", TABLE_I.yaw_moment_coeff_m)),
        max_rotor_thrust_N=float(meta.get("max_rotor_thrust", TABLE_I.max_rotor_thrust_N)))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
