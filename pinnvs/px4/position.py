"""The autopilot's own position controller (PX4's ``mc_pos_control``, simplified) for HOLD/LAND.

PX4 flies its failsafe modes with a cascade: position error -> velocity setpoint (P) ->
acceleration setpoint (PID on velocity) -> thrust vector -> attitude + collective thrust; the
attitude then goes to the attitude and rate controllers. :class:`PositionHold` is that
cascade with PX4's default gains, in world ENU / body FLU and SI units:

    v_sp = K_p,pos (p_sp - p) (+ v_ff),  |v_sp,xy| <= v_max,xy,  -v_max,dn <= v_sp,z <= v_max,up
    a_sp = K_p,vel (v_sp - v) + K_i,vel integral(v_sp - v) dt
    F_sp = m_nominal (a_sp + g e_z),      tilt(F_sp) <= tilt_max

The body z axis is put along ``F_sp`` and the heading is the yaw setpoint (PX4's
``bodyzToAttitude``); the collective thrust is ``|F_sp|``. It uses only the *nominal* mass
(PX4 learns a hover thrust instead; we are told the nominal one, never the truth).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..frames import rotmat_to_quat
from ..params import TABLE_I, MultirotorParams

__all__ = ["PositionGains", "PositionHold", "attitude_from_thrust_vector"]


@dataclass(frozen=True)
class PositionGains:
    """PX4 default multicopter position-control parameters (names in brackets).

    Attributes:
        xy_p, z_p: position P gains [1/s] (MPC_XY_P = 0.95, MPC_Z_P = 1.0).
        xy_vel_p, z_vel_p: velocity P gains [1/s] (MPC_XY_VEL_P_ACC = 1.8, MPC_Z_VEL_P_ACC = 4).
        xy_vel_i, z_vel_i: velocity I gains [1/s^2] (MPC_XY_VEL_I_ACC = 0.4, MPC_Z_VEL_I_ACC = 2).
        xy_vel_max: horizontal speed limit [m/s] (ours: 2, PX4's MPC_XY_VEL_MAX is 12).
        z_vel_max_up, z_vel_max_dn: vertical speed limits [m/s] (MPC_Z_VEL_MAX_UP/DN = 3, 1.5).
        land_speed: descent speed in LAND [m/s] (MPC_LAND_SPEED = 0.7).
        tilt_max_rad: largest tilt [rad] (MPC_TILTMAX_AIR = 45 deg).
        integral_limit: bound on each integrator's acceleration [m/s^2].
    """

    xy_p: float = 0.95
    z_p: float = 1.0
    xy_vel_p: float = 1.8
    z_vel_p: float = 4.0
    xy_vel_i: float = 0.4
    z_vel_i: float = 2.0
    xy_vel_max: float = 2.0
    z_vel_max_up: float = 3.0
    z_vel_max_dn: float = 1.5
    land_speed: float = 0.7
    tilt_max_rad: float = math.radians(45.0)
    integral_limit: float = 3.0


def attitude_from_thrust_vector(f_world: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Quaternion (body FLU -> world ENU) with body +z along ``f_world`` and heading ``yaw_rad``.

    ``yaw_rad`` is the ENU heading of body +x (from east, counter-clockwise) [rad].
    """
    f = np.asarray(f_world, dtype=float)
    n = np.linalg.norm(f)
    z_b = f / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])
    x_c = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    y_b = np.cross(z_b, x_c)
    y_b /= np.linalg.norm(y_b)
    x_b = np.cross(y_b, z_b)
    return rotmat_to_quat(np.column_stack([x_b, y_b, z_b]))


@dataclass
class PositionHold:
    """Position/velocity cascade giving an attitude + thrust setpoint (see module docstring).

    Args:
        params: the *nominal* vehicle (mass, g, rotor limits).
        gains: :class:`PositionGains`.
    """

    params: MultirotorParams = TABLE_I
    gains: PositionGains = field(default_factory=PositionGains)
    _integral: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def reset(self) -> None:
        self._integral = np.zeros(3)

    def update(self, p_world, v_world, p_sp_world, yaw_sp_rad: float, dt: float,
               v_ff_world=None, descend_mps: float | None = None) -> tuple[np.ndarray, float]:
        """One control step.

        Args:
            p_world, v_world: measured position [m] and velocity [m/s] (ENU).
            p_sp_world: position setpoint [m] (ENU).
            yaw_sp_rad: heading setpoint [rad] (ENU).
            dt: step [s].
            v_ff_world: velocity feed-forward [m/s] (optional).
            descend_mps: if given, the vertical velocity setpoint is ``-descend_mps`` and the
                z position setpoint is ignored (LAND).

        Returns:
            ``(q_des_wb, thrust_N)``.
        """
        g = self.gains
        p = np.asarray(p_world, dtype=float)
        v = np.asarray(v_world, dtype=float)
        e_p = np.asarray(p_sp_world, dtype=float) - p
        v_sp = np.array([g.xy_p * e_p[0], g.xy_p * e_p[1], g.z_p * e_p[2]])
        if v_ff_world is not None:
            v_sp = v_sp + np.asarray(v_ff_world, dtype=float)
        s_xy = math.hypot(v_sp[0], v_sp[1])
        if s_xy > g.xy_vel_max:
            v_sp[:2] *= g.xy_vel_max / s_xy
        v_sp[2] = -descend_mps if descend_mps is not None else min(max(v_sp[2], -g.z_vel_max_dn),
                                                                   g.z_vel_max_up)
        e_v = v_sp - v
        kp = np.array([g.xy_vel_p, g.xy_vel_p, g.z_vel_p])
        ki = np.array([g.xy_vel_i, g.xy_vel_i, g.z_vel_i])
        self._integral = np.clip(self._integral + ki * e_v * dt, -g.integral_limit,
                                 g.integral_limit)
        a_sp = kp * e_v + self._integral
        m, grav = self.params.mass_kg, self.params.g_mps2
        f = m * (a_sp + np.array([0.0, 0.0, grav]))
        f[2] = max(f[2], 0.1 * m * grav)            # never command a downward push
        tilt_xy = math.hypot(f[0], f[1])
        max_xy = f[2] * math.tan(g.tilt_max_rad)
        if tilt_xy > max_xy:
            f[:2] *= max_xy / tilt_xy
        thrust = min(float(np.linalg.norm(f)), 4.0 * self.params.max_rotor_thrust_N)
        return attitude_from_thrust_vector(f, yaw_sp_rad), thrust
