"""A small PX4-like autopilot driving the simulator, in-process or as a MAVLink process.

:class:`Autopilot` is the flight controller's core: PX4's offboard rules
(:class:`~pinnvs.px4.commander.Commander`), its failsafe modes flown by a position cascade
(:class:`~pinnvs.px4.position.PositionHold`), and the inner loops -- the attitude and rate
controllers of :mod:`pinnvs.control.attitude`, standing in for PX4's ``mc_att_control`` and
``mc_rate_control`` -- at 250 Hz, stepping :class:`pinnvs.sim.plant.Plant`. It reads only
the plant's :meth:`~pinnvs.sim.plant.Plant.measure` (state estimate and range), never the truth.

:class:`MavlinkAutopilot` puts it behind MAVLink 2 on UDP, bound to 127.0.0.1 only, the way
PX4 SITL listens for an offboard API: it answers HEARTBEAT with HEARTBEAT (1 Hz, and at once
on a change of mode or arming), takes ``SET_ATTITUDE_TARGET`` (NED/FRD, quaternion scalar
first, normalised thrust) and ``COMMAND_LONG`` (arm/disarm, DO_SET_MODE, NAV_LAND,
NAV_GUIDED_ENABLE) with ``COMMAND_ACK``, and streams ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
DISTANCE_SENSOR, ACTUATOR_CONTROL_TARGET and EXTENDED_SYS_STATE once per outer-loop period
(50 Hz, stamped with the period's end), STATUSTEXT for what the commander did. Bytes that are not MAVLink, frames with a bad
checksum, truncated frames and messages with out-of-range fields are counted and dropped.

Clock: the autopilot's time is the simulator's. The process runs it in step with wall time
times ``speed`` (1 = real time); every PX4 timeout is measured on this clock.

The world's camera is not the autopilot's: the process also owns the simulated world's camera
and the AGV's odometry (:class:`~pinnvs.px4.camera_link.WorldCamera`, made from the plant's
truth with the true camera and its effects) and streams them on a UDP channel of their own
(:class:`~pinnvs.px4.camera_link.UdpCameraServer`), the stand-in for the webcam's cable to the
companion computer and the ground vehicle's radio. The autopilot's loops never read them.

Run it as ``python -m pinnvs.px4.autopilot --port 0`` (0: pick a free port); its first line
on stdout is ``pinnvs-autopilot listening on 127.0.0.1:PORT camera 127.0.0.1:CPORT MODE HZ``
(without the camera part under ``--camera none``).
"""
from __future__ import annotations

import argparse
import math
import select
import signal
import socket
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ..frames import quat_to_euler
from ..params import LOOP_RATES, TABLE_I, LoopRates, MultirotorParams
from .commander import CommandResult, Commander, Px4Timing
from .conventions import (TYPE_MASK_ATTITUDE_IGNORE, TYPE_MASK_BODY_RATES_IGNORE,
                          TYPE_MASK_THROTTLE_IGNORE, TYPE_MASK_YAW_RATE_IGNORE, Px4Mode,
                          attitude_target_from_px4, decode_custom_mode, moments_to_normalized,
                          px4_custom_mode, rates_target_from_px4, state_to_px4,
                          yaw_rate_from_px4)
from .interface import Telemetry
from .position import PositionHold

__all__ = ["AttitudeSetpoint", "RatesSetpoint", "Autopilot", "MavlinkAutopilot",
           "LANDED_RANGE_M", "LOOPBACK", "check_loopback", "reset_parser", "make_autopilot",
           "add_arguments", "run", "main"]

# the loopback UDP helpers live in pinnvs.px4.udp (shared with the camera link, without an
# import cycle); re-exported here for the callers that name them from this module
from .udp import LOOPBACK, check_loopback, datagrams_from  # noqa: E402
#: Land detector: range below this [m] and |v_z| below LANDED_SPEED_MPS means on the ground
#: (at rest the range sensor reads 0.075 m: legs 0.16 m below the centre of mass, sensor 0.06
#: m below it... see pinnvs.sim.scene.GEOMETRY).
LANDED_RANGE_M = 0.20
LANDED_SPEED_MPS = 0.25


