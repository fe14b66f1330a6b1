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
from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np

from ..frames import R_BODY_CAM_NOMINAL
from ..nominal import thrust_from_auxiliary
from ..params import TABLE_I, MultirotorParams
from .base import Command, Controller, Observation

__all__ = ["PositionGains", "ImagePID", "thrust_attitude_from_acceleration",
           "target_from_marker", "DEFAULT_POSITION_GAINS"]


def thrust_attitude_from_acceleration(a_des_world, yaw_des_rad: float, R_world_body,
                                      params: MultirotorParams = TABLE_I,
                                      tilt_max_rad: float = math.radians(30.0)
                                      ) -> tuple[float, np.ndarray]:
    """Thrust [N] and attitude setpoint (quaternion, scalar first) for a desired acceleration.

    Eq. 4's outer loop, ``m a = [u_x, u_y, u_z] - m g e_3``, asks for the auxiliary inputs
    ``[u_x, u_y, u_z] = m (a_des + g e_3)`` [N] (world frame); the tilt is limited to
    ``tilt_max_rad`` (the horizontal part is scaled down) and ``u_z >= 0.1 m g``. The
    auxiliary-input mapping itself is :func:`pinnvs.nominal.thrust_from_auxiliary` (the
    inverse of ``u_T R(phi_d, theta_d, psi) e_3``): it gives the desired roll and pitch for the
    held yaw ``yaw_des_rad`` (Z-Y-X Euler angles, so the setpoint's yaw is exactly
    ``yaw_des_rad``). The thrust sent is the force's projection on the *current* body z
    axis, ``u_T = [u_x, u_y, u_z] . R e_3`` (so that a vehicle still tilting does not climb or
    sink), clipped to what the four rotors can make, ``[0, 4 max_rotor_thrust_N]`` (the
    reliability audit found the image PID asking up to 38 N of 32 N on fast-falling low
    starts); with the body at the setpoint it equals ``|u|``.
    """
    g, m = params.g_mps2, params.mass_kg
    ax, ay, az = a_des_world
    ax, ay, az = float(ax), float(ay), float(az)
    Fx, Fy, Fz = m * ax, m * ay, m * (az + g)
    Fz = max(Fz, 0.1 * m * g)
    horiz = math.hypot(Fx, Fy)
    tmax = math.tan(tilt_max_rad) * Fz
    if horiz > tmax:
        Fx, Fy = Fx * tmax / horiz, Fy * tmax / horiz
    _, phi_d, theta_d = thrust_from_auxiliary(Fx, Fy, Fz, float(yaw_des_rad))
    q_des = np.empty(4)
    # Z-Y-X Euler -> quaternion (equal to pinnvs.frames.euler_to_quat; 25x faster)
    mujoco.mju_euler2Quat(q_des, np.array([phi_d, theta_d, float(yaw_des_rad)]), "XYZ")
    (_, _, r02), (_, _, r12), (_, _, r22) = np.asarray(R_world_body, dtype=float).tolist()
    thrust = min(max(0.0, Fx * r02 + Fy * r12 + Fz * r22), 4.0 * params.max_rotor_thrust_N)
    return thrust, q_des


