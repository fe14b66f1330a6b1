"""The camera cable and the AGV's odometry: what the world sends the companion computer.

On the paper's vehicle the webcam is plugged into the companion computer (the Jetson Nano),
not the Pixhawk, and a real ground vehicle can broadcast its own odometry. Neither comes from
the flight controller. In simulation both are made where the world is, next to the plant
(the simulator process, the same one the PX4-like autopilot runs in), from the *true*
state, and cross to the companion over their own channel:

* :class:`WorldCamera` (world side) takes frames with :mod:`pinnvs.sim.vision`'s camera
  classes on the plant (``projected`` or ``rendered``), exactly as :func:`pinnvs.sim.runner.fly`
  does: the true camera (:attr:`~pinnvs.sim.plant.Plant.camera_truth`, which camera effects
  may change) and every effect's ``corrupt_pixels`` (noise, dropouts, latency). It also reads
  the AGV's odometry (marker centre, velocity, heading) once per outer-loop period. The
  autopilot never reads either.
* :class:`InProcessCameraLink` is the companion's end when the world is in this process;
  :class:`UdpCameraLink` is the companion's end of a UDP socket on 127.0.0.1, the stand-in
  for the camera's USB cable and the AGV's radio, fed by :class:`UdpCameraServer` in the
  autopilot process. It is a channel of its own, not MAVLink: the MAVLink link stays what
  PX4 speaks.

Both links hand the companion the same two things, and nothing else: the latest
:class:`~pinnvs.sim.vision.CameraFrame` (time-stamped corner pixels and the visible flag) and
the latest :class:`AgvOdometry`.

Wire format (little-endian, one message per datagram): a 10-byte header ``b"PNVC"``, version
``uint8`` = 1, kind ``uint8``, sequence number ``uint32``, then

* kind 1, FRAME: ``t`` [s], ``t_next`` [s] (when the next frame is due), ``visible``
  (``uint8``), the 4 corners ``u0 v0 ... u3 v3`` [px] (``float64``; NaN when not visible);
* kind 2, AGV_ODOMETRY: ``t`` [s], marker centre ``x y z`` [m] (world ENU), ``vx vy``
  [m/s], heading [rad];
* kind 3, SUBSCRIBE (companion -> world): no payload; the world streams to its sender.

A datagram of the wrong size, magic, version or kind, or with a non-finite time, is counted
and dropped.
"""
from __future__ import annotations

import math
import socket
import struct
import time
from dataclasses import dataclass

import numpy as np

from ..sim.vision import CameraFrame
from .udp import LOOPBACK, check_loopback, datagrams_from

__all__ = ["AgvOdometry", "WorldCamera", "CameraLink", "InProcessCameraLink",
           "UdpCameraServer", "UdpCameraLink", "encode_frame", "encode_odometry",
           "encode_subscribe", "decode_message", "CameraLinkError"]

_MAGIC = b"PNVC"
_VERSION = 1
KIND_FRAME, KIND_ODOMETRY, KIND_SUBSCRIBE = 1, 2, 3
_HEADER = struct.Struct("<4sBBI")
_FRAME = struct.Struct("<ddB8d")
_ODOM = struct.Struct("<d3d2dd")
_SIZES = {KIND_FRAME: _HEADER.size + _FRAME.size, KIND_ODOMETRY: _HEADER.size + _ODOM.size,
          KIND_SUBSCRIBE: _HEADER.size}


class CameraLinkError(ValueError):
    """A camera-channel datagram that is not one of ours."""


@dataclass(frozen=True)
class AgvOdometry:
    """What the ground vehicle broadcasts about its marker (world ENU, SI units).

    Attributes:
        t: time of the reading [s].
        p_world: marker centre (3,) [m].
        v_world_xy: horizontal velocity (2,) [m/s].
        heading_rad: heading [rad] (0: east, counter-clockwise).
    """

    t: float
    p_world: np.ndarray
    v_world_xy: np.ndarray
    heading_rad: float


