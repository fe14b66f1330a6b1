"""The MAVLink backend: a companion computer's link to a PX4-like autopilot over UDP/127.0.0.1.

:class:`MavlinkFlight` speaks MAVLink 2 (``pymavlink``'s ``common`` dialect) the way an
offboard API does with PX4: it sends HEARTBEAT at 1 Hz (as an onboard computer, component
191), ``SET_ATTITUDE_TARGET`` in PX4's conventions (quaternion body FRD -> world NED, scalar
first; body rates FRD; thrust normalised 0..1, :mod:`pinnvs.px4.conventions`) and
``COMMAND_LONG`` with retries until a ``COMMAND_ACK``; it reads the autopilot's HEARTBEAT,
ATTITUDE_QUATERNION, LOCAL_POSITION_NED, DISTANCE_SENSOR, ACTUATOR_CONTROL_TARGET,
EXTENDED_SYS_STATE and STATUSTEXT back into :class:`~pinnvs.px4.interface.Telemetry`
(ENU/FLU, SI units).

:meth:`MavlinkFlight.spawn` starts the far end, ``python -m pinnvs.px4.autopilot``, on a free
port and owns the process (killed on :meth:`~MavlinkFlight.close`). Only 127.0.0.1 is used.

The world's camera frames and the AGV's odometry do not come over MAVLink: the autopilot
process streams them on a UDP channel of their own (the camera's cable), read by
:class:`~pinnvs.px4.camera_link.UdpCameraLink` (:meth:`MavlinkFlight.camera_link`).
"""
from __future__ import annotations

import math
import re
import select
import socket
import subprocess
import sys
import tempfile
import time
import weakref

import numpy as np

from ..params import TABLE_I, MultirotorParams
from .autopilot import LOOPBACK, check_loopback, datagrams_from, reset_parser
from .commander import CommandResult, Px4Timing
from .conventions import (TYPE_MASK_ATTITUDE_THRUST, TYPE_MASK_RATES_THRUST,
                          TYPE_MASK_YAW_RATE_IGNORE, Px4Mode, attitude_target_to_px4,
                          decode_custom_mode, normalized_to_moments, normalized_to_thrust_N,
                          px4_custom_mode, rates_target_to_px4, state_from_px4,
                          yaw_rate_to_px4)
from .interface import CommandRejected, FlightInterface, LinkTimeout, Telemetry

__all__ = ["MavlinkFlight"]

_MAV_COMP_ID_ONBOARD_COMPUTER = 191


#: the telemetry messages the state is built from, and their numeric fields
_STATE_FIELDS = {"ATTITUDE_QUATERNION": ("q1", "q2", "q3", "q4", "rollspeed", "pitchspeed",
                                         "yawspeed"),
                 "LOCAL_POSITION_NED": ("x", "y", "z", "vx", "vy", "vz"),
                 "ACTUATOR_CONTROL_TARGET": ("controls",)}


def _usable(msg, kind: str) -> bool:
    """True when every field the state uses is finite (and a quaternion is not ~zero)."""
    vals = []
    for f in _STATE_FIELDS[kind]:
        v = getattr(msg, f, None)
        vals.extend(v[:4] if isinstance(v, (list, tuple)) else [v])
    try:
        a = np.asarray(vals, dtype=float)
    except (TypeError, ValueError):
        return False
    if not np.all(np.isfinite(a)):
        return False
    return kind != "ATTITUDE_QUATERNION" or float(np.linalg.norm(a[:4])) > 0.5


def _kill(proc: subprocess.Popen, err_file=None) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.communicate(timeout=5)
    if err_file is not None:
        err_file.close()


