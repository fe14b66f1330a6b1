"""The flight interface a companion computer talks to, and what it reads back.

A companion computer (the paper's Jetson Nano) does a few things with its flight controller
(the paper's Pixhawk 6X running PX4): connect, arm, stream setpoints, switch to offboard,
read telemetry, stop. :class:`FlightInterface` is that set of calls; two backends implement it:

* :class:`pinnvs.px4.inprocess.InProcessFlight` -- the autopilot runs in this process and
  drives :class:`pinnvs.sim.plant.Plant` directly (fast, deterministic);
* :class:`pinnvs.px4.mavlink_backend.MavlinkFlight` -- MAVLink 2 over UDP on 127.0.0.1 to a
  PX4-like autopilot process (:mod:`pinnvs.px4.autopilot`), the same messages a real PX4 takes.

Everything crossing this interface is in ``pinnvs``' conventions: world ENU, body FLU,
quaternions body-to-world scalar first, SI units, thrust in newtons. The MAVLink backend
converts to PX4's NED/FRD and normalised thrust on the wire (:mod:`pinnvs.px4.conventions`).

Time: :meth:`FlightInterface.wait` lets ``duration_s`` of *vehicle* time pass (the in-process
backend steps the simulator; the MAVLink backend waits for the autopilot's clock), so the
same companion code runs on both.

The camera is not the flight controller's: :meth:`FlightInterface.camera_link` hands back the
companion's end of the simulated world's camera cable (:mod:`pinnvs.px4.camera_link`).
"""
from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from ..frames import euler_to_quat
from .conventions import Px4Mode

__all__ = ["Telemetry", "FlightInterface", "FlightError", "CommandRejected", "LinkTimeout"]


class FlightError(RuntimeError):
    """Something the flight controller did not do."""


class CommandRejected(FlightError):
    """The autopilot answered a command with anything but ACCEPTED."""

    def __init__(self, command: str, result) -> None:
        super().__init__(f"{command} rejected by the autopilot: {getattr(result, 'name', result)}")
        self.command = command
        self.result = result


class LinkTimeout(FlightError):
    """No answer (heartbeat, telemetry or acknowledgement) within the timeout."""


@dataclass(frozen=True)
class Telemetry:
    """What the flight controller reports (world ENU, body FLU, SI units).

    Attributes:
        t: autopilot time [s] (``time_boot_ms`` / 1000 on the wire).
        p_world: position [m], (3,).
        v_world: velocity [m/s], (3,).
        q_wb: body-to-world quaternion, scalar first, (4,).
        w_body: body angular rate [rad/s], (3,).
        range_m: range-sensor (LiDAR) distance along the camera axis [m] (``nan`` if none).
        thrust_N: collective thrust the autopilot commanded [N], mean over the outer-loop
            period that ended at ``t`` (``ACTUATOR_CONTROL_TARGET.controls[3]`` on the wire).
        moments_body_Nm: body moments its inner loop commanded [N m], (3,), mean over the same
            period (``controls[0:3]``, normalised FRD torque on the wire).
        armed: motors armed.
        mode: the autopilot's :class:`~pinnvs.px4.conventions.Px4Mode`.
        failsafe: the offboard-loss failsafe is in charge.
        landed: the land detector says the vehicle is on the ground.
    """

    t: float
    p_world: np.ndarray
    v_world: np.ndarray
    q_wb: np.ndarray
    w_body: np.ndarray
    range_m: float
    thrust_N: float
    moments_body_Nm: np.ndarray
    armed: bool
    mode: Px4Mode | None
    failsafe: bool
    landed: bool


class FlightInterface(abc.ABC):
    """The calls a companion computer makes to its flight controller (see module docstring)."""

    @abc.abstractmethod
    def connect(self, timeout_s: float = 10.0) -> None:
        """Wait for the autopilot (its first heartbeat and telemetry); raise LinkTimeout."""

    @abc.abstractmethod
    def arm(self) -> None:
        """Arm the motors; raise CommandRejected if refused."""

    @abc.abstractmethod
    def disarm(self) -> None:
        """Disarm (refused in the air); raise CommandRejected if refused."""

    @abc.abstractmethod
    def start_offboard(self) -> None:
        """Switch to OFFBOARD. PX4 refuses unless setpoints have been streaming at >= 2 Hz
        for more than 1 s: stream first (send setpoints and :meth:`wait`), then call this."""

    @abc.abstractmethod
    def stop_offboard(self) -> None:
        """Leave OFFBOARD for HOLD (the autopilot hovers where it is)."""

    @abc.abstractmethod
    def land(self) -> None:
        """Switch to LAND (descend, disarm on the ground)."""

    @abc.abstractmethod
    def send_attitude_target(self, thrust_N: float, q_wb=None, euler_rad=None,
                             yaw_rate_rad_s: float | None = None) -> None:
        """Attitude + collective thrust setpoint.

        Args:
            thrust_N: collective thrust along body +z [N] (>= 0; clipped at 4 f_max).
            q_wb: desired body(FLU)-to-world(ENU) quaternion, scalar first; or
            euler_rad: desired Z-Y-X Euler angles (roll, pitch, yaw) [rad] (ENU/FLU).
            yaw_rate_rad_s: optional yaw-rate feed-forward [rad/s] (body z, FLU).
        """

    @abc.abstractmethod
    def send_rates_target(self, w_body, thrust_N: float) -> None:
        """Body-rate (FLU) [rad/s] + collective thrust [N] setpoint."""

    @abc.abstractmethod
    def telemetry(self) -> Telemetry:
        """The latest telemetry (raise LinkTimeout if none has come yet)."""

    @abc.abstractmethod
    def wait(self, duration_s: float) -> Telemetry:
        """Let ``duration_s`` of vehicle time pass; return the telemetry at its end."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the link (and, for backends that own one, the autopilot)."""

    def camera_link(self):
        """The companion's end of the world's camera channel
        (:class:`~pinnvs.px4.camera_link.CameraLink`): time-stamped corner pixels and the AGV's
        odometry, made on the simulator side from the truth. Not part of PX4: a real companion
        has its own camera; a backend without one raises :class:`FlightError`."""
        raise FlightError(f"{type(self).__name__} has no camera channel: pass a CameraLink")

    # -- shared helpers ----------------------------------------------------------------------
    @staticmethod
    def _attitude_quaternion(q_wb, euler_rad) -> np.ndarray:
        if (q_wb is None) == (euler_rad is None):
            raise ValueError("send_attitude_target needs exactly one of q_wb (qw, qx, qy, qz) "
                             "or euler_rad (roll, pitch, yaw) [rad]")
        if euler_rad is not None:
            e = np.asarray(euler_rad, dtype=float)
            if e.shape != (3,) or not np.all(np.isfinite(e)):
                raise ValueError(f"euler_rad must be three finite angles (roll, pitch, yaw) "
                                 f"[rad], got {euler_rad!r}")
            return euler_to_quat(*e)
        q = np.asarray(q_wb, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
            raise ValueError(f"q_wb must be a finite non-zero quaternion (qw, qx, qy, qz), "
                             f"got {q_wb!r}")
        return q / np.linalg.norm(q)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
