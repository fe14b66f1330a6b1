"""The closed loop (READY): plant, camera, controller, inner loop, and the flight log.

:func:`fly` runs, for each outer-loop tick (``rates.outer_hz``, 50 Hz as in the paper):

1. the latest camera frame, projected or rendered (:mod:`pinnvs.sim.vision`), with the time
   it was taken (``image_t``). Frames are taken at ``camera_hz`` on the inner-loop grid: frame
   ``i`` at the first 250 Hz tick at or after ``i / camera_hz``. By default the projected
   camera runs at the outer rate (50 Hz) and the rendered one at
   :data:`~pinnvs.sim.vision.WEBCAM_FPS` (30 frames/s, the paper's Logitech BRIO 500), so
   the 50 Hz loop sometimes sees the same frame twice (the controller knows its age);
2. the controller's :meth:`~pinnvs.control.base.Controller.update` on an
   :class:`~pinnvs.control.base.Observation` (state estimate, the latest image features,
   range, the nominal vehicle) -> a :class:`~pinnvs.control.base.Command`;
3. ``inner_hz / outer_hz`` inner-loop ticks (250 Hz): the attitude (or rate) controller turns
   the setpoint into body moments, and the plant holds them for one inner period of physics
   (``physics_hz``, 500 Hz; :mod:`pinnvs.sim.plant` for the effects' zero-order hold).

The log (:class:`pinnvs.logs.FlightLog`) has one row per ``1 / log_hz``: the measured state at
``t``, the command issued at ``t`` (thrust; moments = mean of the inner-loop moments over
``[t, t + dt)``), the image features the controller saw at ``t``, the range (``depth``) and the
AGV's marker centre and velocity (``tx ty tz tvx tvy``: what the AGV reports, exact or with
its odometry's errors, ``target_noise``, :class:`~pinnvs.sim.plant.TargetOdometryNoise`; no
controller reads them: it is given an :class:`~pinnvs.control.base.Observation`, which has no
target, and tracks the marker in the image). The sidecar holds the nominal vehicle and camera
(what a user's model is told), never the effects' truth: by default it says only
``"effects": "hidden"``; ``record_effects=True`` lists them, as provenance for your own runs.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pandas as pd

from ..control.attitude import AttitudeController, RateController
from ..control.base import Command, Controller, Observation
from ..control.pid import ImagePID
from ..effects.base import Effect
from ..frames import R_BODY_CAM_NOMINAL
from ..logs import IMAGE_COLUMNS, FlightLog, vehicle_sidecar
from ..params import LOOP_RATES, TABLE_I, LoopRates, MultirotorParams
from .plant import EstimatorNoise, Plant, TargetOdometryNoise, target_odometry_rng
from .trajectories import Trajectory, make_trajectory
from .vision import WEBCAM_FPS, make_camera

__all__ = ["fly", "resolve_effects", "make_controller", "LOG_COLUMNS"]

LOG_COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
               "thrust", "mx", "my", "mz") + IMAGE_COLUMNS + ("visible", "depth", "tx", "ty",
                                                              "tz", "tvx", "tvy")


#: the log's target columns (the AGV's report): marker centre [m] and velocity [m/s]
_TARGET_IDX = [LOG_COLUMNS.index(c) for c in ("tx", "ty", "tz", "tvx", "tvy")]
#: the state-estimate columns ``x .. wz`` and the range ``depth``, which ``truth=True`` keeps
#: exact: the order of a truth row
_STATE_IDX = list(range(LOG_COLUMNS.index("x"), LOG_COLUMNS.index("wz") + 1)) \
    + [LOG_COLUMNS.index("depth")]


def _log_frame(arr: np.ndarray) -> pd.DataFrame:
    """The log's table from its rows (one array: faster than from lists)."""
    df = pd.DataFrame(arr, columns=list(LOG_COLUMNS))
    df["visible"] = df["visible"].astype(np.int8)
    return df