# -- the wire --------------------------------------------------------------------------------
def encode_frame(frame: CameraFrame, t_next: float, seq: int = 0) -> bytes:
    """One FRAME datagram: the frame's time, the next frame's due time [s], the corners [px]."""
    uv = np.asarray(frame.uv_px, dtype=float).reshape(8)
    return (_HEADER.pack(_MAGIC, _VERSION, KIND_FRAME, seq & 0xFFFFFFFF)
            + _FRAME.pack(float(frame.t), float(t_next), int(bool(frame.visible)), *uv))


def encode_odometry(odo: AgvOdometry, seq: int = 0) -> bytes:
    """One AGV_ODOMETRY datagram."""
    return (_HEADER.pack(_MAGIC, _VERSION, KIND_ODOMETRY, seq & 0xFFFFFFFF)
            + _ODOM.pack(float(odo.t), *map(float, odo.p_world), *map(float, odo.v_world_xy),
                         float(odo.heading_rad)))


def encode_subscribe() -> bytes:
    """The companion's SUBSCRIBE datagram (the world then streams to its sender)."""
    return _HEADER.pack(_MAGIC, _VERSION, KIND_SUBSCRIBE, 0)


def decode_message(data: bytes):
    """``(kind, payload)`` of one datagram: ``(1, (CameraFrame, t_next))``,
    ``(2, AgvOdometry)`` or ``(3, None)``; raise :class:`CameraLinkError` on anything else."""
    if len(data) < _HEADER.size:
        raise CameraLinkError(f"datagram of {len(data)} bytes is shorter than the "
                              f"{_HEADER.size}-byte header")
    magic, version, kind, _ = _HEADER.unpack_from(data)
    if magic != _MAGIC or version != _VERSION:
        raise CameraLinkError(f"bad magic/version {magic!r}/{version}")
    if kind not in _SIZES:
        raise CameraLinkError(f"unknown message kind {kind}")
    if len(data) != _SIZES[kind]:
        raise CameraLinkError(f"message kind {kind} must be {_SIZES[kind]} bytes, "
                              f"got {len(data)}")
    if kind == KIND_SUBSCRIBE:
        return kind, None
    if kind == KIND_FRAME:
        t, t_next, vis, *uv = _FRAME.unpack_from(data, _HEADER.size)
        if not (math.isfinite(t) and math.isfinite(t_next)):
            raise CameraLinkError(f"FRAME time t = {t!r} s / t_next = {t_next!r} s not finite")
        uv_px = np.array(uv, dtype=float).reshape(4, 2)
        visible = bool(vis) and bool(np.all(np.isfinite(uv_px)))
        if not visible:
            uv_px = np.full((4, 2), np.nan)
        return kind, (CameraFrame(t, uv_px, visible), t_next)
    t, x, y, z, vx, vy, yaw = _ODOM.unpack_from(data, _HEADER.size)
    if not all(map(math.isfinite, (t, x, y, z, vx, vy, yaw))):
        raise CameraLinkError("AGV_ODOMETRY has a non-finite field")
    return kind, AgvOdometry(t, np.array([x, y, z]), np.array([vx, vy]), yaw)


