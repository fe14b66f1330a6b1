"""The in-process backend: the companion's calls go straight to an :class:`Autopilot` here.

Same rules, same inner loops and same clipping as the MAVLink backend (thrust goes through
the normalised 0..1 mapping both ways, as on the wire), without sockets or a second
process; :meth:`InProcessFlight.wait` steps the simulator, so a flight is deterministic
(the same seed gives the same flight) and runs as fast as the simulator does.

>>> from pinnvs.px4.inprocess import InProcessFlight
>>> with InProcessFlight(start_altitude_m=2.0) as fc:
...     fc.connect()
...     tel = fc.wait(0.5)
>>> bool(tel.armed), tel.mode.name, round(float(tel.p_world[2]), 1)
(True, 'HOLD', 2.0)
"""
from __future__ import annotations

import numpy as np

from .autopilot import AttitudeSetpoint, Autopilot, RatesSetpoint, make_autopilot
from .commander import CommandResult
from .conventions import Px4Mode, normalized_to_thrust_N, thrust_N_to_normalized
from .interface import CommandRejected, FlightInterface, Telemetry

__all__ = ["InProcessFlight"]


class InProcessFlight(FlightInterface):
    """:class:`FlightInterface` on an autopilot in this process.

    Args:
        autopilot: an :class:`~pinnvs.px4.autopilot.Autopilot`; if ``None`` one is made by
            :func:`~pinnvs.px4.autopilot.make_autopilot` from ``make_kw`` (``start_altitude_m``,
            ``trajectory``, ``radius_m``, ``agv_speed_mps``, ``effects``, ``seed``, ``timing``,
            ``camera``, ``camera_hz``, ``estimator_noise``).
    """

    def __init__(self, autopilot: Autopilot | None = None, **make_kw):
        self.ap = autopilot if autopilot is not None else make_autopilot(**make_kw)
        self.params = self.ap.params
        self._camera = None

    def camera_link(self):
        """The companion's end of the in-process world camera
        (:class:`~pinnvs.px4.camera_link.InProcessCameraLink`): the same interface as the UDP
        channel of the MAVLink backend, frames made on the plant side."""
        if self._camera is None:
            from .camera_link import InProcessCameraLink
            if self.ap.world_camera is None:
                return super().camera_link()
            self._camera = InProcessCameraLink(self.ap.world_camera)
        return self._camera

    # -- link ------------------------------------------------------------------------------
    def connect(self, timeout_s: float = 10.0) -> None:
        """Nothing to wait for: the autopilot is here."""

    def close(self) -> None:
        if self.ap.world_camera is not None:
            self.ap.world_camera.close()
        self.ap.plant.close()

    # -- commands --------------------------------------------------------------------------
    @staticmethod
    def _check(command: str, result: CommandResult) -> None:
        if result is not CommandResult.ACCEPTED:
            raise CommandRejected(command, result)

    def arm(self) -> None:
        self._check("arm", self.ap.command_arm(True))

    def disarm(self) -> None:
        self._check("disarm", self.ap.command_arm(False))

    def start_offboard(self) -> None:
        self._check("start_offboard", self.ap.command_mode(Px4Mode.OFFBOARD))

    def stop_offboard(self) -> None:
        self._check("stop_offboard", self.ap.command_mode(Px4Mode.HOLD))

    def land(self) -> None:
        self._check("land", self.ap.command_mode(Px4Mode.LAND))

    # -- setpoints -------------------------------------------------------------------------
    def _wire_thrust(self, thrust_N: float) -> float:
        # exactly what the MAVLink link does to a thrust: normalise (and clip), then back
        return normalized_to_thrust_N(thrust_N_to_normalized(thrust_N, self.params), self.params)

    def send_attitude_target(self, thrust_N: float, q_wb=None, euler_rad=None,
                             yaw_rate_rad_s: float | None = None) -> None:
        q = self._attitude_quaternion(q_wb, euler_rad)
        if yaw_rate_rad_s is not None and not np.isfinite(yaw_rate_rad_s):
            raise ValueError(f"yaw_rate_rad_s [rad/s] must be finite, got {yaw_rate_rad_s!r}")
        self.ap.set_setpoint(AttitudeSetpoint(q, self._wire_thrust(thrust_N),
                                              None if yaw_rate_rad_s is None
                                              else float(yaw_rate_rad_s)))

    def send_rates_target(self, w_body, thrust_N: float) -> None:
        w = np.asarray(w_body, dtype=float)
        if w.shape != (3,) or not np.all(np.isfinite(w)):
            raise ValueError(f"w_body [rad/s] must be three finite numbers (FLU), got {w_body!r}")
        self.ap.set_setpoint(RatesSetpoint(w, self._wire_thrust(thrust_N)))

    # -- telemetry and time ----------------------------------------------------------------
    def telemetry(self) -> Telemetry:
        return self.ap.telemetry()

    def wait(self, duration_s: float) -> Telemetry:
        if not duration_s >= 0:
            raise ValueError(f"duration_s [s] must be >= 0, got {duration_s!r}")
        self.ap.run_for(duration_s)
        return self.ap.telemetry()