def resolve_effects(effects, rng: np.random.Generator | None = None) -> list[Effect]:
    """Effect objects from a mix of objects, ``"name:k=v,..."`` specs and preset names."""
    from ..effects import base

    out: list[Effect] = []
    if effects is None:
        return out
    if isinstance(effects, (str, Effect)):
        effects = [effects]
    for e in effects:
        if isinstance(e, Effect):
            out.append(e)
            continue
        if not isinstance(e, str):
            raise TypeError(f"an effect must be an Effect or a string, got {type(e).__name__}")
        try:   # the concrete catalog and presets (engineer C's modules) register on import
            import pinnvs.effects as _fx  # noqa: F401
            from ..effects import presets as _presets
        except ImportError:
            _presets = None
        named = None if _presets is None else _presets.parse_preset_spec(e)
        if named is not None:
            out.extend(_presets.preset(named[0], rng if rng is not None
                                       else np.random.default_rng(0), vehicle=named[1]))
        else:
            out.append(base.parse_effect_spec(e))
    return out


def make_controller(controller, altitude_m: float, task: str) -> Controller:
    """A controller by name (``"pid"``) or the object itself."""
    if isinstance(controller, Controller):
        return controller
    if controller == "pid":
        return ImagePID(altitude_m=altitude_m, task=task)
    raise ValueError(f"unknown controller {controller!r}; use 'pid' or pass a Controller")


def _floats(x) -> list[float]:
    """A setpoint (array or sequence) as a list of Python floats."""
    if type(x) is np.ndarray:
        return x.astype(float, copy=False).ravel().tolist()
    return [float(v) for v in x]


def _ratio(a: float, b: float, what: str) -> int:
    n = int(round(a / b))
    if n < 1 or abs(n * b - a) > 1e-9 * a:
        raise ValueError(f"{what}: {a:g} Hz is not a whole multiple of {b:g} Hz")
    return n