@dataclass(frozen=True)
class AttitudeSetpoint:
    """Offboard attitude + thrust setpoint (ENU/FLU, SI): ``q_wb``, ``thrust_N`` [N],
    optional ``yaw_rate`` [rad/s]."""

    q_wb: np.ndarray
    thrust_N: float
    yaw_rate: float | None = None


@dataclass(frozen=True)
class RatesSetpoint:
    """Offboard body-rate + thrust setpoint: ``w_body`` [rad/s] (FLU), ``thrust_N`` [N]."""

    w_body: np.ndarray
    thrust_N: float


def _default_inner_loops(params: MultirotorParams, rates: LoopRates):
    from ..control.attitude import AttitudeController, RateController
    return AttitudeController(params=params, rates=rates), RateController(params=params,
                                                                          rates=rates)


class Autopilot:
    """The flight controller: commander + position cascade + inner loops over a plant.

    Args:
        plant: a :class:`pinnvs.sim.plant.Plant` (reset by the caller, or by
            :meth:`reset_on_ground` / :meth:`reset_in_air`).
        params: the *nominal* vehicle the autopilot is configured for (Table I).
        timing: PX4's offboard-rule parameters.
        rates: loop rates (inner 250 Hz, outer 50 Hz).
        inner_loops: ``(attitude_controller, rate_controller)``; default: pinnvs.control's.
    """

    def __init__(self, plant, params: MultirotorParams = TABLE_I,
                 timing: Px4Timing = Px4Timing(), rates: LoopRates = LOOP_RATES,
                 inner_loops=None):
        self.plant = plant
        self.params = params
        self.rates = rates
        self.commander = Commander(timing)
        self.attitude_ctrl, self.rate_ctrl = (inner_loops if inner_loops is not None
                                              else _default_inner_loops(params, rates))
        self.position = PositionHold(params)
        self.dt_inner = 1.0 / rates.inner_hz
        self.outer_every = int(round(rates.inner_hz / rates.outer_hz))
        if abs(self.outer_every * rates.outer_hz - rates.inner_hz) > 1e-9:
            raise ValueError("the inner-loop rate must be a whole multiple of the outer-loop rate")
        self._ticks = 0
        self._setpoint: AttitudeSetpoint | RatesSetpoint | None = None
        self._hold_p: np.ndarray | None = None
        self._hold_yaw = 0.0
        self._prev_mode: Px4Mode | None = None
        self._att_sp: tuple[np.ndarray, float] | None = None
        self.thrust_N = 0.0
        self.moments_body_Nm = np.zeros(3)
        self.mean_thrust_N = 0.0
        self.mean_moments_body_Nm = np.zeros(3)
        self._sum_thrust, self._sum_moments = 0.0, np.zeros(3)
        #: the world's own devices stepped with the simulation (the camera and the AGV's
        #: odometry, :class:`pinnvs.px4.camera_link.WorldCamera`): called after every tick.
        #: The autopilot calls them and never reads what they make.
        self.after_tick: list = []
        #: the :class:`~pinnvs.px4.camera_link.WorldCamera` of this simulated world, if any
        self.world_camera = None
        #: a :class:`pinnvs.px4.ulog.UlogRecorder`: when set, every outer period is logged as
        #: PX4 logs it (state at the period's start, the mean command held over it)
        self.ulog = None
        self._ulog_state = None
        self.meas = plant.measure()

    # -- starting states ---------------------------------------------------------------------
    def reset_on_ground(self, xy_world=(0.0, 0.0), yaw_rad: float = 0.0, rest_z_m: float = 0.175,
                        settle_s: float = 0.2) -> None:
        """Put the vehicle on the ground, disarmed, in POSCTL, and let it settle."""
        self.plant.reset(p_world=(xy_world[0], xy_world[1], rest_z_m), yaw_rad=yaw_rad)
        for _ in range(int(round(settle_s / self.dt_inner))):
            self.plant.step(0.0, np.zeros(3), self.dt_inner)
        self.meas = self.plant.measure()
        self._restart_world()

    def reset_in_air(self, p_world=(0.0, 0.0, 2.0), yaw_rad: float = 0.0) -> None:
        """Start hovering at ``p_world``, armed, in HOLD: as if it had taken off already (saves
        a take-off in short tests and sweeps; a real flight starts on the ground)."""
        self.plant.reset(p_world=p_world, yaw_rad=yaw_rad)
        t = self.plant.t
        self.commander.request_arm(t, True)
        self.commander.request_mode(t, Px4Mode.HOLD)
        self.meas = self.plant.measure()
        self._restart_world()

    def _restart_world(self) -> None:
        if self.world_camera is not None:
            self.world_camera.restart()

    # -- inputs ------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """The autopilot's clock = the simulator's time [s]."""
        return self.plant.t

    def landed(self) -> bool:
        """Land detector: range sensor close to the ground and hardly moving vertically."""
        r = self.meas.range_m
        return bool(math.isfinite(r) and r < LANDED_RANGE_M
                    and abs(self.meas.v_world[2]) < LANDED_SPEED_MPS)

    def set_setpoint(self, sp: AttitudeSetpoint | RatesSetpoint) -> None:
        """An offboard setpoint from the companion (also its proof of life)."""
        if not np.isfinite(sp.thrust_N) or sp.thrust_N < 0:
            raise ValueError(f"setpoint thrust_N [N] must be finite and >= 0, got {sp.thrust_N!r}")
        self.commander.on_setpoint(self.t)
        self._setpoint = sp

    def command_mode(self, mode: Px4Mode) -> CommandResult:
        return self.commander.request_mode(self.t, mode)

    def command_arm(self, arm: bool) -> CommandResult:
        return self.commander.request_arm(self.t, arm, landed=self.landed())

    # -- the loops ---------------------------------------------------------------------------
    def _outer(self) -> None:
        c = self.commander
        c.update(self.t, self.landed())
        m = self.meas
        if c.mode is not self._prev_mode:
            # entering a mode flown by the position cascade: hold here, keep the heading
            self._hold_p = m.p_world.copy()
            self._hold_yaw = float(quat_to_euler(m.q_wb)[2])
            self.position.reset()
            self._prev_mode = c.mode
        self._att_sp = None
        if not c.armed or c.mode is Px4Mode.OFFBOARD:
            return
        if c.mode is Px4Mode.POSCTL and self.landed():
            self._att_sp = (m.q_wb, 0.0)      # armed on the ground: idle
            return
        dt = 1.0 / self.rates.outer_hz
        descend = self.position.gains.land_speed if c.mode is Px4Mode.LAND else None
        self._att_sp = self.position.update(m.p_world, m.v_world, self._hold_p, self._hold_yaw,
                                            dt, descend_mps=descend)

    def tick(self) -> None:
        """One inner-loop period (1/250 s): outer loop when due, inner loop, physics."""
        self.meas = m = self.plant.measure()
        if self._ticks % self.outer_every == 0:
            self._outer()
            if self.ulog is not None:
                self._ulog_state = (m.t, m.p_world.copy(), m.v_world.copy(), m.q_wb.copy(),
                                    m.w_body.copy(), self.landed())
        self._ticks += 1
        c = self.commander
        thrust, moments = 0.0, np.zeros(3)
        if c.armed:
            if c.mode is Px4Mode.OFFBOARD and self._setpoint is not None:
                sp = self._setpoint
                thrust = sp.thrust_N
                if isinstance(sp, AttitudeSetpoint):
                    moments = self.attitude_ctrl.moments(m.q_wb, m.w_body, sp.q_wb,
                                                         yaw_rate_des=sp.yaw_rate)
                else:
                    moments = self.rate_ctrl.moments(m.w_body, sp.w_body)
            elif self._att_sp is not None:
                q_des, thrust = self._att_sp
                moments = self.attitude_ctrl.moments(m.q_wb, m.w_body, q_des)
            if thrust <= 0.0:
                moments = np.zeros(3)
        self.thrust_N = min(float(thrust), 4.0 * self.params.max_rotor_thrust_N)
        self.moments_body_Nm = np.asarray(moments, dtype=float)
        self.plant.step(self.thrust_N, self.moments_body_Nm, self.dt_inner)
        self._sum_thrust += self.thrust_N
        self._sum_moments += self.moments_body_Nm
        if self._ticks % self.outer_every == 0:
            # what the actuators were asked for, averaged over the outer period just ended
            self.mean_thrust_N = self._sum_thrust / self.outer_every
            self.mean_moments_body_Nm = self._sum_moments / self.outer_every
            self._sum_thrust, self._sum_moments = 0.0, np.zeros(3)
            if self.ulog is not None and self._ulog_state is not None:
                st = self._ulog_state
                self.ulog.record(*st[:5], self.mean_thrust_N, self.mean_moments_body_Nm, st[5])
        for hook in self.after_tick:
            hook()

    def outer_period_ended(self) -> bool:
        """True right after the tick that closed an outer-loop period (telemetry is due)."""
        return self._ticks % self.outer_every == 0

    def run_for(self, duration_s: float) -> None:
        """Tick for ``duration_s`` [s] of simulated time (rounded to whole inner periods)."""
        for _ in range(int(round(duration_s / self.dt_inner))):
            self.tick()

    def telemetry(self) -> Telemetry:
        m = self.plant.measure()
        c = self.commander
        return Telemetry(t=m.t, p_world=m.p_world, v_world=m.v_world, q_wb=m.q_wb,
                         w_body=m.w_body, range_m=m.range_m, thrust_N=self.mean_thrust_N,
                         moments_body_Nm=self.mean_moments_body_Nm.copy(), armed=c.armed,
                         mode=c.mode, failsafe=c.failsafe, landed=self.landed())


