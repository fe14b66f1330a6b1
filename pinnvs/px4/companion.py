"""The companion computer's side: fly a :class:`~pinnvs.control.base.Controller` through PX4.

On the paper's vehicle the controller runs on the Jetson Nano and talks to the Pixhawk; here
:func:`fly_offboard` is that loop on any :class:`~pinnvs.px4.interface.FlightInterface`
(in-process or MAVLink): it reads telemetry, builds the controller's
:class:`~pinnvs.control.base.Observation`, sends the controller's attitude (or rate) setpoint
with its thrust, and writes a flight log in the project's schema.

The camera is the companion's (a webcam on the Jetson, not a Pixhawk sensor), but the image
is of the world: the frames are made on the simulator's side, from the plant's true pose with
the true camera and its effects, and reach the companion over their own channel, with the AGV's
odometry (:mod:`pinnvs.px4.camera_link`; :meth:`FlightInterface.camera_link`). The companion
never sees the AGV's path or the simulator's truth: only telemetry, frames and odometry.

The sequence is PX4's: connect, arm if needed, stream a hold setpoint (current attitude,
hover thrust) for more than a second as proof of life, switch to OFFBOARD, then fly the
controller at its rate; at the end, HOLD (or LAND).
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..control.base import Command, Controller, Observation
from ..frames import R_BODY_CAM_NOMINAL
from ..logs import (FlightLog, IMAGE_COLUMNS, REQUIRED_COLUMNS, TARGET_COLUMNS,
                    vehicle_sidecar)
from ..params import TABLE_I, MultirotorParams
from ..sim.scene import GEOMETRY
from ..sim.vision import CameraFrame
from .camera_link import CameraLink
from .interface import FlightInterface, Telemetry

__all__ = ["observation_from_telemetry", "send_command", "fly_offboard",
           "record_telemetry", "LOG_COLUMNS"]

LOG_COLUMNS = REQUIRED_COLUMNS + IMAGE_COLUMNS + ("visible", "depth") + TARGET_COLUMNS


def observation_from_telemetry(tel: Telemetry, frame: CameraFrame, params: MultirotorParams,
                               t_body_cam_m: np.ndarray) -> Observation:
    """The controller's :class:`~pinnvs.control.base.Observation` from telemetry + a frame."""
    return Observation(t=tel.t, p_world=tel.p_world, v_world=tel.v_world, q_wb=tel.q_wb,
                       w_body=tel.w_body, uv_px=frame.uv_px, visible=frame.visible,
                       image_t=frame.t, range_m=tel.range_m, params=params,
                       t_body_cam_m=t_body_cam_m)


def send_command(flight: FlightInterface, cmd: Command) -> None:
    """Send a controller's :class:`~pinnvs.control.base.Command` as a PX4 offboard setpoint.

    PX4's SET_ATTITUDE_TARGET carries an attitude or body rates with a thrust; a command of
    raw body moments has no such message (PX4 takes those only as actuator/torque setpoints
    from ROS 2), so it is refused.
    """
    if cmd.q_des_wb is not None:
        flight.send_attitude_target(cmd.thrust_N, q_wb=cmd.q_des_wb,
                                    yaw_rate_rad_s=cmd.yaw_rate_des)
    elif cmd.w_des_body is not None:
        flight.send_rates_target(cmd.w_des_body, cmd.thrust_N)
    else:
        raise ValueError("a body-moment Command cannot go through SET_ATTITUDE_TARGET: send an "
                         "attitude (q_des_wb) or a body-rate (w_des_body) setpoint")