class MavlinkFlight(FlightInterface):
    """:class:`FlightInterface` over MAVLink/UDP to an autopilot on 127.0.0.1:``port``.

    Args:
        port: the autopilot's UDP port on 127.0.0.1.
        params: the nominal vehicle (for the normalised thrust and torque).
        speed: the autopilot's simulated seconds per wall second (scales wall timeouts).
        process: the autopilot's ``subprocess.Popen`` if this object owns it.
        command_timeout_s: wall time to wait for each COMMAND_ACK before a retry (3 tries).
    """

    def __init__(self, port: int, host: str = LOOPBACK, params: MultirotorParams = TABLE_I,
                 speed: float = 1.0, process: subprocess.Popen | None = None,
                 system_id: int = 1, component_id: int = _MAV_COMP_ID_ONBOARD_COMPUTER,
                 target_system: int = 1, target_component: int = 1,
                 command_timeout_s: float = 1.0, camera_port: int | None = None,
                 camera_description: str = "camera over UDP"):
        from pymavlink.dialects.v20 import common
        self._m = common
        self.params = params
        self.speed = float(speed)
        self.process = process
        self.addr = (check_loopback(host), int(port))
        self.mav = common.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.target = (target_system, target_component)
        self.command_timeout_s = float(command_timeout_s)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.setblocking(False)
        self._next_heartbeat_wall = 0.0
        self._acks: dict[int, int] = {}
        self.statustexts: list[str] = []
        self.heartbeats_in = 0
        #: telemetry messages dropped for a non-finite field or a zero quaternion
        self.dropped_messages = 0
        self._att = self._pos = self._act = None
        self._t_att = self._t_pos = self._t_act = -math.inf
        self._range_m = math.nan
        self._landed = False
        self._armed = False
        self._mode: Px4Mode | None = None
        self._failsafe = False
        self._closed = False
        self.stderr_file = None
        self.camera_port = camera_port
        self._camera_description = camera_description
        self._camera = None

    # -- spawning the far end --------------------------------------------------------------
    @classmethod
    def spawn(cls, speed: float = 1.0, start_altitude_m: float = 0.0, trajectory: str = "none",
              radius_m: float = 1.0, agv_speed_mps: float = 0.5, effects=(), seed: int = 0,
              timing: Px4Timing = Px4Timing(), params: MultirotorParams = TABLE_I,
              start_xy_m=None, startup_timeout_s: float = 60.0,
              idle_exit_s: float = 30.0, camera: str = "projected",
              camera_hz: float | None = None, estimator_noise: str = "none"
              ) -> "MavlinkFlight":
        """Start ``python -m pinnvs.px4.autopilot`` on a free port (arguments as for
        :func:`pinnvs.px4.autopilot.make_autopilot`; ``estimator_noise`` ``"none"`` or
        ``"typical"``) and return the link to it; its camera channel is
        :meth:`camera_link`.

        The process is killed by :meth:`close`, when this object is garbage-collected, and by
        itself after ``idle_exit_s`` wall seconds without a message from us.
        """
        cmd = [sys.executable, "-m", "pinnvs.px4.autopilot", "--port", "0", "--speed", str(speed),
               "--start-altitude", str(start_altitude_m), "--trajectory", trajectory,
               "--radius", str(radius_m), "--agv-speed", str(agv_speed_mps), "--seed", str(seed),
               "--com-of-loss-t", str(timing.com_of_loss_t),
               "--com-fail-act-t", str(timing.com_fail_act_t),
               "--com-disarm-land", str(timing.com_disarm_land),
               "--idle-exit", str(idle_exit_s), "--camera", camera,
               "--estimator-noise", estimator_noise]
        if camera_hz is not None:
            cmd += ["--camera-hz", repr(float(camera_hz))]
        if start_xy_m is not None:
            cmd += ["--start-xy", *(repr(float(v)) for v in start_xy_m)]
        if effects:
            if not all(isinstance(e, str) for e in effects):
                raise TypeError("spawn() takes effects as 'name:k=v,...' specs or preset names "
                                "(strings): they go on the autopilot's command line")
            cmd += ["--effects", *effects]
        # stderr to a file, not a pipe: a pipe nobody reads would block a chatty autopilot
        err_file = tempfile.TemporaryFile(mode="w+")
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err_file, text=True)
        deadline = time.monotonic() + startup_timeout_s
        line = ""
        while time.monotonic() < deadline:
            ready, _, _ = select.select([proc.stdout], [], [], 0.2)
            if ready:
                line = proc.stdout.readline()
                break
            if proc.poll() is not None:
                break
        if "listening on" not in line:
            proc.kill()
            proc.communicate(timeout=5)
            err_file.seek(0)
            err = err_file.read()
            err_file.close()
            raise LinkTimeout(f"the autopilot did not start within {startup_timeout_s:g} s "
                              f"(got {line!r}); its stderr:\n{err[-2000:]}")
        found = re.search(r"listening on 127\.0\.0\.1:(\d+)(?: camera 127\.0\.0\.1:(\d+) "
                          r"(\S+) (\S+))?", line)
        if found is None:
            proc.kill()
            proc.communicate(timeout=5)
            err_file.close()
            raise LinkTimeout(f"cannot read the autopilot's ports from {line!r}")
        port = int(found.group(1))
        cam_port = int(found.group(2)) if found.group(2) else None
        desc = (f"{found.group(3)} ({found.group(4)} Hz, world side, true camera, over UDP)"
                if cam_port is not None else "")
        flight = cls(port, params=params, speed=speed, process=proc, camera_port=cam_port,
                     camera_description=desc)
        flight.stderr_file = err_file
        weakref.finalize(flight, _kill, proc, err_file)
        return flight

    # -- the wire --------------------------------------------------------------------------
    def _send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)

    def send_raw(self, data: bytes) -> None:
        """Send raw bytes to the autopilot (for tests of malformed input)."""
        self.sock.sendto(bytes(data), self.addr)

    def _heartbeat_if_due(self) -> None:
        now = time.monotonic()
        if now >= self._next_heartbeat_wall:
            m = self._m
            self._send(self.mav.heartbeat_encode(m.MAV_TYPE_ONBOARD_CONTROLLER,
                                                 m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE))
            self._next_heartbeat_wall = now + 1.0

    def _pump(self, timeout_s: float = 0.0) -> None:
        """Receive whatever has arrived (waiting up to ``timeout_s`` for the first datagram)."""
        self._heartbeat_if_due()
        for data in datagrams_from(self.sock, self.addr, timeout_s):
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:
                msgs = []
            reset_parser(self.mav)
            for msg in msgs:
                self._handle(msg)

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        m = self._m
        if kind in _STATE_FIELDS and not _usable(msg, kind):
            # a NaN (or a zero quaternion) is dropped, never kept as the latest state: the
            # previous good message stands until the next good one
            self.dropped_messages += 1
            return
        if kind == "ATTITUDE_QUATERNION":
            self._att = msg
            self._t_att = msg.time_boot_ms / 1000.0
        elif kind == "LOCAL_POSITION_NED":
            self._pos = msg
            self._t_pos = msg.time_boot_ms / 1000.0
        elif kind == "ACTUATOR_CONTROL_TARGET":
            self._act = msg
            self._t_act = msg.time_usec / 1e6
        elif kind == "DISTANCE_SENSOR":
            d = msg.current_distance
            self._range_m = d / 100.0 if msg.min_distance <= d <= msg.max_distance else math.nan
        elif kind == "EXTENDED_SYS_STATE":
            self._landed = msg.landed_state == m.MAV_LANDED_STATE_ON_GROUND
        elif kind == "HEARTBEAT":
            if msg.autopilot == m.MAV_AUTOPILOT_PX4:
                self.heartbeats_in += 1
                self._armed = bool(msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
                self._mode = decode_custom_mode(msg.custom_mode)
                self._failsafe = msg.system_status == m.MAV_STATE_CRITICAL
        elif kind == "COMMAND_ACK":
            self._acks[int(msg.command)] = int(msg.result)
        elif kind == "STATUSTEXT":
            self.statustexts.append(msg.text)

    def _telemetry_t(self) -> float:
        return min(self._t_att, self._t_pos, self._t_act)

    # -- link ------------------------------------------------------------------------------
    def connect(self, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._pump(0.05)
            if self.heartbeats_in and math.isfinite(self._telemetry_t()):
                return
            if self.process is not None and self.process.poll() is not None:
                raise LinkTimeout(f"the autopilot process exited with code "
                                  f"{self.process.returncode}")
            self._next_heartbeat_wall = min(self._next_heartbeat_wall, time.monotonic() + 0.2)
        raise LinkTimeout(f"no HEARTBEAT and telemetry from the autopilot at "
                          f"{self.addr[0]}:{self.addr[1]} within {timeout_s:g} s")

    def camera_link(self):
        """The companion's end of the autopilot process's camera channel
        (:class:`~pinnvs.px4.camera_link.UdpCameraLink`, subscribed on first call)."""
        if self._camera is None:
            if self.camera_port is None:
                return super().camera_link()
            from .camera_link import UdpCameraLink
            self._camera = UdpCameraLink(self.camera_port, speed=self.speed,
                                         description=self._camera_description)
        return self._camera

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.sock.close()
        if self._camera is not None:
            self._camera.close()
        if self.process is not None:
            self.process.terminate()
            try:
                self.process.communicate(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.communicate(timeout=5)
        if self.stderr_file is not None:
            self.stderr_file.close()

    def alive(self) -> bool:
        """The autopilot process (if owned) is still running."""
        return self.process is None or self.process.poll() is None

    # -- commands --------------------------------------------------------------------------
    def command_long(self, command: int, *params: float, name: str = "command") -> CommandResult:
        """Send ``COMMAND_LONG`` (retrying, with ``confirmation`` counting up) and return the
        acknowledged result; raise :class:`LinkTimeout` if no ACK comes."""
        p = list(params) + [0.0] * (7 - len(params))
        for confirmation in range(3):
            self._acks.pop(command, None)
            self._send(self.mav.command_long_encode(*self.target, command, confirmation, *p))
            deadline = time.monotonic() + self.command_timeout_s
            while time.monotonic() < deadline:
                self._pump(0.02)
                if command in self._acks:
                    result = CommandResult(self._acks.pop(command))
                    self._pump(0.0)
                    return result
        raise LinkTimeout(f"no COMMAND_ACK for {name} ({command}) after 3 tries")

    def _checked(self, name: str, command: int, *params: float) -> None:
        n0 = self.heartbeats_in
        result = self.command_long(command, *params, name=name)
        if result is not CommandResult.ACCEPTED:
            raise CommandRejected(name, result)
        # the autopilot sends a HEARTBEAT (the new mode / arming state) right after the ACK
        deadline = time.monotonic() + 0.3
        while self.heartbeats_in == n0 and time.monotonic() < deadline:
            self._pump(0.01)

    def _set_mode(self, name: str, mode: Px4Mode) -> None:
        main, sub = mode.value
        self._checked(name, self._m.MAV_CMD_DO_SET_MODE,
                      float(self._m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub))

    def arm(self) -> None:
        self._checked("arm", self._m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    def disarm(self) -> None:
        self._checked("disarm", self._m.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)

    def start_offboard(self) -> None:
        self._set_mode("start_offboard", Px4Mode.OFFBOARD)

    def stop_offboard(self) -> None:
        self._set_mode("stop_offboard", Px4Mode.HOLD)

    def land(self) -> None:
        self._checked("land", self._m.MAV_CMD_NAV_LAND)

    # -- setpoints -------------------------------------------------------------------------
    def _time_boot_ms(self) -> int:
        t = self._telemetry_t()
        return int(round(t * 1000)) if math.isfinite(t) else 0

    def send_attitude_target(self, thrust_N: float, q_wb=None, euler_rad=None,
                             yaw_rate_rad_s: float | None = None) -> None:
        q = self._attitude_quaternion(q_wb, euler_rad)
        q_ned, thrust_norm = attitude_target_to_px4(q, thrust_N, self.params)
        mask = TYPE_MASK_ATTITUDE_THRUST
        yaw_rate_frd = 0.0
        if yaw_rate_rad_s is not None:
            if not math.isfinite(yaw_rate_rad_s):
                raise ValueError(f"yaw_rate_rad_s [rad/s] must be finite, got {yaw_rate_rad_s!r}")
            mask &= ~TYPE_MASK_YAW_RATE_IGNORE
            yaw_rate_frd = yaw_rate_to_px4(yaw_rate_rad_s)
        self._send(self.mav.set_attitude_target_encode(
            self._time_boot_ms(), *self.target, mask, [float(v) for v in q_ned],
            0.0, 0.0, yaw_rate_frd, float(thrust_norm)))
        self._pump(0.0)

    def send_rates_target(self, w_body, thrust_N: float) -> None:
        w_frd, thrust_norm = rates_target_to_px4(w_body, thrust_N, self.params)
        self._send(self.mav.set_attitude_target_encode(
            self._time_boot_ms(), *self.target, TYPE_MASK_RATES_THRUST, [1.0, 0.0, 0.0, 0.0],
            *map(float, w_frd), float(thrust_norm)))
        self._pump(0.0)

    # -- telemetry and time ----------------------------------------------------------------
    def telemetry(self) -> Telemetry:
        self._pump(0.0)
        if not math.isfinite(self._telemetry_t()):
            raise LinkTimeout("no telemetry from the autopilot yet (call connect first)")
        a, p, act = self._att, self._pos, self._act
        s = state_from_px4(np.array([p.x, p.y, p.z]), np.array([p.vx, p.vy, p.vz]),
                           np.array([a.q1, a.q2, a.q3, a.q4]),
                           np.array([a.rollspeed, a.pitchspeed, a.yawspeed]))
        ctrl = np.asarray(act.controls, dtype=float)
        return Telemetry(t=self._telemetry_t(), p_world=s["p_world"], v_world=s["v_world"],
                         q_wb=s["q_wb"], w_body=s["w_body"], range_m=self._range_m,
                         thrust_N=normalized_to_thrust_N(ctrl[3], self.params),
                         moments_body_Nm=normalized_to_moments(ctrl[0:3], self.params),
                         armed=self._armed, mode=self._mode, failsafe=self._failsafe,
                         landed=self._landed)

    def wait(self, duration_s: float) -> Telemetry:
        """Wait until the autopilot's clock has advanced ``duration_s`` [s] (as its telemetry
        says); raise :class:`LinkTimeout` if telemetry stops."""
        if not duration_s >= 0:
            raise ValueError(f"duration_s [s] must be >= 0, got {duration_s!r}")
        self._pump(0.0)
        t0 = self._telemetry_t()
        if not math.isfinite(t0):
            raise LinkTimeout("no telemetry from the autopilot yet (call connect first)")
        target = t0 + duration_s - 1e-6
        wall_limit = time.monotonic() + 5.0 + 3.0 * duration_s / self.speed
        while self._telemetry_t() < target:
            if time.monotonic() > wall_limit:
                raise LinkTimeout(f"autopilot telemetry stopped at t = {self._telemetry_t():.3f} s "
                                  f"(waiting for {target:.3f} s)")
            self._pump(0.05)
        return self.telemetry()

    # PX4's custom mode of a mode, for users writing their own messages
    custom_mode = staticmethod(px4_custom_mode)