# ==== MAVLink =====================================================================================
def _mavlink_module():
    from pymavlink.dialects.v20 import common
    return common


def reset_parser(mav) -> None:
    """Forget any partial frame in a pymavlink parser (after each UDP datagram)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = _mavlink_module().HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


@dataclass
class LinkStats:
    """What the MAVLink end has seen: packets, messages, and what it dropped."""

    datagrams: int = 0
    messages: int = 0
    bad_datagrams: int = 0
    rejected_messages: int = 0
    heartbeats_in: int = 0
    last_heartbeat_t: float | None = None
    errors: list = field(default_factory=list)


class MavlinkAutopilot:
    """:class:`Autopilot` behind MAVLink 2 on UDP 127.0.0.1 (see the module docstring).

    Args:
        autopilot: the core.
        port: UDP port to bind on 127.0.0.1 (0: a free one; see :attr:`port`).
        speed: simulated seconds per wall-clock second (1 = real time).
        system_id, component_id: this autopilot's MAVLink ids (PX4: 1, 1).
    """

    #: telemetry goes out once per outer-loop period (50 Hz), right after it closes
    HEARTBEAT_HZ = 1.0

    def __init__(self, autopilot: Autopilot, port: int = 0, host: str = LOOPBACK,
                 speed: float = 1.0, system_id: int = 1, component_id: int = 1,
                 camera_port: int | None = None):
        if not speed > 0:
            raise ValueError(f"speed (simulated s per wall s) must be > 0, got {speed!r}")
        self.ap = autopilot
        self.speed = float(speed)
        mav = _mavlink_module()
        self._m = mav
        self.mav = mav.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.system_id = system_id
        host = check_loopback(host)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, int(port)))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.peer: tuple[str, int] | None = None
        self.stats = LinkStats()
        self._next_heartbeat_t = 0.0
        self._events_sent = 0
        self._last_state = None
        self._stop = False
        #: the camera channel (:class:`~pinnvs.px4.camera_link.UdpCameraServer`): its own UDP
        #: socket on 127.0.0.1, streaming the world's camera frames and the AGV's odometry
        self.camera_server = None
        if camera_port is not None and autopilot.world_camera is not None:
            from .camera_link import UdpCameraServer
            self.camera_server = UdpCameraServer(autopilot.world_camera, port=camera_port)

    # -- receiving ---------------------------------------------------------------------------
    def _drain(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:      # e.g. ICMP port unreachable from a gone peer
                self.stats.errors.append(repr(exc))
                return
            if addr[0] != LOOPBACK:
                continue
            self.stats.datagrams += 1
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception as exc:    # pymavlink raises on some malformed frames
                self.stats.bad_datagrams += 1
                self.stats.errors.append(repr(exc))
                reset_parser(self.mav)
                continue
            if not msgs:
                self.stats.bad_datagrams += 1
            # a datagram carries whole frames: never let a truncated one glue to the next
            reset_parser(self.mav)
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    self.stats.bad_datagrams += 1
                    continue
                self.stats.messages += 1
                new_peer = addr != self.peer
                self.peer = addr
                if new_peer:
                    self._heartbeat()       # answer a new companion at once
                try:
                    self._handle(msg)
                except (ValueError, TypeError, OverflowError) as exc:
                    self.stats.rejected_messages += 1
                    self.stats.errors.append(f"{msg.get_type()}: {exc}")
                    self._statustext(f"rejected {msg.get_type()}: {exc}", severity=4)

    def _addressed_to_us(self, msg) -> bool:
        return getattr(msg, "target_system", 0) in (0, self.system_id)

    def _handle(self, msg) -> None:
        ap = self.ap
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.stats.heartbeats_in += 1
            self.stats.last_heartbeat_t = ap.t
        elif kind == "SET_ATTITUDE_TARGET":
            if not self._addressed_to_us(msg):
                return
            self._handle_attitude_target(msg)
        elif kind == "COMMAND_LONG":
            if not self._addressed_to_us(msg):
                return
            try:
                result = self._handle_command(msg)
            except (ValueError, TypeError, OverflowError) as exc:   # e.g. NaN parameters
                self.stats.rejected_messages += 1
                self.stats.errors.append(f"COMMAND_LONG: {exc}")
                result = CommandResult.DENIED
            self._send(self.mav.command_ack_encode(msg.command, int(result), 0, 0,
                                                   msg.get_srcSystem(), msg.get_srcComponent()))
            self._state_changed()

    def _handle_attitude_target(self, msg) -> None:
        ap = self.ap
        mask = int(msg.type_mask)
        prev = ap._setpoint
        if mask & TYPE_MASK_THROTTLE_IGNORE:
            thrust_norm = None
        else:
            thrust_norm = float(msg.thrust)
        if not mask & TYPE_MASK_ATTITUDE_IGNORE:
            q_wb, thrust_N = attitude_target_from_px4(np.array(msg.q, dtype=float),
                                                      0.0 if thrust_norm is None else thrust_norm,
                                                      ap.params)
            if thrust_norm is None:
                thrust_N = prev.thrust_N if prev is not None else 0.0
            yaw_rate = None
            if not mask & TYPE_MASK_YAW_RATE_IGNORE:
                yaw_rate = yaw_rate_from_px4(msg.body_yaw_rate)
            ap.set_setpoint(AttitudeSetpoint(q_wb, thrust_N, yaw_rate))
        elif (mask & TYPE_MASK_BODY_RATES_IGNORE) != TYPE_MASK_BODY_RATES_IGNORE:
            w_frd = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate])
            w_flu, thrust_N = rates_target_from_px4(w_frd, 0.0 if thrust_norm is None
                                                    else thrust_norm, ap.params)
            if thrust_norm is None:
                thrust_N = prev.thrust_N if prev is not None else 0.0
            ap.set_setpoint(RatesSetpoint(w_flu, thrust_N))
        else:
            raise ValueError("type_mask ignores both the attitude and the body rates")

    def _handle_command(self, msg) -> CommandResult:
        m, ap = self._m, self.ap
        cmd = int(msg.command)
        if cmd == m.MAV_CMD_COMPONENT_ARM_DISARM:
            return ap.command_arm(msg.param1 > 0.5)
        if cmd == m.MAV_CMD_DO_SET_MODE:
            if not int(msg.param1) & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return CommandResult.UNSUPPORTED
            mode = decode_custom_mode((int(msg.param2) << 16) | (int(msg.param3) << 24))
            if mode is None:
                return CommandResult.UNSUPPORTED
            return ap.command_mode(mode)
        if cmd == m.MAV_CMD_NAV_LAND:
            return ap.command_mode(Px4Mode.LAND)
        if cmd == m.MAV_CMD_NAV_GUIDED_ENABLE:
            return ap.command_mode(Px4Mode.OFFBOARD if msg.param1 > 0.5 else Px4Mode.HOLD)
        return CommandResult.UNSUPPORTED

    # -- sending -----------------------------------------------------------------------------
    def _send(self, msg) -> None:
        if self.peer is None:
            return
        try:
            self.sock.sendto(msg.pack(self.mav), self.peer)
        except OSError as exc:
            self.stats.errors.append(repr(exc))

    def _time_boot_ms(self) -> int:
        return int(round(self.ap.t * 1000.0))

    def _heartbeat(self) -> None:
        m, c = self._m, self.ap.commander
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if c.armed:
            base |= m.MAV_MODE_FLAG_SAFETY_ARMED
        status = (m.MAV_STATE_CRITICAL if c.failsafe
                  else m.MAV_STATE_ACTIVE if c.armed else m.MAV_STATE_STANDBY)
        self._send(self.mav.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, base,
                                             px4_custom_mode(c.mode), status))

    def _statustext(self, text: str, severity: int = 6) -> None:
        self._send(self.mav.statustext_encode(severity, text[:50].encode()))

    def _state_changed(self) -> None:
        c = self.ap.commander
        state = (c.armed, c.mode, c.failsafe)
        if state != self._last_state:
            self._last_state = state
            self._heartbeat()
        for _, text in c.events[self._events_sent:]:
            self._statustext(text, severity=2 if text.startswith("failsafe") else 6)
        self._events_sent = len(c.events)

    def _telemetry(self) -> None:
        m, ap = self._m, self.ap
        tel = ap.telemetry()
        px4 = state_to_px4(tel.p_world, tel.v_world, tel.q_wb, tel.w_body)
        ms = self._time_boot_ms()
        q, w = px4["q_ned_frd"], px4["w_frd"]
        p, v = px4["p_ned"], px4["v_ned"]
        self._send(self.mav.attitude_quaternion_encode(ms, *map(float, q), *map(float, w)))
        self._send(self.mav.local_position_ned_encode(ms, *map(float, p), *map(float, v)))
        r = tel.range_m
        dist_cm = int(round(r * 100)) if math.isfinite(r) else 4001
        self._send(self.mav.distance_sensor_encode(ms, 5, 4000, min(dist_cm, 65535),
                                                   m.MAV_DISTANCE_SENSOR_LASER, 0,
                                                   m.MAV_SENSOR_ROTATION_PITCH_270, 0))
        controls = [0.0] * 8
        controls[0:3] = map(float, moments_to_normalized(tel.moments_body_Nm, ap.params))
        controls[3] = tel.thrust_N / (4.0 * ap.params.max_rotor_thrust_N)
        self._send(self.mav.actuator_control_target_encode(ms * 1000, 0, controls))
        landed = m.MAV_LANDED_STATE_ON_GROUND if tel.landed else m.MAV_LANDED_STATE_IN_AIR
        self._send(self.mav.extended_sys_state_encode(m.MAV_VTOL_STATE_UNDEFINED, landed))

    # -- the loop ----------------------------------------------------------------------------
    def _periodic(self) -> None:
        t = self.ap.t
        if self.ap.outer_period_ended():
            self._telemetry()
        if t + 1e-9 >= self._next_heartbeat_t:
            self._heartbeat()
            self._next_heartbeat_t = t + 1.0 / self.HEARTBEAT_HZ
        self._state_changed()

    def stop(self) -> None:
        self._stop = True

    def serve(self, duration_s: float | None = None, idle_exit_s: float | None = None) -> None:
        """Run until :meth:`stop`, for ``duration_s`` of simulated time, or until no MAVLink
        message has come for ``idle_exit_s`` wall seconds (so that a spawned autopilot whose
        companion died does not run on forever)."""
        ap = self.ap
        t_start = ap.t
        wall0 = time.monotonic()
        dt = ap.dt_inner
        n_msgs, last_rx = self.stats.messages, wall0
        while not self._stop:
            if duration_s is not None and ap.t - t_start >= duration_s - 1e-9:
                break
            if idle_exit_s is not None:
                now = time.monotonic()
                if self.stats.messages != n_msgs:
                    n_msgs, last_rx = self.stats.messages, now
                elif now - last_rx > idle_exit_s:
                    self.stats.errors.append(f"no message for {idle_exit_s:g} s: exiting")
                    break
            target = t_start + (time.monotonic() - wall0) * self.speed
            n = 0
            cam = self.camera_server
            while ap.t + 0.5 * dt <= target and n < 250:
                self._drain()
                if cam is not None:
                    cam.drain()
                ap.tick()                   # the world camera sends its frame in here,
                self._periodic()            # before the telemetry of the same instant
                n += 1
            wait = max(0.0, (ap.t + dt - target) / self.speed) if n < 250 else 0.0
            try:
                select.select([self.sock], [], [], min(wait, 0.05))
            except InterruptedError:
                pass
            self._drain()

    def close(self) -> None:
        self.sock.close()
        if self.camera_server is not None:
            self.camera_server.close()


# ==== the process =================================================================================
def add_arguments(p: argparse.ArgumentParser) -> None:
    """The command line of ``python -m pinnvs autopilot`` / ``python -m pinnvs.px4.autopilot``."""
    p.add_argument("--port", type=int, default=0, help="UDP port on 127.0.0.1 (0: a free one)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="simulated seconds per wall-clock second (default 1: real time)")
    p.add_argument("--start-altitude", type=float, default=0.0,
                   help="0: start on the ground, disarmed (default); H > 0: start hovering "
                        "at H m, armed, in HOLD")
    p.add_argument("--start-xy", type=float, nargs=2, default=None, metavar=("X", "Y"),
                   help="start position [m] (default: above the AGV's start in the air; "
                        "2R + 1.5 m south of the origin, clear of the AGV, on the ground)")
    p.add_argument("--trajectory", choices=("none", "circle", "cardioid", "lemniscate"),
                   default="none", help="the AGV's path (default: parked at the origin)")
    p.add_argument("--radius", type=float, default=1.0, help="AGV path radius [m]")
    p.add_argument("--agv-speed", type=float, default=0.5, help="AGV path speed [m/s]")
    p.add_argument("--effects", nargs="*", default=(),
                   help="physical effects NAME[:k=v,...] or a preset name, as for simulate")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--camera", choices=("projected", "rendered", "none"), default="projected",
                   help="the world's camera, streamed on its own UDP channel (default "
                        "projected; none: no camera channel)")
    p.add_argument("--camera-hz", type=float, default=None,
                   help="camera frame rate [Hz] (default 50 projected, 30 rendered)")
    p.add_argument("--camera-port", type=int, default=0,
                   help="UDP port of the camera channel on 127.0.0.1 (0: a free one)")
    p.add_argument("--estimator-noise", choices=("none", "typical"), default="none",
                   help="errors on the state estimate the autopilot reports "
                        "(pinnvs.sim.plant.EstimatorNoise; default none)")
    p.add_argument("--com-of-loss-t", type=float, default=Px4Timing.com_of_loss_t,
                   help="COM_OF_LOSS_T [s]: setpoint silence before the failsafe (PX4: 1)")
    p.add_argument("--com-fail-act-t", type=float, default=Px4Timing.com_fail_act_t,
                   help="COM_FAIL_ACT_T [s]: hold before the failsafe lands (PX4: 5)")
    p.add_argument("--com-disarm-land", type=float, default=Px4Timing.com_disarm_land,
                   help="COM_DISARM_LAND [s]: on the ground before auto-disarm (PX4: 2)")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this much simulated time [s] (default: run until killed)")
    p.add_argument("--ulog", default=None, metavar="PATH.ulg",
                   help="write the flight as a PX4 ULog here when the autopilot stops")
    p.add_argument("--idle-exit", type=float, default=None,
                   help="exit when no MAVLink message has come for this many wall seconds "
                        "(default: never)")


def _effects_from_args(specs, seed: int):
    from ..sim.runner import resolve_effects
    return resolve_effects(list(specs), np.random.default_rng(seed))


def make_autopilot(start_altitude_m: float = 0.0, trajectory: str = "none", radius_m: float = 1.0,
                   agv_speed_mps: float = 0.5, effects=(), seed: int = 0,
                   timing: Px4Timing = Px4Timing(), params: MultirotorParams = TABLE_I,
                   start_xy_m=None, camera: str | None = "projected",
                   camera_hz: float | None = None, estimator_noise=None) -> Autopilot:
    """Plant + autopilot, in the starting state asked for (ground or hovering).

    Args:
        start_altitude_m: 0: on the ground, disarmed, in POSCTL; H > 0: hovering at z = H m,
            armed, in HOLD (:meth:`Autopilot.reset_in_air`).
        trajectory, radius_m, agv_speed_mps: the AGV's path (``"none"``: parked at the origin).
        effects: :class:`~pinnvs.effects.base.Effect` objects, ``"name:k=v,..."`` specs or
            preset names (``"gazebo"``, ``"real"``), as for ``python -m pinnvs simulate``.
        start_xy_m: where to start (x, y) [m]. Default: in the air, above the AGV's start (as
            :func:`pinnvs.sim.runner.fly` starts); on the ground, ``2 R + 1.5`` m south of the
            origin, clear of every path (all lie within ``2 R`` of the origin) and of the
            parked AGV.
        camera: the world's camera, ``"projected"`` or ``"rendered"``
            (:class:`~pinnvs.px4.camera_link.WorldCamera`, attached as
            :attr:`Autopilot.world_camera` and stepped after every tick); ``None``: none.
        camera_hz: its frame rate [Hz] (default 50 projected, 30 rendered).
        estimator_noise: :class:`~pinnvs.sim.plant.EstimatorNoise`, ``"typical"`` or ``None``
            (a perfect estimate): errors on what the autopilot measures and reports.
    """
    import os
    os.environ.setdefault("MUJOCO_GL", "egl")
    from ..sim.plant import EstimatorNoise, Plant
    traj = None
    if trajectory != "none":
        from ..sim.trajectories import make_trajectory
        traj = make_trajectory(trajectory, radius_m=radius_m, speed_mps=agv_speed_mps)
    if isinstance(estimator_noise, str):
        if estimator_noise not in ("none", "typical"):
            raise ValueError(f"estimator_noise must be 'none', 'typical' or an EstimatorNoise, "
                             f"got {estimator_noise!r}")
        estimator_noise = EstimatorNoise.typical() if estimator_noise == "typical" else None
    plant = Plant(params=params, effects=_effects_from_args(effects, seed), seed=seed,
                  agv_trajectory=traj, estimator_noise=estimator_noise)
    ap = Autopilot(plant, params=params, timing=timing)
    if camera is not None and camera != "none":
        from .camera_link import WorldCamera
        ap.world_camera = WorldCamera(plant, camera, camera_hz=camera_hz,
                                      odometry_hz=ap.rates.outer_hz)
        ap.after_tick.append(ap.world_camera.poll)
    agv0 = np.zeros(2) if traj is None else np.asarray(traj.position(0.0), dtype=float)
    if start_altitude_m > 0:
        xy = agv0 if start_xy_m is None else np.asarray(start_xy_m, dtype=float)
        ap.reset_in_air(p_world=(xy[0], xy[1], float(start_altitude_m)))
    else:
        xy = (np.array([0.0, -(2.0 * radius_m + 1.5)]) if start_xy_m is None
              else np.asarray(start_xy_m, dtype=float))
        ap.reset_on_ground(xy_world=xy)
    return ap


def run(args: argparse.Namespace) -> int:
    """Serve until killed (SIGTERM/SIGINT) or for ``--duration``; print the link's counts."""
    timing = Px4Timing(com_of_loss_t=args.com_of_loss_t, com_fail_act_t=args.com_fail_act_t,
                       com_disarm_land=args.com_disarm_land)
    ap = make_autopilot(args.start_altitude, args.trajectory, args.radius, args.agv_speed,
                        args.effects, args.seed, timing, start_xy_m=args.start_xy,
                        camera=args.camera, camera_hz=args.camera_hz,
                        estimator_noise=args.estimator_noise)
    if getattr(args, "ulog", None):
        from .ulog import UlogRecorder
        ap.ulog = UlogRecorder(ap.params)
    server = MavlinkAutopilot(ap, port=args.port, speed=args.speed,
                              camera_port=args.camera_port)
    line = f"pinnvs-autopilot listening on {LOOPBACK}:{server.port}"
    if server.camera_server is not None:
        line += (f" camera {LOOPBACK}:{server.camera_server.port} "
                 f"{ap.world_camera.mode} {ap.world_camera.camera_hz:g}")
    print(line, flush=True)
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    try:
        server.serve(args.duration, idle_exit_s=args.idle_exit)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        ap.plant.close()
        if ap.ulog is not None and len(ap.ulog):
            print(f"wrote {ap.ulog.write(args.ulog)}", flush=True)
    s = server.stats
    print(f"pinnvs-autopilot stopped at t = {ap.t:.3f} s: {s.messages} messages, "
          f"{s.bad_datagrams} bad datagrams, {s.rejected_messages} rejected", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pinnvs.px4.autopilot",
                                description="A PX4-like autopilot over MAVLink/UDP on 127.0.0.1 "
                                            "driving the pinnvs MuJoCo simulator.")
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