def fly(trajectory: str | Trajectory = "lemniscate", radius_m: float = 1.0,
        speed_mps: float = 0.5, altitude_m: float = 4.0, duration_s: float = 20.0,
        controller: str | Controller = "pid", camera: str = "projected",
        effects: Sequence[Effect | str] = (), seed: int = 0,
        params: MultirotorParams = TABLE_I, task: str = "track", log_hz: float = 50.0,
        progress: bool = False, record_effects: bool = False,
        physics_hz: float | None = None, rates: LoopRates = LOOP_RATES,
        camera_hz: float | None = None, start_offset_m=(0.0, 0.0),
        start_yaw_rad: float = 0.0, true_params: MultirotorParams | None = None,
        keep_images: int = 0, estimator_noise: EstimatorNoise | None = None,
        target_noise: TargetOdometryNoise | None = None, truth: bool = False,
        start_v_world_mps=(0.0, 0.0, 0.0), start_tilt_rad=(0.0, 0.0),
        start_w_body_radps=(0.0, 0.0, 0.0)) -> FlightLog:
    """Fly one closed-loop flight in the MuJoCo simulator and return its log.

    Args:
        trajectory: AGV path name (``circle``, ``cardioid``, ``lemniscate``) or object.
        radius_m, speed_mps: the path's radius [m] and constant speed [m/s].
        altitude_m: tracking altitude [m] (and start altitude).
        duration_s: flight length [s].
        controller: ``"pid"`` (:class:`~pinnvs.control.pid.ImagePID`) or a Controller.
        camera: ``"projected"`` or ``"rendered"``.
        effects: Effect objects, ``"name:k=v"`` specs, or a preset name (``"gazebo"``).
        seed: seeds the effects' randomness and the estimator's and AGV odometry's noise, each
            its own stream (same seed -> identical log).
        params: the *nominal* vehicle: what the controller and the sidecar are told.
        task: ``"track"`` or ``"land"`` (the flight ends 0.5 s after touch-down).
        log_hz: log rate [Hz] (a divisor of the outer-loop rate).
        progress: show a tqdm progress bar.
        record_effects: also list the effects (names and parameters) in the sidecar, as
            provenance for your own runs. Off by default: the sidecar is what a model is told,
            and the truth stays hidden (``"effects": "hidden"``).
        physics_hz: physics rate [Hz] (default ``rates.physics_hz``).
        rates: loop rates (outer 50 Hz, inner 250 Hz).
        camera_hz: camera frame rate [Hz] (at most the inner-loop rate; default: the outer rate
            for ``projected``, :data:`~pinnvs.sim.vision.WEBCAM_FPS` (30) for ``rendered``).
        estimator_noise: optional :class:`~pinnvs.sim.plant.EstimatorNoise` on the state
            estimate, in the loop (default: a perfect estimator).
        target_noise: optional :class:`~pinnvs.sim.plant.TargetOdometryNoise`: errors of the
            AGV's odometry on the logged ``tx ty tz tvx tvy`` (white per row or Gauss-Markov),
            from the stream :func:`~pinnvs.sim.plant.target_odometry_rng` ``(seed)``; the
            flight and every other column are unchanged (default: exact).
        start_offset_m: vehicle's horizontal start offset from the AGV (x, y) [m].
        start_yaw_rad: vehicle's start yaw [rad].
        start_v_world_mps: vehicle's start velocity (world) [m/s].
        start_tilt_rad: vehicle's start roll and pitch (Z-Y-X, with ``start_yaw_rad``) [rad].
        start_w_body_radps: vehicle's start body rate (FLU) [rad/s].
        true_params: the simulated vehicle if it differs from the nominal one (e.g. a mass
            mismatch); default ``params``.
        keep_images: keep the first this-many rendered frames in ``log.images`` (rendered).
        truth: also keep, in ``log.truth``, the same log with the simulator's exact state
            (``x .. wz``, ``depth``) and the exact target columns in place of the estimates
            and the odometry; commands and image columns are those of the log. For judging a
            model against what happened (tests, chapters): never hand it to a model.
    Returns:
        a validated :class:`~pinnvs.logs.FlightLog`.
    """
    if target_noise is not None and not isinstance(target_noise, TargetOdometryNoise):
        raise TypeError(f"target_noise must be a pinnvs.sim.plant.TargetOdometryNoise or None, "
                        f"got {type(target_noise).__name__}")
    physics_hz = float(physics_hz or rates.physics_hz)
    outer_hz, inner_hz = float(rates.outer_hz), float(rates.inner_hz)
    ctrl = make_controller(controller, altitude_m, task)
    outer_hz = float(getattr(ctrl, "rate_hz", outer_hz))
    n_inner = _ratio(inner_hz, outer_hz, "inner loop / outer loop")
    _ratio(physics_hz, inner_hz, "physics / inner loop")
    n_log = _ratio(outer_hz, log_hz, "outer loop / log rate")
    if camera_hz is None:
        camera_hz = WEBCAM_FPS if camera == "rendered" else outer_hz
    camera_hz = float(camera_hz)
    if not 0.0 < camera_hz <= inner_hz:
        raise ValueError(f"camera_hz must be in (0, {inner_hz:g}] Hz (the inner-loop rate), "
                         f"got {camera_hz!r}")
    path = make_trajectory(trajectory, radius_m=radius_m, speed_mps=speed_mps)
    rng = np.random.default_rng(seed)
    fx = resolve_effects(effects, rng)
    plant = Plant(params=true_params or params, effects=fx, seed=seed, physics_hz=physics_hz,
                  agv_trajectory=path, estimator_noise=estimator_noise,
                  effect_hold_s=1.0 / inner_hz)
    cam = make_camera(camera, plant, **({"keep_image": True} if camera == "rendered"
                                        and keep_images else {}))
    att = AttitudeController(params, rates)
    rate_ctrl = RateController(params, rates)
    x0, y0 = path.position(0.0)
    plant.reset(p_world=(x0 + start_offset_m[0], y0 + start_offset_m[1], altitude_m),
                v_world=tuple(float(v) for v in start_v_world_mps),
                yaw_rad=start_yaw_rad,
                euler_rad=(None if not any(start_tilt_rad) else   # level: as before, exactly
                           (float(start_tilt_rad[0]), float(start_tilt_rad[1]),
                            float(start_yaw_rad))),
                w_body_radps=tuple(float(w) for w in start_w_body_radps))
    ctrl.reset()
    att.reset()
    rate_ctrl.reset()
    t_body_cam = np.asarray(plant.geometry.t_body_cam_m, dtype=float)

    n_outer = int(round(duration_s * outer_hz))
    dt_inner = 1.0 / inner_hz
    rows: list[list[float]] = []
    truth_rows: list[list[float]] = []   # the exact state per log row (truth=True)
    images: list[np.ndarray] = []
    frame = None
    msum = [0.0, 0.0, 0.0]
    row: list[float] | None = None
    stop_at: int | None = None
    status = "ok"
    bar = None
    if progress:
        from ..progress import tqdm
        bar = tqdm(total=n_outer, desc=f"fly {path.name} ({camera})", unit="tick", leave=False)
    n_phys = int(round(physics_hz / inner_hz))
    j_last = n_inner - 1               # the range sensor is read after this inner tick only
    n_frames = 0                       # frames taken so far; frame i is due at i / camera_hz
    tick_eps = 0.25 / physics_hz
    t_frame = -tick_eps                # a frame is taken once data.time >= t_frame
    d = plant.data
    isfinite = math.isfinite
    # the inner loop's calls, bound once (250 Hz: attribute look-ups add up)
    attitude_rates, step_n = plant.attitude_rates, plant.step_n
    # without rate noise Plant.attitude_rates() is the rigid body's state: read it here from
    # views bound once (the same floats, without a call and four array look-ups per tick)
    exact_rates = not plant.estimator_noise.sigma_w_radps > 0.0
    q_view, w_view = d.qpos[3:7], d.qvel[3:6]
    has_agv = plant.agv_trajectory is not None
    agv_path_state, agv_top_m = plant._agv_path_state, float(plant.geometry.agv_top_m)
    tx = ty = tvx = tvy = 0.0          # the AGV's centre and velocity without a trajectory
    att_moments, rate_moments = att.moments_f, rate_ctrl.moments_f
    try:
        for k in range(n_outer):
            if d.time >= t_frame:
                frame = cam.observe()
                n_frames += 1
                t_frame = n_frames / camera_hz - tick_eps
                if frame.image is not None and len(images) < keep_images:
                    images.append(frame.image)
            meas = plant.measure()
            obs = Observation(t=meas.t, p_world=meas.p_world, v_world=meas.v_world,
                              q_wb=meas.q_wb, w_body=meas.w_body, uv_px=frame.uv_px,
                              visible=frame.visible, image_t=frame.t, range_m=meas.range_m,
                              params=params, t_body_cam_m=t_body_cam)
            cmd: Command = ctrl.update(obs)
            if k % n_log == 0:
                if row is not None:
                    row[15:18] = [m_ / (n_inner * n_log) for m_ in msum]
                    rows.append(row)
                msum = [0.0, 0.0, 0.0]
                # the AGV as plant.agv_state() gives it (same time: meas.t), in floats
                if has_agv:
                    tx, ty, tvx, tvy, _ = agv_path_state(meas.t)
                if truth:
                    qt = d.qpos[3:7] / math.sqrt(float(d.qpos[3:7].dot(d.qpos[3:7])))
                    rt = float(d.sensordata[plant._range_adr])
                    truth_rows.append([*d.qpos[0:3].tolist(), *d.qvel[0:3].tolist(),
                                       *(qt if qt[0] >= 0 else -qt).tolist(),
                                       *d.qvel[3:6].tolist(), rt if rt >= 0 else math.nan])
                row = [meas.t, *meas.p_world.tolist(), *meas.v_world.tolist(),
                       *meas.q_wb.tolist(), *meas.w_body.tolist(), cmd.thrust_N, 0.0, 0.0, 0.0,
                       *frame.uv_px.ravel().tolist(), float(frame.visible), meas.range_m,
                       tx, ty, agv_top_m, tvx, tvy]
            # which inner loop: 0 attitude setpoint, 1 rate setpoint, 2 moments held
            if cmd.q_des_wb is not None:
                mode, q_des, yaw_rate = 0, _floats(cmd.q_des_wb), cmd.yaw_rate_des
            elif cmd.w_des_body is not None:
                mode, w_des = 1, _floats(cmd.w_des_body)
            else:
                mode, M_fixed = 2, tuple(_floats(cmd.moments_body_Nm))
            thrust = float(cmd.thrust_N)
            for j in range(n_inner):
                if j and d.time >= t_frame:
                    frame = cam.observe()   # between outer ticks: seen at the next one
                    n_frames += 1
                    t_frame = n_frames / camera_hz - tick_eps
                    if frame.image is not None and len(images) < keep_images:
                        images.append(frame.image)
                if exact_rates:
                    q, w = q_view.tolist(), w_view.tolist()
                else:
                    q, w = attitude_rates()
                if mode == 0:
                    Mx, My, Mz = att_moments(q, w, q_des, yaw_rate)
                elif mode == 1:
                    Mx, My, Mz = rate_moments(w[0], w[1], w[2], *w_des)
                else:
                    Mx, My, Mz = M_fixed
                msum[0] += Mx
                msum[1] += My
                msum[2] += Mz
                step_n(thrust, Mx, My, Mz, n_phys, j == j_last)   # range read after the last
            if bar is not None:
                bar.update(1)
            if not all(map(isfinite, d.qpos.tolist())):
                status = "diverged"
                break
            if stop_at is None and ctrl.finished:
                stop_at = k + int(round(0.5 * outer_hz))
            if stop_at is not None and k >= stop_at:
                status = "landed"
                break
        if row is not None:
            n_done = (k % n_log + 1) * n_inner
            row[15:18] = [m_ / n_done for m_ in msum]
            rows.append(row)
    finally:
        if bar is not None:
            bar.close()
        cam.close()
        plant.close()

    arr = np.array(rows, dtype=float).reshape(-1, len(LOG_COLUMNS))
    arr_true = None
    if truth:
        arr_true = arr.copy()
        arr_true[:, _STATE_IDX] = np.array(truth_rows, dtype=float).reshape(
            -1, len(_STATE_IDX))[:len(arr)]
    if target_noise is not None and target_noise.active:
        # what the AGV reports over its radio: its odometry's errors on the target columns
        # only (after the flight: nothing in the loop reads them, so the flight is the same)
        arr[:, _TARGET_IDX] += target_noise.errors(arr[:, 0], target_odometry_rng(seed))
    df = _log_frame(arr)
    cp = params.camera
    meta = {
        **vehicle_sidecar(params),
        "dt": 1.0 / log_hz, "f": cp.f_px, "width": cp.width_px, "height": cp.height_px,
        "marker_size": cp.marker_size_m, "source": "pinnvs.sim", "seed": int(seed),
        "trajectory": {"name": path.name, "radius_m": path.radius_m,
                       "speed_mps": path.speed_mps},
        "altitude_m": altitude_m, "task": task, "controller": getattr(ctrl, "name", "controller"),
        "camera": camera, "camera_hz": camera_hz, "physics_hz": physics_hz,
        "outer_hz": outer_hz, "inner_hz": inner_hz, "status": status,
        "R_body_cam": R_BODY_CAM_NOMINAL.tolist(),
        "t_body_cam": t_body_cam.tolist(),
        "t_body_range": list(plant.geometry.t_body_range_m),
        "effects": ([str(e) for e in fx] if record_effects else "hidden"),
    }
    ctrl_info = getattr(ctrl, "sidecar_info", None)
    if ctrl_info:   # a controller's own counters (e.g. the NMPC's fallbacks), JSON-ready
        meta["controller_info"] = ctrl_info
    log = FlightLog(df, meta)
    if arr_true is not None:
        log.truth = FlightLog(_log_frame(arr_true), dict(meta))  # type: ignore[attr-defined]
    if keep_images:
        log.images = images  # type: ignore[attr-defined]
    return log