def fly_offboard(flight: FlightInterface, controller: Controller, duration_s: float,
                 camera: CameraLink | None = None, params: MultirotorParams = TABLE_I,
                 prestream_s: float = 1.2, end: str = "hold", progress: bool = False,
                 source: str = "pinnvs.px4", t_body_cam_m=None) -> FlightLog:
    """Fly ``controller`` in OFFBOARD for ``duration_s`` [s] of vehicle time; return the log.

    Args:
        flight: a connected-or-not :class:`FlightInterface` (``connect`` is called).
        controller: a :class:`~pinnvs.control.base.Controller` returning attitude or rate
            commands (e.g. :class:`pinnvs.control.pid.ImagePID`), called at its ``rate_hz``.
        duration_s: time in OFFBOARD [s].
        camera: the camera channel (:class:`~pinnvs.px4.camera_link.CameraLink`); default
            ``flight.camera_link()``, the simulated world's camera and AGV odometry.
        params: the nominal vehicle (what the controller and the log's sidecar are told).
        t_body_cam_m: the nominal camera position in the body frame [m] (default: the
            simulator's nominal mount, :data:`pinnvs.sim.scene.GEOMETRY`).
        prestream_s: proof-of-life streaming before OFFBOARD [s] (PX4 needs > 1 s at >= 2 Hz).
        end: ``"hold"`` (switch to HOLD), ``"land"`` or ``"none"`` (stay in OFFBOARD; the
            failsafe takes over one second after the setpoints stop).
        progress: a tqdm progress bar.
        source: the sidecar's ``source``.

    The log has one row per controller tick: the telemetry state at ``t``, the autopilot's
    mean thrust and moments over ``[t, t + dt)`` (what the actuators were asked for), the
    features the controller saw (the latest frame at ``t``), the range (``depth``) and the
    AGV's marker (``t*``) from its odometry (NaN until the first reading).
    """
    if end not in ("hold", "land", "none"):
        raise ValueError(f"end must be 'hold', 'land' or 'none', got {end!r}")
    if not duration_s > 0:
        raise ValueError(f"duration_s [s] must be > 0, got {duration_s!r}")
    dt = 1.0 / controller.rate_hz
    t_body_cam = np.asarray(GEOMETRY.t_body_cam_m if t_body_cam_m is None else t_body_cam_m,
                            dtype=float)
    flight.connect()
    if camera is None:
        camera = flight.camera_link()
    tel = flight.telemetry()
    if not tel.armed:
        flight.arm()
    q_hold = tel.q_wb.copy()
    for _ in range(int(math.ceil(prestream_s / dt)) + 1):
        flight.send_attitude_target(params.hover_thrust_N, q_wb=q_hold)
        tel = flight.wait(dt)
    controller.reset()
    flight.start_offboard()
    n = int(round(duration_s / dt))
    rows: list[list[float]] = []
    bar = None
    if progress:
        from ..progress import tqdm
        bar = tqdm(total=n, desc="offboard flight", unit="tick", leave=False)
    pending: list[float] | None = None
    try:
        for _ in range(n + 1):
            if pending is not None:         # thrust/moments of the period that just ended
                pending[14:18] = [tel.thrust_N, *tel.moments_body_Nm]
                rows.append(pending)
            if len(rows) == n:
                break
            frame = camera.frame(tel.t)
            obs = observation_from_telemetry(tel, frame, params, t_body_cam)
            cmd = controller.update(obs)
            send_command(flight, cmd)
            odo = camera.odometry(tel.t)
            target = ([math.nan] * 5 if odo is None
                      else [*odo.p_world.tolist(), *odo.v_world_xy.tolist()])
            pending = [tel.t, *tel.p_world, *tel.v_world, *tel.q_wb, *tel.w_body,
                       0.0, 0.0, 0.0, 0.0, *frame.uv_px.ravel(), float(frame.visible),
                       tel.range_m, *target]
            tel = flight.wait(dt)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    if end == "hold":
        flight.stop_offboard()
    elif end == "land":
        flight.land()
    df = pd.DataFrame(rows, columns=list(LOG_COLUMNS))
    if df[list(TARGET_COLUMNS)].isna().any().any():     # no AGV odometry on some rows
        df = df.drop(columns=list(TARGET_COLUMNS))
    df["visible"] = df["visible"].astype(np.int8)
    cp = params.camera
    meta = {**vehicle_sidecar(params), "dt": dt, "f": cp.f_px, "width": cp.width_px, "height": cp.height_px,
            "marker_size": cp.marker_size_m, "source": source,
            "backend": type(flight).__name__, "controller": getattr(controller, "name", "?"),
            "camera": camera.description, "target": "AGV odometry",
            "R_body_cam": R_BODY_CAM_NOMINAL.tolist(), "t_body_cam": t_body_cam.tolist()}
    return FlightLog(df, meta)


def record_telemetry(flight: FlightInterface, duration_s: float, step_s: float = 0.02,
                     thrust_N: float | None = None, q_wb=None, w_body=None) -> pd.DataFrame:
    """Let ``duration_s`` [s] of vehicle time pass in steps of ``step_s``, optionally streaming
    one fixed setpoint (attitude ``q_wb`` or body rates ``w_body``, with ``thrust_N``), and
    return the telemetry as a table: ``t x y z vx vy vz roll pitch yaw range thrust armed
    mode failsafe landed`` (ENU/FLU, SI units, Euler angles Z-Y-X [rad]).
    """
    from ..frames import quat_to_euler
    if (q_wb is not None or w_body is not None) and thrust_N is None:
        raise ValueError("a streamed setpoint needs thrust_N [N]")
    if q_wb is not None and w_body is not None:
        raise ValueError("stream either q_wb or w_body, not both")
    rows = []
    for _ in range(int(round(duration_s / step_s))):
        if q_wb is not None:
            flight.send_attitude_target(thrust_N, q_wb=q_wb)
        elif w_body is not None:
            flight.send_rates_target(w_body, thrust_N)
        tel = flight.wait(step_s)
        rows.append([tel.t, *tel.p_world, *tel.v_world, *quat_to_euler(tel.q_wb), tel.range_m,
                     tel.thrust_N, tel.armed, None if tel.mode is None else tel.mode.name,
                     tel.failsafe, tel.landed])
    return pd.DataFrame(rows, columns=["t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch",
                                       "yaw", "range", "thrust", "armed", "mode", "failsafe",
                                       "landed"])