# -- the world side --------------------------------------------------------------------------
class WorldCamera:
    """The true camera and the AGV's odometry, on the simulator side of the world.

    Args:
        plant: the :class:`~pinnvs.sim.plant.Plant` (the world).
        mode: ``"projected"`` or ``"rendered"`` (:func:`pinnvs.sim.vision.make_camera`).
        camera_hz: frame rate [Hz]; default: 50 (the outer-loop rate) for ``projected``,
            :data:`~pinnvs.sim.vision.WEBCAM_FPS` (30) for ``rendered``, as in ``fly``.
        odometry_hz: AGV odometry rate [Hz] (default 50).

    Call :meth:`poll` after every simulation step (the autopilot's ``after_tick`` hook does):
    a frame is taken once the plant's clock reaches the next frame time, odometry likewise.
    """

    def __init__(self, plant, mode: str = "projected", camera_hz: float | None = None,
                 odometry_hz: float = 50.0):
        from ..sim.vision import WEBCAM_FPS, make_camera
        if camera_hz is None:
            camera_hz = WEBCAM_FPS if mode == "rendered" else 50.0
        if not (camera_hz > 0 and math.isfinite(camera_hz)):
            raise ValueError(f"camera_hz [Hz] must be > 0, got {camera_hz!r}")
        if not (odometry_hz > 0 and math.isfinite(odometry_hz)):
            raise ValueError(f"odometry_hz [Hz] must be > 0, got {odometry_hz!r}")
        self.plant = plant
        self.mode = mode
        self.camera_hz = float(camera_hz)
        self.odometry_hz = float(odometry_hz)
        self.camera = make_camera(mode, plant)
        self._eps = 0.25 * plant.dt
        self.frame: CameraFrame | None = None
        self.odometry: AgvOdometry | None = None
        #: called with each new frame / odometry (the UDP server sends them)
        self.on_frame = None
        self.on_odometry = None
        self.restart()

    def restart(self) -> None:
        """Start the frame and odometry clocks at the plant's time now (after a reset)."""
        t0 = self.plant.t
        self._t0 = t0
        self._n_frames = self._n_odo = 0
        self.frame = self.odometry = None
        self.poll()

    def _due(self, n: int, hz: float) -> float:
        return self._t0 + n / hz

    def next_frame_t(self) -> float:
        """When the next frame will be taken [s]."""
        return self._due(self._n_frames, self.camera_hz)

    def poll(self) -> None:
        """Take the frame / odometry reading that is due at the plant's time now, if any."""
        t = self.plant.t
        if t + self._eps >= self.next_frame_t():
            self.frame = self.camera.observe()
            self._n_frames += 1
            while self.next_frame_t() <= t + self._eps:      # never fall behind
                self._n_frames += 1
            if self.on_frame is not None:
                self.on_frame(self.frame, self.next_frame_t())
        if t + self._eps >= self._due(self._n_odo, self.odometry_hz):
            c, v, yaw = self.plant.agv_state()
            self.odometry = AgvOdometry(t, c, np.asarray(v, dtype=float), float(yaw))
            self._n_odo += 1
            while self._due(self._n_odo, self.odometry_hz) <= t + self._eps:
                self._n_odo += 1
            if self.on_odometry is not None:
                self.on_odometry(self.odometry)

    def describe(self) -> str:
        return f"{self.mode} ({self.camera_hz:g} Hz, world side, true camera)"

    def close(self) -> None:
        self.camera.close()                # (the rendered one releases the plant's renderer)


# -- the companion side ----------------------------------------------------------------------
class CameraLink:
    """The companion's end of the camera cable and the AGV's radio (see module docstring)."""

    #: how the frames were made, for the log's sidecar
    description = "camera"

    def frame(self, t_now: float) -> CameraFrame:
        """The latest frame taken at or before ``t_now`` [s] (a not-visible frame if none)."""
        raise NotImplementedError

    def odometry(self, t_now: float) -> AgvOdometry | None:
        """The latest AGV odometry at or before ``t_now`` [s] (None if none yet)."""
        raise NotImplementedError

    def close(self) -> None:
        pass


def _no_frame(t: float) -> CameraFrame:
    return CameraFrame(t, np.full((4, 2), np.nan), False)


class InProcessCameraLink(CameraLink):
    """The companion's end when the world (a :class:`WorldCamera`) is in this process."""

    def __init__(self, world: WorldCamera):
        self._world = world
        self.description = world.describe()

    def frame(self, t_now: float) -> CameraFrame:
        f = self._world.frame
        if f is None or f.t > t_now + 1e-9:
            return _no_frame(t_now)
        return CameraFrame(f.t, np.array(f.uv_px, dtype=float), f.visible)

    def odometry(self, t_now: float) -> AgvOdometry | None:
        o = self._world.odometry
        return None if o is None or o.t > t_now + 1e-9 else o