def target_from_marker(uv_px: np.ndarray, f_px: float, marker_size_m: float,
                       R_world_body: np.ndarray, R_body_cam: np.ndarray = R_BODY_CAM_NOMINAL
                       ) -> np.ndarray:
    """Marker centre relative to the camera, world frame [m], from its corners (4, 2) [px].

    Depth from the apparent size: the mean of the two diagonals, ``d_px``, of a marker of side
    ``s`` seen head-on at depth ``Z`` is ``f sqrt(2) s / Z``, so ``Z = f sqrt(2) s / d_px``;
    the centre's ray is the diagonals' mean point ``(u, v)``: ``X_c = Z (u / f, v / f, 1)``.
    """
    (u0, v0), (u1, v1), (u2, v2), (u3, v3) = np.asarray(uv_px, dtype=float).reshape(4, 2).tolist()
    d_px = 0.5 * (math.hypot(u0 - u2, v0 - v2) + math.hypot(u1 - u3, v1 - v3))
    Z = f_px * math.sqrt(2.0) * marker_size_m / d_px
    xc, yc = Z * ((u0 + u1 + u2 + u3) / 4.0 / f_px), Z * ((v0 + v1 + v2 + v3) / 4.0 / f_px)
    # R_world_body (R_body_cam X_c), in floats (3-vectors: numpy's call overhead dominates)
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = np.asarray(R_body_cam).tolist()
    bx = a00 * xc + a01 * yc + a02 * Z
    by = a10 * xc + a11 * yc + a12 * Z
    bz = a20 * xc + a21 * yc + a22 * Z
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(R_world_body).tolist()
    return np.array([r00 * bx + r01 * by + r02 * bz, r10 * bx + r11 * by + r12 * bz,
                     r20 * bx + r21 * by + r22 * bz])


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
        search_after_s: marker lost for longer than this -> search: hold over the last
            estimate and climb (a wider view) [s].
        search_climb_mps: climb rate while searching [m/s].
        search_climb_max_m: how far above the set altitude the search climbs [m].
    """

    kp_xy: float = 1.6
    kd_xy: float = 2.4
    ki_xy: float = 0.15
    kp_z: float = 4.0
    kd_z: float = 3.5
    ki_z: float = 0.8
    a_max_xy: float = 4.0
    i_max: float = 2.0
    # a slow target filter (bandwidth ~ sqrt(beta) / dt = 5 rad/s, under the attitude loop's
    # 6-7 rad/s): with 0.35 / 0.05 an image latency of 40-60 ms plus 50 ms motor lag lets
    # attitude changes feed back through the image (the marker is lost in 1-3 s, `real`
    # preset); with these the `real` preset tracks with up to 100 ms latency (chapter 4)
    alpha: float = 0.15
    beta: float = 0.01
    coast_s: float = 2.0
    search_after_s: float = 1.0
    search_climb_mps: float = 0.3
    search_climb_max_m: float = 2.0


DEFAULT_POSITION_GAINS = PositionGains()


class ImagePID(Controller):
    """Track the marked AGV at a set altitude, or land on it (see the module docstring).

    Robustness (the ``real`` preset: motor lag, image latency, wind):

    * each frame is paired with the pose the vehicle had when it was taken (a 0.5 s history
      of the state estimate, looked up at ``image_t - image_delay_s``): rotating a stale
      image by the *current* attitude would turn every attitude change into an apparent jump
      of the target of ``height x angle`` (0.2 m per 3 deg at 4 m);
    * anti-windup: the horizontal integral stops while the acceleration is saturated or the
      marker is lost, the vertical one while the thrust is at its floor;
    * marker lost: the target estimate coasts for ``coast_s`` and then stops; after
      ``search_after_s`` the vehicle holds over the last estimate and climbs (up to
      ``search_climb_max_m``) to widen its view; it comes back down once the marker is seen.

    Args:
        altitude_m: tracking altitude (world z of the vehicle) [m].
        task: ``"track"`` or ``"land"``.
        gains: :class:`PositionGains`.
        descent_mps: landing descent speed [m/s].
        land_radius_m: horizontal error below which the descent proceeds [m].
        land_speed_match_mps: horizontal speed difference to the target below which the
            descent proceeds [m/s] (with ``land_radius_m``; below the height where the marker
            fills the image the descent goes on blind).
        touchdown_range_m: range reading that counts as touched down [m].
        rate_hz: outer-loop rate [Hz].
        image_delay_s: the designer's estimate of the camera pipeline's latency [s] (from
            capture to ``image_t``), as measured on the bench; 0 by default.
        focal_from_marker: estimate the camera's focal length online from the marker's
            apparent size and the range sensor (:class:`pinnvs.measured.MarkerFocalEstimator`,
            the NMPC's estimator) and use it for the marker's depth in place of the nominal
            ``f`` (off by default: the nominal camera).
    """

    name = "pid"

    def __init__(self, altitude_m: float = 4.0, task: str = "track",
                 gains: PositionGains = DEFAULT_POSITION_GAINS, descent_mps: float = 0.5,
                 land_radius_m: float = 0.15, touchdown_range_m: float = 0.14,
                 rate_hz: float = 50.0, image_delay_s: float = 0.0,
                 land_speed_match_mps: float = 0.1, focal_from_marker: bool = False):
        if task not in ("track", "land"):
            raise ValueError(f"task must be 'track' or 'land', got {task!r}")
        if not image_delay_s >= 0.0:
            raise ValueError(f"image_delay_s [s] must be >= 0, got {image_delay_s!r}")
        self.altitude_m, self.task, self.gains = float(altitude_m), task, gains
        self.descent_mps, self.land_radius_m = descent_mps, land_radius_m
        self.touchdown_range_m = touchdown_range_m
        self.land_speed_match_mps = land_speed_match_mps
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.image_delay_s = float(image_delay_s)
        self.focal_from_marker = bool(focal_from_marker)
        self.focal = None            # a MarkerFocalEstimator, built at the first observation
        self.reset()

    def reset(self) -> None:
        self._pt: np.ndarray | None = None   # target position estimate (x, y) [m]
        self._vt = np.zeros(2)              # target velocity estimate [m/s]
        self._last_seen = -math.inf
        self._int_xy = (0.0, 0.0)     # integral of the horizontal error [m s]
        self._int_z = 0.0
        self._z_ref: float | None = None
        self._yaw: float | None = None
        self._landed = False
        self._image_t = -math.inf
        self._hist: deque = deque(maxlen=int(0.5 * self.rate_hz) + 2)
        self._search_dz = 0.0
        self._lost_s = 0.0
        self._descending = False
        self._thrust_floor = False
        if self.focal is not None:
            self.focal.reset()

    @property
    def finished(self) -> bool:
        return self._landed

    @property
    def searching(self) -> bool:
        """True while the marker has been lost for longer than ``search_after_s``."""
        return self._pt is not None and self._lost_s > self.gains.search_after_s

    def _pose_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position (3,) and rotation (3, 3) estimates at the newest tick not after ``t``."""
        for th, p, R in reversed(self._hist):
            if th <= t + 1e-9:
                return p, R
        _, p, R = self._hist[0]
        return p, R

    def _f_px(self, obs: Observation, R_img: np.ndarray) -> float:
        """The focal length [px] for a fresh frame: nominal, or the online estimate after
        this frame's sample (``focal_from_marker``)."""
        prm = obs.params
        if not self.focal_from_marker:
            return prm.camera.f_px
        if self.focal is None:      # (measured imports control.base: not at module level)
            from ..measured import MarkerFocalEstimator
            self.focal = MarkerFocalEstimator(prm.camera.f_px, prm.camera.marker_size_m)
        from ..measured import camera_climb_rate_mps
        R_wb = self._hist[-1][2]
        t_bc = np.asarray(obs.t_body_cam_m, dtype=float)
        v = np.asarray(obs.v_world, dtype=float)
        h_dot = camera_climb_rate_mps(v, R_wb, obs.w_body, t_bc)
        self.focal.update(obs.t, obs.image_t - self.image_delay_s, obs.uv_px, R_img, R_wb,
                          float(obs.range_m), v, h_dot, t_bc)
        return self.focal.f_est_px

    def _update_target(self, obs: Observation) -> None:
        # the alpha-beta filter on 2-vectors, in floats (numpy's overhead dominates at this
        # size); the estimate is kept as arrays (:attr:`_pt`, :attr:`_vt`) for subclasses
        g, dt = self.gains, self.dt
        if self._pt is not None:
            ptx, pty = float(self._pt[0]), float(self._pt[1])
            vtx, vty = float(self._vt[0]), float(self._vt[1])
            ptx, pty = ptx + vtx * dt, pty + vty * dt
            if obs.t - self._last_seen > g.coast_s:
                vtx, vty = vtx * 0.9, vty * 0.9
            self._pt, self._vt = np.array([ptx, pty]), np.array([vtx, vty])
        fresh = obs.visible and obs.image_t > self._image_t
        if not fresh:
            return
        self._image_t = obs.image_t
        prm = obs.params
        p_img, R_img = self._pose_at(obs.image_t - self.image_delay_s)
        rx, ry, _ = target_from_marker(obs.uv_px, self._f_px(obs, R_img),
                                       prm.camera.marker_size_m, R_img).tolist()
        # the marker's centre: vehicle + R t_body_cam + the camera-relative offset [m]
        tx, ty, tz = np.asarray(obs.t_body_cam_m, dtype=float).tolist()
        (r00, r01, r02), (r10, r11, r12), _ = R_img.tolist()
        mx = float(p_img[0]) + (r00 * tx + r01 * ty + r02 * tz) + rx
        my = float(p_img[1]) + (r10 * tx + r11 * ty + r12 * tz) + ry
        self._last_seen = obs.t
        if self._pt is None:
            self._pt = np.array([mx, my])
            return
        # the frame is (obs.t - image_t) old: the filter compares it with its estimate then
        age = max(0.0, obs.t - obs.image_t + self.image_delay_s)
        ex, ey = mx - (ptx - vtx * age), my - (pty - vty * age)
        kv = g.beta / dt
        self._pt = np.array([ptx + g.alpha * ex, pty + g.alpha * ey])
        self._vt = np.array([vtx + kv * ex, vty + kv * ey])

    def update(self, obs: Observation) -> Command:
        g, prm, dt = self.gains, obs.params, self.dt
        R_wb = np.empty(9)
        mujoco.mju_quat2Mat(R_wb, np.asarray(obs.q_wb, dtype=float))
        R_wb = R_wb.reshape(3, 3)
        p_world = np.asarray(obs.p_world, dtype=float)
        self._hist.append((obs.t, p_world, R_wb))
        if self._yaw is None:
            self._yaw = math.atan2(R_wb[1, 0], R_wb[0, 0])
            self._z_ref = float(p_world[2]) if self.task == "land" else self.altitude_m
        if self._landed or (self.task == "land" and math.isfinite(obs.range_m)
                            and obs.range_m < self.touchdown_range_m):
            self._landed = True
            return Command(thrust_N=0.0, q_des_wb=np.array(obs.q_wb, dtype=float))
        self._update_target(obs)
        self._lost_s = obs.t - self._last_seen
        # 2- and 3-vectors as floats from here on (numpy's call overhead dominates at this size)
        px, py, pz = p_world.tolist()
        vx, vy, vz = np.asarray(obs.v_world, dtype=float).tolist()
        if self._pt is None:   # never seen: hold position
            ex = ey = vtx = vty = 0.0
        else:
            pt, vt = self._pt, self._vt
            ptx, pty, vtx, vty = float(pt[0]), float(pt[1]), float(vt[0]), float(vt[1])
            ex, ey = ptx - px, pty - py
        seen = self._lost_s <= g.coast_s
        ix, iy = self._int_xy
        ax = g.kp_xy * ex + g.kd_xy * (vtx - vx) + g.ki_xy * ix
        ay = g.kp_xy * ey + g.kd_xy * (vty - vy) + g.ki_xy * iy
        n = math.hypot(ax, ay)
        if n > g.a_max_xy:
            ax, ay = ax * (g.a_max_xy / n), ay * (g.a_max_xy / n)
        elif seen:   # anti-windup: integrate only while unsaturated and the target is seen
            lim = g.i_max
            self._int_xy = (min(max(ix + ex * dt, -lim), lim), min(max(iy + ey * dt, -lim), lim))
        # vertical: hold the altitude (climb while searching), or descend once centred
        vz_ref = 0.0
        searching = self.searching
        if searching and self.task == "track":
            if self._search_dz < g.search_climb_max_m:
                vz_ref = g.search_climb_mps
                self._search_dz += vz_ref * dt
        elif self._search_dz > 0.0:   # found again: back down to the set altitude
            vz_ref = -g.search_climb_mps
            self._search_dz = max(0.0, self._search_dz + vz_ref * dt)
        if self.task == "land":
            # descend while centred over the marker and moving with it, and blind (the marker
            # is too close to fit the image) once the descent has come low enough
            ready = (self._pt is not None and math.hypot(ex, ey) < self.land_radius_m
                     and math.hypot(vtx - vx, vty - vy) < self.land_speed_match_mps)
            if ready or (self._descending and not obs.visible):
                self._descending = True
                vz_ref = -self.descent_mps
                self._z_ref += vz_ref * dt
            z_ref = self._z_ref
        else:
            z_ref = self._z_ref + self._search_dz
        e_z = z_ref - pz
        if not self._thrust_floor:
            self._int_z = min(max(self._int_z + e_z * dt, -g.i_max), g.i_max)
        a_z = g.kp_z * e_z + g.kd_z * (vz_ref - vz) + g.ki_z * self._int_z
        self._thrust_floor = a_z < -0.9 * prm.g_mps2
        thrust, q_des = thrust_attitude_from_acceleration((ax, ay, a_z), self._yaw, R_wb, prm)
        return Command(thrust_N=thrust, q_des_wb=q_des,
                       info={"e_xy": np.array([ex, ey]),
                             "target_xy": None if self._pt is None else self._pt,
                             "searching": searching})
