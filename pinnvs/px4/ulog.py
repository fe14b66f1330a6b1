"""PX4 ULog files (``.ulg``) read into the project's flight-log schema, with ``pyulog``.

What a PX4 log holds, and where it goes (PX4's frames are world NED, body FRD; ours ENU, FLU:
the conversion is :mod:`pinnvs.px4.conventions`' and :mod:`pinnvs.frames`', never repeated):

=========================  ===============================================  ==============
log column                 PX4 topic (current / 2017 names)                 conversion
=========================  ===============================================  ==============
``x y z vx vy vz``         ``vehicle_local_position`` (``x y z vx vy vz``)  NED -> ENU
``qw qx qy qz``            ``vehicle_attitude`` (``q[0..3]``)               NED/FRD -> ENU/FLU
``wx wy wz``               ``vehicle_angular_velocity`` (``xyz``), or       FRD -> FLU
                           ``vehicle_attitude`` (``roll/pitch/yawspeed``)
``thrust``                 ``vehicle_thrust_setpoint`` (``-xyz[2]``), or    normalised -> N
                           ``actuator_controls_0`` (``control[3]``)
``mx my mz``               ``vehicle_torque_setpoint`` (``xyz``), or        normalised FRD
                           ``actuator_controls_0`` (``control[0..2]``)      -> FLU [N m]
=========================  ===============================================  ==============

With ``groundtruth=True`` the simulator's ``vehicle_local_position_groundtruth`` and
``vehicle_attitude_groundtruth`` (a PX4 SITL log) stand in for the estimator's topics (the
rates stay the gyro's ``vehicle_angular_velocity``: SITL logs no ground-truth rate).

**Newtons from normalised thrust.** PX4 flies normalised thrust (0..1) and learns the value
that hovers (``hover_thrust_estimate.hover_thrust``, else the parameter ``MPC_THR_HOVER``).
With PX4's linear thrust model (``THR_MDL_FAC = 0``; a warning is recorded otherwise),
``T = thrust_norm / thrust_hover * m g`` [N] and a rotor's maximum ``f_max = m g / (4
thrust_hover)``; the normalised torque is the body moment over the largest moment the X frame
can make with rotors in ``[0, f_max]`` (:func:`pinnvs.px4.conventions.normalized_to_moments`,
the convention of our autopilot; a real airframe's allocation scales it by its own
effectiveness matrix: an assumption, recorded in the sidecar).

**Mass and inertia** are not in a ULog. Give them (``mass`` [kg], ``inertia`` [kg m^2] in
``meta``; ``--mass``, ``--inertia`` on the command line). Without a mass the log is written
*per unit mass* (``mass`` = 1 kg, thrust in newtons per kilogram: the translational
dynamics need only thrust over weight, which the hover thrust gives); without an inertia,
Table I's geometry scaled to the mass is assumed. Both are named in the sidecar's
``assumed`` and in the diagnosis's output: forces are then per kilogram and the rotational
channel's magnitudes are not physical.

**One clock.** The topics are resampled onto a uniform clock at the rate of the position
topic (or ``rate_hz``), over the span every topic covers: states by linear interpolation,
the attitude by normalised linear interpolation of sign-aligned quaternions (nlerp), the
setpoints by zero-order hold (the value last sent is the one applied). The sidecar says so
(``resampling``).

A log in which the vehicle never flies (``vehicle_land_detected.landed`` throughout, or no
positive thrust) converts, with ``"airborne": false`` in its sidecar; the diagnosis then
says so and reports no physics.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..atomic import write_atomic
from ..logs import FlightLog, LogError

__all__ = ["read_ulog", "ulog_to_log", "ulog_topics", "add_arguments", "run"]

_G = 9.80665


def read_ulog(path: str | Path):
    """The parsed ULog (:class:`pyulog.ULog`); a file it cannot parse is a :class:`LogError`."""
    from pyulog import ULog
    path = Path(path)
    if not path.is_file():
        raise LogError(f"ULog {path} is not a file")
    try:
        return ULog(str(path))
    except Exception as exc:  # noqa: BLE001 - pyulog raises many kinds on a bad file
        raise LogError(f"cannot read {path} as a PX4 ULog: {type(exc).__name__}: {exc!s:.200}"
                       ) from None


def ulog_topics(ulog) -> dict[str, dict[str, np.ndarray]]:
    """Topic name -> its fields (instance 0 of multi-instance topics)."""
    out = {}
    for d in ulog.data_list:
        if d.multi_id == 0 and d.name not in out:
            out[d.name] = d.data
    return out


def _need(topics, names, what, path):
    for n in names:
        if n in topics and len(topics[n]["timestamp"]) >= 2:
            return n
    raise LogError(f"{path}: no {what} topic ({' or '.join(names)}) with at least 2 samples")


def _interp(t, tt, x):
    return np.column_stack([np.interp(t, tt, x[:, j]) for j in range(x.shape[1])])


def _hold(t, tt, x):
    """The last value at or before each ``t`` (ULog stamps are whole microseconds: a clock
    tick that falls on a stamp, up to rounding, takes that sample)."""
    i = np.clip(np.searchsorted(tt, t + 0.5e-6, side="right") - 1, 0, len(tt) - 1)
    return x[i]


def _nlerp(t, tt, q):
    """Normalised linear interpolation of quaternions (sign-aligned to their predecessor)."""
    q = q.copy()
    for k in range(1, len(q)):
        if np.dot(q[k], q[k - 1]) < 0:
            q[k] = -q[k]
    out = _interp(t, tt, q)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _clean(tt, x):
    """Rows with a finite value and a strictly increasing time stamp."""
    ok = np.all(np.isfinite(x), axis=1) & np.isfinite(tt)
    tt, x = tt[ok], x[ok]
    keep = np.concatenate([[True], np.diff(tt) > 0])
    return tt[keep], x[keep]


def ulog_to_log(path: str | Path, meta: dict[str, Any] | None = None,
                rate_hz: float | None = None, groundtruth: bool = False) -> FlightLog:
    """A PX4 ULog as a :class:`~pinnvs.logs.FlightLog` (see the module docstring).

    Args:
        path: the ``.ulg`` file.
        meta: sidecar keys that override the derived ones (``mass`` [kg], ``inertia``
            [kg m^2], ``arm_length`` [m], ``yaw_moment_coeff`` [m], ...).
        rate_hz: the clock's rate [Hz] (default: the position topic's median rate).
        groundtruth: take position, velocity and attitude from SITL's ground-truth topics.
    Raises:
        LogError: naming the file and what is missing or wrong.
    """
    from ..frames import frd_to_flu, ned_to_enu, quat_ned_frd_to_enu_flu
    from ..params import TABLE_I
    from .conventions import normalized_to_moments
    path = Path(path)
    meta = dict(meta or {})
    ulog = read_ulog(path)
    topics = ulog_topics(ulog)
    params = dict(ulog.initial_parameters)
    sfx = "_groundtruth" if groundtruth else ""
    pos_t = _need(topics, [f"vehicle_local_position{sfx}"], "position", path)
    att_t = _need(topics, [f"vehicle_attitude{sfx}"], "attitude", path)
    rate_t = ("vehicle_angular_velocity" if "vehicle_angular_velocity" in topics else
              _need(topics, ["vehicle_attitude"], "angular rate", path))
    new_style = "vehicle_thrust_setpoint" in topics and "vehicle_torque_setpoint" in topics
    if not new_style:
        _need(topics, ["actuator_controls_0"], "thrust and torque setpoint "
              "(vehicle_thrust_setpoint + vehicle_torque_setpoint)", path)

    def series(topic, fields):
        d = topics[topic]
        missing = [f for f in fields if f not in d]
        if missing:
            raise LogError(f"{path}: topic {topic} lacks field(s) {', '.join(missing)}")
        return _clean(d["timestamp"].astype(float) * 1e-6,
                      np.column_stack([d[f].astype(float) for f in fields]))

    tp, pv = series(pos_t, ["x", "y", "z", "vx", "vy", "vz"])
    tq, q = series(att_t, ["q[0]", "q[1]", "q[2]", "q[3]"])
    if rate_t == "vehicle_angular_velocity":
        tw, w = series(rate_t, ["xyz[0]", "xyz[1]", "xyz[2]"])
    else:
        tw, w = series(rate_t, ["rollspeed", "pitchspeed", "yawspeed"])
    if new_style:
        tT, thr = series("vehicle_thrust_setpoint", ["xyz[2]"])
        thr = -thr[:, 0]                                # FRD z points down: thrust is -z
        tM, tq_n = series("vehicle_torque_setpoint", ["xyz[0]", "xyz[1]", "xyz[2]"])
        cmd_src = "vehicle_thrust_setpoint, vehicle_torque_setpoint"
    else:
        tT, c = series("actuator_controls_0", ["control[0]", "control[1]", "control[2]",
                                               "control[3]"])
        thr, tq_n, tM = c[:, 3], c[:, :3], tT
        cmd_src = "actuator_controls_0"
    spans = [(tp, "position"), (tq, "attitude"), (tw, "rates"), (tT, "thrust"), (tM, "torque")]
    for tt, what in spans:
        if len(tt) < 2:
            raise LogError(f"{path}: the {what} topic has fewer than 2 usable samples")
    t0 = max(tt[0] for tt, _ in spans)
    t1 = min(tt[-1] for tt, _ in spans)
    if rate_hz is None:
        rate_hz = 1.0 / float(np.median(np.diff(tp)))
    if not (np.isfinite(rate_hz) and 0.5 <= rate_hz <= 1000.0):
        raise LogError(f"{path}: resampling rate {rate_hz!r} Hz outside [0.5, 1000] Hz")
    dt = 1.0 / float(rate_hz)
    if t1 - t0 < 2 * dt:
        raise LogError(f"{path}: the topics overlap for {max(t1 - t0, 0):.3g} s only")
    t = t0 + dt * np.arange(int(np.floor((t1 - t0) / dt)) + 1)
    # hover thrust (normalised) and the mass
    hover_src = "MPC_THR_HOVER"
    if "hover_thrust_estimate" in topics and "hover_thrust" in topics["hover_thrust_estimate"]:
        th, hv = series("hover_thrust_estimate", ["hover_thrust"])
        hover = _hold(t, th, hv)[:, 0]
        hover_src = "hover_thrust_estimate"
    else:
        hover = np.full(len(t), float(params.get("MPC_THR_HOVER", 0.5)))
        if "MPC_THR_HOVER" not in params:
            hover_src = "a default of 0.5 (no MPC_THR_HOVER in the log)"
    if not np.all((hover > 0.05) & (hover < 1.0)):
        raise LogError(f"{path}: hover thrust ({hover_src}) must be in (0.05, 1), got "
                       f"{hover.min():.3g}..{hover.max():.3g}")
    assumed = []
    if "mass" in meta:
        mass = float(meta["mass"])
    else:
        mass, _ = 1.0, assumed.append("mass")
    g = float(meta.get("g", _G))
    arm = float(meta.get("arm_length", TABLE_I.arm_length_m))
    k_m = float(meta.get("yaw_moment_coeff", TABLE_I.yaw_moment_coeff_m))
    if "inertia" in meta:
        inertia = [float(j) for j in meta["inertia"]]
    else:
        inertia = [float(j) * mass / TABLE_I.mass_kg for j in TABLE_I.inertia_kgm2]
        assumed.append("inertia")
    # the states on the clock
    p = ned_to_enu(_interp(t, tp, pv[:, :3]))
    v = ned_to_enu(_interp(t, tp, pv[:, 3:]))
    q_wb = np.array([quat_ned_frd_to_enu_flu(x) for x in _nlerp(t, tq, q)]).reshape(-1, 4)
    q_wb = np.where(q_wb[:, :1] < 0, -q_wb, q_wb)
    w_body = frd_to_flu(_interp(t, tw, w))
    # the commands, held
    thr_t = _hold(t, tT, thr[:, None])[:, 0]
    tq_t = _hold(t, tM, tq_n)
    weight = mass * g
    thrust_N = np.clip(thr_t, 0.0, 1.0) / hover * weight
    f_max = float(np.median(weight / (4.0 * hover)))
    prm = TABLE_I.with_(mass_kg=mass, g_mps2=g, arm_length_m=arm, yaw_moment_coeff_m=k_m,
                        max_rotor_thrust_N=f_max)
    M = np.array([normalized_to_moments(x, prm) for x in tq_t]).reshape(-1, 3)
    df = pd.DataFrame({"t": t - t[0], "x": p[:, 0], "y": p[:, 1], "z": p[:, 2],
                       "vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2], "qw": q_wb[:, 0],
                       "qx": q_wb[:, 1], "qy": q_wb[:, 2], "qz": q_wb[:, 3],
                       "wx": w_body[:, 0], "wy": w_body[:, 1], "wz": w_body[:, 2],
                       "thrust": thrust_N, "mx": M[:, 0], "my": M[:, 1], "mz": M[:, 2]})
    landed = topics.get("vehicle_land_detected", {}).get("landed")
    never_flies = (landed is not None and len(landed) and bool(np.all(landed == 1))) \
        or int(np.sum(thrust_N > 0)) < 2
    warnings = []
    if float(params.get("THR_MDL_FAC", 0.0)) != 0.0:
        warnings.append(f"THR_MDL_FAC = {params['THR_MDL_FAC']:g}: PX4's thrust curve is not "
                        f"linear; thrust in newtons assumes it is")
    out_meta = {
        "mass": mass, "inertia": inertia, "g": g, "dt": dt, "arm_length": arm,
        "yaw_moment_coeff": k_m, "max_rotor_thrust": f_max,
        "source": f"PX4 ULog {path.name}", "px4_hardware": ulog.msg_info_dict.get("ver_hw", "?"),
        "airframe": int(params.get("SYS_AUTOSTART", -1)),
        "topics": {"position": pos_t, "attitude": att_t, "rates": rate_t,
                   "commands": cmd_src},
        "hover_thrust_source": hover_src, "hover_thrust": float(np.median(hover)),
        "thrust_units": ("N per kg of vehicle (mass not given: per unit mass)"
                         if "mass" in assumed else "N"),
        "torque_convention": "normalised torque x the largest moment of an X frame with rotors "
                             "in [0, f_max] (pinnvs.px4.conventions); an assumption",
        "resampling": (f"uniform {rate_hz:.4g} Hz from t = {t0:.3f} s (log clock): states "
                       f"linear, attitude nlerp, setpoints zero-order hold"),
        "t0_log_s": float(t0), "assumed": assumed, "warnings": warnings,
        "airborne": not never_flies, "groundtruth": bool(groundtruth)}
    out_meta.update({k: v for k, v in meta.items() if k not in ("mass", "inertia")})
    try:
        return FlightLog(df, out_meta)
    except LogError as exc:
        raise LogError(f"{path}: {exc}") from None


# -- python -m pinnvs logs convert IN OUT ----------------------------------------------------
def add_arguments(p) -> None:
    sub = p.add_subparsers(dest="logs_command", metavar="ACTION", required=True)
    c = sub.add_parser("convert", help="a PX4 .ulg (or .csv/.parquet) log into our schema",
                       description="Convert a flight log into the project's schema: a PX4 "
                                   "ULog (.ulg) through pyulog, or a .csv/.parquet log (checked).")
    c.add_argument("source", help="input log: .ulg, .csv or .parquet")
    c.add_argument("out", help="output log: .parquet or .csv (sidecar written beside it)")
    add_vehicle_arguments(c)
    c.add_argument("--rate", type=float, default=None, help="clock rate [Hz] (ULog; default: "
                                                            "the position topic's)")
    c.add_argument("--groundtruth", action="store_true",
                   help="ULog from PX4 SITL: take the ground-truth position and attitude")
    c.add_argument("--force", action="store_true", help="overwrite OUT and its sidecar")


def add_vehicle_arguments(p) -> None:
    """``--mass`` and ``--inertia``: what a ULog does not hold."""
    p.add_argument("--mass", type=float, default=None, help="vehicle mass [kg] (a ULog has "
                   "none: without it forces are per unit mass)")
    p.add_argument("--inertia", type=float, nargs=3, default=None, metavar=("JX", "JY", "JZ"),
                   help="principal inertia [kg m^2] (a ULog has none: without it Table I's, "
                        "scaled to the mass, is assumed)")


def vehicle_meta(args) -> dict:
    out = {}
    if getattr(args, "mass", None) is not None:
        out["mass"] = args.mass
    if getattr(args, "inertia", None) is not None:
        out["inertia"] = list(args.inertia)
    return out


def run(args) -> int:
    import sys
    from ..logs import load_log, sidecar_path
    src, out = Path(args.source), Path(args.out)
    if out.suffix.lower() not in (".parquet", ".csv"):
        print(f"logs convert: OUT must end in .parquet or .csv, got {out}", file=sys.stderr)
        return 2
    existing = [p for p in (out, sidecar_path(out)) if p.exists()]
    try:
        same = any(p.resolve() == src.resolve() for p in (out, sidecar_path(out)))
    except OSError:
        same = False
    if same:
        print(f"logs convert: {out} would overwrite the input {src}", file=sys.stderr)
        return 2
    if existing and not args.force:
        print(f"logs convert: {', '.join(map(str, existing))} exists (use --force)",
              file=sys.stderr)
        return 2
    try:
        if src.suffix.lower() == ".ulg":
            log = ulog_to_log(src, meta=vehicle_meta(args), rate_hz=args.rate,
                              groundtruth=args.groundtruth)
        else:
            log = load_log(src)
        log.save(out)
    except LogError as exc:
        print(f"logs convert: {exc}", file=sys.stderr)
        return 2
    m = log.meta
    print(f"wrote {out} and {sidecar_path(out)}: {len(log)} rows at {1 / m['dt']:.4g} Hz"
          + (f"; assumed: {', '.join(m.get('assumed', []))}" if m.get("assumed") else "")
          + ("" if m.get("airborne", True) else "; the vehicle is never airborne in this log"))
    return 0


# -- writing: the PX4 stub's autopilot logs its flights as a ULog ----------------------------
#: topic -> fields (type, array size, name) of what :class:`UlogRecorder` writes: PX4's
#: current topic names and fields (a subset), in PX4's frames and normalised units
RECORDED_TOPICS = {
    "vehicle_local_position": [("float", 0, n) for n in ("x", "y", "z", "vx", "vy", "vz")],
    "vehicle_attitude": [("float", 4, "q")],
    "vehicle_angular_velocity": [("float", 3, "xyz")],
    "vehicle_thrust_setpoint": [("float", 3, "xyz")],
    "vehicle_torque_setpoint": [("float", 3, "xyz")],
    "vehicle_land_detected": [("bool", 0, "landed")],
}


class UlogRecorder:
    """Records what PX4 would log of a flight, and writes it as a ``.ulg`` with ``pyulog``.

    :meth:`record` takes our state (ENU/FLU, SI) and command at one outer-loop tick and
    stores it the way PX4 logs it: position and velocity NED, attitude FRD -> NED, rates
    FRD, the thrust setpoint normalised along body -z (FRD), the torque setpoint normalised
    FRD (:mod:`pinnvs.px4.conventions`). The command is stamped with the start of the period
    it was held over (the log row's convention). :meth:`write` adds the parameters PX4 logs
    that the reader needs (``MPC_THR_HOVER`` = m g / (4 f_max), ``THR_MDL_FAC`` = 0,
    ``SYS_AUTOSTART``).
    """

    def __init__(self, params):
        self.params = params
        self.rows: dict[str, list] = {k: [] for k in RECORDED_TOPICS}

    def record(self, t_s: float, p_world, v_world, q_wb, w_body, thrust_N: float,
               moments_body_Nm, landed: bool) -> None:
        from .conventions import moments_to_normalized, state_to_px4, thrust_N_to_normalized
        s = state_to_px4(np.asarray(p_world, float), np.asarray(v_world, float),
                         np.asarray(q_wb, float), np.asarray(w_body, float))
        us = int(round(t_s * 1e6))
        self.rows["vehicle_local_position"].append((us, *s["p_ned"], *s["v_ned"]))
        self.rows["vehicle_attitude"].append((us, *s["q_ned_frd"]))
        self.rows["vehicle_angular_velocity"].append((us, *s["w_frd"]))
        thr = thrust_N_to_normalized(max(float(thrust_N), 0.0), self.params)
        self.rows["vehicle_thrust_setpoint"].append((us, 0.0, 0.0, -thr))
        self.rows["vehicle_torque_setpoint"].append(
            (us, *moments_to_normalized(np.asarray(moments_body_Nm, float), self.params)))
        self.rows["vehicle_land_detected"].append((us, bool(landed)))

    def __len__(self) -> int:
        return len(self.rows["vehicle_local_position"])

    def write(self, path: str | Path) -> Path:
        """Write the ``.ulg`` (through a temporary file and a rename)."""
        from types import SimpleNamespace
        from pyulog import ULog
        if not len(self):
            raise ValueError("nothing recorded: no ULog to write")
        u = ULog(None)
        u._file_version = 1
        t_all = [r[0] for rows in self.rows.values() for r in rows]
        u._start_timestamp, u._last_timestamp = min(t_all), max(t_all)
        u._msg_info_dict = {"sys_name": "pinnvs PX4 stub", "ver_hw": "PINNVS_SIM"}
        u._msg_info_dict_types = {"sys_name": "char[15]", "ver_hw": "char[10]"}
        prm = self.params
        u._initial_parameters = {
            "MPC_THR_HOVER": float(prm.mass_kg * prm.g_mps2 / (4.0 * prm.max_rotor_thrust_N)),
            "THR_MDL_FAC": 0.0, "SYS_AUTOSTART": 4001}
        for msg_id, (name, fields) in enumerate(RECORDED_TOPICS.items()):
            all_fields = [("uint64_t", 0, "timestamp")] + fields
            u._message_formats[name] = SimpleNamespace(name=name, fields=all_fields)
            flat = [("timestamp", "uint64_t")]
            for typ, n, fname in fields:
                flat += [(f"{fname}[{i}]", typ) for i in range(n)] if n else [(fname, typ)]
            rows = self.rows[name]
            np_type = {"uint64_t": np.uint64, "float": np.float32, "bool": np.uint8}
            data = {fn: np.array([r[i] for r in rows], dtype=np_type[typ])
                    for i, (fn, typ) in enumerate(flat)}
            u._data_list.append(SimpleNamespace(
                name=name, multi_id=0, msg_id=msg_id, data=data,
                field_data=[SimpleNamespace(field_name=fn, type_str=typ) for fn, typ in flat]))
        def write(tmp):
            with open(tmp, "wb") as fh:
                u.write_ulog(fh)

        return write_atomic(path, write)