class UdpCameraServer:
    """The world end of the camera channel: a UDP socket on 127.0.0.1 that streams a
    :class:`WorldCamera`'s frames and odometry to whoever sent SUBSCRIBE last."""

    def __init__(self, world: WorldCamera, port: int = 0):
        self.world = world
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, int(port)))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.peer: tuple[str, int] | None = None
        self.bad_datagrams = 0
        self.sent = 0
        self._seq = 0
        world.on_frame = self._send_frame
        world.on_odometry = self._send_odometry

    def drain(self) -> None:
        """Read SUBSCRIBE requests (anything else is counted and dropped)."""
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError, ConnectionError):
                return
            except OSError:
                return
            if addr[0] != "127.0.0.1":
                continue
            try:
                kind, _ = decode_message(data)
            except CameraLinkError:
                self.bad_datagrams += 1
                continue
            if kind == KIND_SUBSCRIBE:
                self.peer = addr
            else:
                self.bad_datagrams += 1

    def _send(self, data: bytes) -> None:
        if self.peer is None:
            return
        try:
            self.sock.sendto(data, self.peer)
            self.sent += 1
        except OSError:
            pass
        self._seq += 1

    def _send_frame(self, frame: CameraFrame, t_next: float) -> None:
        self._send(encode_frame(frame, t_next, self._seq))

    def _send_odometry(self, odo: AgvOdometry) -> None:
        self._send(encode_odometry(odo, self._seq))

    def close(self) -> None:
        self.sock.close()


class UdpCameraLink(CameraLink):
    """The companion's end of the camera channel on 127.0.0.1:``port``.

    Args:
        port: the world's camera port (the autopilot process prints it).
        speed: simulated seconds per wall second (scales the wait for a due frame).
        wait_s: at most this many wall seconds (times 1/speed) to wait for a frame that is due
            by ``t_now`` but has not arrived yet (it travels beside the telemetry, on its own
            socket, so it may come a moment later).
    """

    def __init__(self, port: int, speed: float = 1.0, wait_s: float = 0.05,
                 description: str = "camera over UDP"):
        self.addr = (check_loopback(LOOPBACK), int(port))
        self.speed = float(speed)
        self.wait_s = float(wait_s)
        self.description = description
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.setblocking(False)
        self.bad_datagrams = 0
        self.frames_in = 0
        self._frames: list[tuple[CameraFrame, float]] = []      # (frame, t_next), in order
        self._odo: list[AgvOdometry] = []
        self.subscribe()

    def subscribe(self) -> None:
        self.sock.sendto(encode_subscribe(), self.addr)

    def _pump(self, timeout_s: float = 0.0) -> None:
        for data in datagrams_from(self.sock, self.addr, timeout_s):
            try:
                kind, msg = decode_message(data)
            except CameraLinkError:
                self.bad_datagrams += 1
                continue
            if kind == KIND_FRAME:
                self.frames_in += 1
                self._frames.append(msg)
                del self._frames[:-64]
            elif kind == KIND_ODOMETRY:
                self._odo.append(msg)
                del self._odo[:-64]

    def _latest_frame(self, t_now: float):
        for f, t_next in reversed(self._frames):
            if f.t <= t_now + 1e-9:
                return f, t_next
        return None

    def frame(self, t_now: float) -> CameraFrame:
        if self.frames_in == 0:
            self.subscribe()               # (again: a datagram can be lost)
        self._pump(0.0)
        deadline = time.monotonic() + self.wait_s / self.speed
        while True:
            got = self._latest_frame(t_now)
            # a newer frame is due by t_now: it is on its way
            due = got is None or got[1] <= t_now + 1e-6
            if not due or time.monotonic() >= deadline:
                break
            self._pump(0.005)
        if got is None:
            return _no_frame(t_now)
        return got[0]

    def odometry(self, t_now: float) -> AgvOdometry | None:
        self._pump(0.0)
        for o in reversed(self._odo):
            if o.t <= t_now + 1e-9:
                return o
        return None

    def close(self) -> None:
        self.sock.close()
