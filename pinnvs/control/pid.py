"""Cascaded PID on the nominal dynamics: track the AGV from the image, or land on it.

These are the paper's data-collection flights for the data set D (Section V-A: "a
conventional PID controller is implemented on the nominal dynamics ... when conducting the
landing trials") and the tracking task of Section VI-B, flown at the 50 Hz outer loop:

1. **target from the image** (:func:`target_from_marker`): the marker's pixel centroid and its
   apparent size (the marker's side is known) give the target's position relative to the camera;
   rotated by the estimated attitude it is a world-frame offset. An alpha-beta filter turns it
   into a target position and velocity estimate that coasts through missing frames.
2. **position PID** -> desired acceleration (world) ``a_des = K_p e + K_d (v_t - v) + K_i int e``;
   altitude from the state estimate (a barometer/EKF in a real vehicle).
3. **thrust and attitude** (:func:`thrust_attitude_from_acceleration`): the standard inverse
   of the translational part of Eq. 4, ``m (a + g e_3) = u_T R e_3``: the thrust is the
   projection on the body z axis, the desired body z axis is along the needed force, the yaw
   is held.
4. the runner's 250 Hz :class:`~pinnvs.control.attitude.AttitudeController` makes the moments.

Landing (``task="land"``): track, and once centred descend at ``descent_mps``; below the
height at which the marker leaves the image it keeps the last target-velocity estimate; on
touch-down (range below ``touchdown_range_m``) it cuts the thrust and reports
:attr:`ImagePID.finished`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from ..frames import R_BODY_CAM_NOMINAL, quat_to_rotmat, rotmat_to_quat
from ..params import TABLE_I, MultirotorParams
from .base import Command, Controller, Observation

__all__ = ["PositionGains", "ImagePID", "thrust_attitude_from_acceleration",
           "target_from_marker", "DEFAULT_POSITION_GAINS"]


def thrust_attitude_from_acceleration(a_des_world, yaw_des_rad: float, R_world_body,
                                      params: MultirotorParams = TABLE_I,
                                      tilt_max_rad: float = math.radians(30.0)
                                      ) -> tuple[float, np.ndarray]:
    """Thrust [N] and attitude setpoint (quaternion, scalar first) for a desired acceleration.

    Inverts ``m a = u_T R e_3 - m g e_3`` (Eq. 4's outer loop with
    ``[u_x, u_y, u_z] = u_T R e_3``): the force ``F = m (a_des + g e_3)`` sets the desired
    body z axis ``b_3 = F / |F|`` (tilt limited to ``tilt_max_rad``), the desired heading
    ``yaw_des_rad`` fixes the rest (``b_2 = b_3 x (cos psi, sin psi, 0)``), and the thrust is
    ``u_T = F . (R e_3)`` with the *current* body z axis (so that a tilted vehicle does not
    overshoot vertically). Clipped at zero.
    """
    g, m = params.g_mps2, params.mass_kg
    ax, ay, az = (float(v) for v in a_des_world)
    Fx, Fy, Fz = m * ax, m * ay, m * (az + g)
    Fz = max(Fz, 0.1 * m * g)
    horiz = math.hypot(Fx, Fy)
    tmax = math.tan(tilt_max_rad) * Fz
    if horiz > tmax:
        Fx, Fy = Fx * tmax / horiz, Fy * tmax / horiz
    n = math.sqrt(Fx * Fx + Fy * Fy + Fz * Fz)
    b3 = (Fx / n, Fy / n, Fz / n)
    c = (math.cos(yaw_des_rad), math.sin(yaw_des_rad), 0.0)
    b2 = _cross(b3, c)
    n2 = math.sqrt(b2[0] ** 2 + b2[1] ** 2 + b2[2] ** 2)
    b2 = (b2[0] / n2, b2[1] / n2, b2[2] / n2)
    b1 = _cross(b2, b3)
    q_des = rotmat_to_quat(np.array([[b1[0], b2[0], b3[0]], [b1[1], b2[1], b3[1]],
                                     [b1[2], b2[2], b3[2]]]))
    R = np.asarray(R_world_body)
    thrust = max(0.0, Fx * float(R[0, 2]) + Fy * float(R[1, 2]) + Fz * float(R[2, 2]))
    return thrust, q_des


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def target_from_marker(uv_px: np.ndarray, f_px: float, marker_size_m: float,
                       R_world_body: np.ndarray, R_body_cam: np.ndarray = R_BODY_CAM_NOMINAL
                       ) -> np.ndarray:
    """Marker centre relative to the camera, world frame [m], from its corners (4, 2) [px].

    Depth from the apparent size: the mean of the two diagonals, ``d_px``, of a marker of side
    ``s`` seen head-on at depth ``Z`` is ``f sqrt(2) s / Z``, so ``Z = f sqrt(2) s / d_px``;
    the centre's ray is the diagonals' mean point ``(u, v)``: ``X_c = Z (u / f, v / f, 1)``.
    """
    uv = np.asarray(uv_px, dtype=float)
    d_px = 0.5 * (np.linalg.norm(uv[0] - uv[2]) + np.linalg.norm(uv[1] - uv[3]))
    Z = f_px * math.sqrt(2.0) * marker_size_m / d_px
    c = uv.mean(axis=0)
    X_c = Z * np.array([c[0] / f_px, c[1] / f_px, 1.0])
    return np.asarray(R_world_body) @ (R_body_cam @ X_c)


@dataclass(frozen=True)
class PositionGains:
    """Outer-loop (50 Hz) gains, chosen and checked in :mod:`pinnvs.control.design`.

    Attributes:
        kp_xy, kd_xy, ki_xy: horizontal PID [1/s^2, 1/s, 1/s^3].
        kp_z, kd_z, ki_z: vertical PID [1/s^2, 1/s, 1/s^3].
        a_max_xy: horizontal acceleration limit [m/s^2].
        i_max: integral limit [m s].
        alpha, beta: target alpha-beta filter gains [-] (position, velocity).
        coast_s: how long the target estimate keeps its velocity without a frame [s].
    """

    kp_xy: float = 1.6
    kd_xy: float = 2.4
    ki_xy: float = 0.15
    kp_z: float = 4.0
    kd_z: float = 3.5
    ki_z: float = 0.8
    a_max_xy: float = 4.0
    i_max: float = 2.0
    alpha: float = 0.35
    beta: float = 0.05
    coast_s: float = 2.0


DEFAULT_POSITION_GAINS = PositionGains()


class ImagePID(Controller):
    """Track the marked AGV at a set altitude, or land on it (see the module docstring).

    Args:
        altitude_m: tracking altitude (world z of the vehicle) [m].
        task: ``"track"`` or ``"land"``.
        gains: :class:`PositionGains`.
        descent_mps: landing descent speed [m/s].
        land_radius_m: horizontal error below which the descent proceeds [m].
        touchdown_range_m: range reading that counts as touched down [m].
        rate_hz: outer-loop rate [Hz].
    """

    name = "pid"

    def __init__(self, altitude_m: float = 4.0, task: str = "track",
                 gains: PositionGains = DEFAULT_POSITION_GAINS, descent_mps: float = 0.5,
                 land_radius_m: float = 0.35, touchdown_range_m: float = 0.14,
                 rate_hz: float = 50.0):
        if task not in ("track", "land"):
            raise ValueError(f"task must be 'track' or 'land', got {task!r}")
        self.altitude_m, self.task, self.gains = float(altitude_m), task, gains
        self.descent_mps, self.land_radius_m = descent_mps, land_radius_m
        self.touchdown_range_m = touchdown_range_m
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.reset()

    def reset(self) -> None:
        self._pt: np.ndarray | None = None   # target position estimate (x, y) [m]
        self._vt = np.zeros(2)              # target velocity estimate [m/s]
        self._last_seen = -math.inf
        self._int_xy = np.zeros(2)
        self._int_z = 0.0
        self._z_ref: float | None = None
        self._yaw: float | None = None
        self._landed = False
        self._image_t = -math.inf

    @property
    def finished(self) -> bool:
        return self._landed

    def _update_target(self, obs: Observation, R_wb: np.ndarray) -> None:
        g = self.gains
        if self._pt is not None:
            self._pt = self._pt + self._vt * self.dt
            if obs.t - self._last_seen > g.coast_s:
                self._vt *= 0.98
        fresh = obs.visible and obs.image_t > self._image_t
        if not fresh:
            return
        self._image_t = obs.image_t
        prm = obs.params
        rel = target_from_marker(obs.uv_px, prm.camera.f_px, prm.camera.marker_size_m, R_wb)
        meas = obs.p_world[:2] + R_wb[:2] @ obs.t_body_cam_m + rel[:2]
        self._last_seen = obs.t
        if self._pt is None:
            self._pt = meas.copy()
            return
        r = meas - self._pt
        self._pt = self._pt + g.alpha * r
        self._vt = self._vt + (g.beta / self.dt) * r

    def update(self, obs: Observation) -> Command:
        g, prm = self.gains, obs.params
        R_wb = np.empty(9)
        mujoco.mju_quat2Mat(R_wb, np.asarray(obs.q_wb, dtype=float))
        R_wb = R_wb.reshape(3, 3)
        if self._yaw is None:
            self._yaw = math.atan2(R_wb[1, 0], R_wb[0, 0])
            self._z_ref = float(obs.p_world[2]) if self.task == "land" else self.altitude_m
        if self._landed or (self.task == "land" and np.isfinite(obs.range_m)
                            and obs.range_m < self.touchdown_range_m):
            self._landed = True
            return Command(thrust_N=0.0, q_des_wb=obs.q_wb.copy())
        self._update_target(obs, R_wb)
        p, v = obs.p_world, obs.v_world
        if self._pt is None:   # never seen: hold position
            e_xy, v_t = np.zeros(2), np.zeros(2)
        else:
            e_xy, v_t = self._pt - p[:2], self._vt
        self._int_xy = np.clip(self._int_xy + e_xy * self.dt, -g.i_max, g.i_max)
        a_xy = g.kp_xy * e_xy + g.kd_xy * (v_t - v[:2]) + g.ki_xy * self._int_xy
        n = math.hypot(a_xy[0], a_xy[1])
        if n > g.a_max_xy:
            a_xy *= g.a_max_xy / n
        # vertical: hold the altitude, or descend once centred (landing)
        vz_ref = 0.0
        if self.task == "land":
            centred = math.hypot(e_xy[0], e_xy[1]) < self.land_radius_m and self._pt is not None
            if centred:
                vz_ref = -self.descent_mps
                self._z_ref += vz_ref * self.dt
        e_z = self._z_ref - p[2]
        self._int_z = min(max(self._int_z + e_z * self.dt, -g.i_max), g.i_max)
        a_z = g.kp_z * e_z + g.kd_z * (vz_ref - v[2]) + g.ki_z * self._int_z
        thrust, q_des = thrust_attitude_from_acceleration(
            np.array([a_xy[0], a_xy[1], a_z]), self._yaw, R_wb, prm)
        return Command(thrust_N=thrust, q_des_wb=q_des,
                       info={"e_xy": e_xy, "target_xy": None if self._pt is None else self._pt})
