"""PX4's conventions on the wire: modes, setpoint encoding, normalised thrust and torque.

Everything a MAVLink message carries is in PX4's frames (world **NED**, body **FRD**,
quaternion body-to-world scalar first) and PX4's units (thrust and torque normalised);
everything ``pinnvs`` holds is world ENU, body FLU, SI units. This module is the only place
that translates between the two; the frame part itself is :mod:`pinnvs.frames`
(:func:`~pinnvs.frames.enu_to_ned`, :func:`~pinnvs.frames.flu_to_frd`,
:func:`~pinnvs.frames.quat_enu_flu_to_ned_frd`), which this module calls and never repeats.

Normalised thrust (``SET_ATTITUDE_TARGET.thrust``, 0..1) maps linearly to the collective
thrust of the four rotors,

    thrust_norm = thrust_N / (4 max_rotor_thrust_N),

so hover of the Table I vehicle (m g = 14.7 N, 4 x 8 N rotors) is 0.459. PX4 itself maps
normalised thrust to motor commands through its thrust curve (``THR_MDL_FAC``) and learns the
hover value (``MPC_THR_HOVER``); a linear map is PX4 with ``THR_MDL_FAC = 0`` on a rotor
whose thrust is linear in its command, which is what our plant's actuators are.

Normalised torque (``ACTUATOR_CONTROL_TARGET.controls[0:3]``, -1..1) is the body moment over
the largest moment the X-frame can make about that axis with every rotor in [0, f_max]:
``2 a f_max`` about x and y (a = arm / sqrt 2) and ``2 k_m f_max`` about z.

>>> from pinnvs.params import TABLE_I
>>> round(thrust_N_to_normalized(TABLE_I.hover_thrust_N, TABLE_I), 4)
0.4594
>>> px4_custom_mode(Px4Mode.OFFBOARD)
393216
"""
from __future__ import annotations

import enum
import math

import numpy as np

from ..frames import (flu_to_frd, frd_to_flu, enu_to_ned, ned_to_enu, quat_enu_flu_to_ned_frd,
                      quat_ned_frd_to_enu_flu, quat_normalize)
from ..params import MultirotorParams

__all__ = ["Px4Mode", "px4_custom_mode", "decode_custom_mode", "thrust_N_to_normalized",
           "normalized_to_thrust_N", "max_moments_body_Nm", "moments_to_normalized",
           "normalized_to_moments", "attitude_target_to_px4", "attitude_target_from_px4",
           "rates_target_to_px4", "rates_target_from_px4", "yaw_rate_to_px4",
           "yaw_rate_from_px4", "state_to_px4", "state_from_px4",
           "TYPE_MASK_ATTITUDE_THRUST", "TYPE_MASK_RATES_THRUST", "TYPE_MASK_BODY_RATES_IGNORE",
           "TYPE_MASK_ATTITUDE_IGNORE", "TYPE_MASK_THROTTLE_IGNORE", "TYPE_MASK_YAW_RATE_IGNORE"]

# -- PX4 flight modes (px4_custom_mode.h) ----------------------------------------------------
_MAIN_MODE_OFFBOARD = 6
_MAIN_MODE_AUTO = 4
_MAIN_MODE_POSCTL = 3
_AUTO_SUB_LOITER = 3
_AUTO_SUB_LAND = 6


class Px4Mode(enum.Enum):
    """The PX4 modes our autopilot knows, as (main mode, sub mode) of ``px4_custom_mode.h``.

    HOLD is PX4's AUTO_LOITER (hover at the current position); LAND is AUTO_LAND (descend
    at ``MPC_LAND_SPEED``, disarm on the ground); OFFBOARD follows the companion's setpoints;
    POSCTL is where our autopilot starts on the ground (it holds position once airborne).
    """

    POSCTL = (_MAIN_MODE_POSCTL, 0)
    OFFBOARD = (_MAIN_MODE_OFFBOARD, 0)
    HOLD = (_MAIN_MODE_AUTO, _AUTO_SUB_LOITER)
    LAND = (_MAIN_MODE_AUTO, _AUTO_SUB_LAND)


def px4_custom_mode(mode: Px4Mode) -> int:
    """``HEARTBEAT.custom_mode`` of a PX4 mode: ``main << 16 | sub << 24``."""
    main, sub = mode.value
    return (main << 16) | (sub << 24)


def decode_custom_mode(custom_mode: int) -> Px4Mode | None:
    """Inverse of :func:`px4_custom_mode`; ``None`` for a mode we do not model."""
    main = (int(custom_mode) >> 16) & 0xFF
    sub = (int(custom_mode) >> 24) & 0xFF
    for mode in Px4Mode:
        m, s = mode.value
        if m == main and (s == sub or (s == 0 and m != _MAIN_MODE_AUTO)):
            return mode
    return None


# -- SET_ATTITUDE_TARGET.type_mask bits (MAVLink common.xml ATTITUDE_TARGET_TYPEMASK) -------
TYPE_MASK_ROLL_RATE_IGNORE = 1
TYPE_MASK_PITCH_RATE_IGNORE = 2
TYPE_MASK_YAW_RATE_IGNORE = 4
TYPE_MASK_BODY_RATES_IGNORE = 1 | 2 | 4
TYPE_MASK_THROTTLE_IGNORE = 64
TYPE_MASK_ATTITUDE_IGNORE = 128
#: attitude quaternion + thrust, body rates ignored.
TYPE_MASK_ATTITUDE_THRUST = TYPE_MASK_BODY_RATES_IGNORE
#: body rates + thrust, attitude ignored.
TYPE_MASK_RATES_THRUST = TYPE_MASK_ATTITUDE_IGNORE


# -- normalised thrust and torque -------------------------------------------------------------
def _finite(name: str, value, unit: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} [{unit}] must be finite, got {value!r}")
    return arr


def thrust_N_to_normalized(thrust_N: float, params: MultirotorParams) -> float:
    """Collective thrust [N] -> PX4's normalised thrust in [0, 1] (clipped above 1).

    Raises ``ValueError`` for a negative or non-finite thrust: a multirotor cannot pull down.
    """
    thrust = float(_finite("thrust_N", thrust_N, "N"))
    if thrust < 0:
        raise ValueError(f"thrust_N [N] must be >= 0 (along body +z), got {thrust!r}")
    return min(thrust / (4.0 * params.max_rotor_thrust_N), 1.0)


def normalized_to_thrust_N(thrust_norm: float, params: MultirotorParams) -> float:
    """PX4's normalised thrust (clipped to [0, 1]) -> collective thrust [N]."""
    norm = float(_finite("thrust (normalised)", thrust_norm, "-"))
    return min(max(norm, 0.0), 1.0) * 4.0 * params.max_rotor_thrust_N


def max_moments_body_Nm(params: MultirotorParams) -> np.ndarray:
    """Largest body moment about each axis with rotors in [0, f_max] [N m], (3,)."""
    a = params.arm_length_m / math.sqrt(2.0)
    f = params.max_rotor_thrust_N
    return np.array([2 * a * f, 2 * a * f, 2 * params.yaw_moment_coeff_m * f])


def moments_to_normalized(moments_body_Nm, params: MultirotorParams) -> np.ndarray:
    """Body moments FLU [N m] -> PX4's normalised torque, body FRD, clipped to [-1, 1]."""
    m = _finite("moments_body_Nm", moments_body_Nm, "N m")
    return np.clip(flu_to_frd(m) / max_moments_body_Nm(params), -1.0, 1.0)


def normalized_to_moments(torque_norm_frd, params: MultirotorParams) -> np.ndarray:
    """Inverse of :func:`moments_to_normalized`: normalised FRD torque -> FLU moments [N m]."""
    n = _finite("torque (normalised)", torque_norm_frd, "-")
    return frd_to_flu(np.clip(n, -1.0, 1.0) * max_moments_body_Nm(params))


# -- setpoints -------------------------------------------------------------------------------
def attitude_target_to_px4(q_wb: np.ndarray, thrust_N: float, params: MultirotorParams
                           ) -> tuple[np.ndarray, float]:
    """Attitude + thrust setpoint, ours -> ``SET_ATTITUDE_TARGET``'s ``(q, thrust)``.

    Args:
        q_wb: desired body(FLU)-to-world(ENU) quaternion, scalar first, (4,).
        thrust_N: desired collective thrust along body +z [N].

    Returns:
        ``q`` body(FRD)-to-world(NED), scalar first (4,), and normalised thrust in [0, 1].
    """
    q = _finite("q_wb", q_wb, "-")
    if q.shape != (4,) or np.linalg.norm(q) < 1e-9:
        raise ValueError(f"q_wb must be a non-zero quaternion (qw, qx, qy, qz), got {q_wb!r}")
    return quat_enu_flu_to_ned_frd(quat_normalize(q)), thrust_N_to_normalized(thrust_N, params)


def attitude_target_from_px4(q_ned_frd, thrust_norm: float, params: MultirotorParams
                             ) -> tuple[np.ndarray, float]:
    """Inverse of :func:`attitude_target_to_px4`: ``(q_wb ENU/FLU, thrust_N)``."""
    q = _finite("SET_ATTITUDE_TARGET.q", q_ned_frd, "-")
    if q.shape != (4,) or np.linalg.norm(q) < 1e-6:
        raise ValueError(f"SET_ATTITUDE_TARGET.q must be a non-zero quaternion, got {q!r}")
    return quat_ned_frd_to_enu_flu(quat_normalize(q)), normalized_to_thrust_N(thrust_norm, params)


def rates_target_to_px4(w_body: np.ndarray, thrust_N: float, params: MultirotorParams
                        ) -> tuple[np.ndarray, float]:
    """Body rates FLU [rad/s] + thrust [N] -> (body rates FRD [rad/s], normalised thrust)."""
    w = _finite("w_body", w_body, "rad/s")
    if w.shape != (3,):
        raise ValueError(f"w_body [rad/s] must have 3 entries, got shape {w.shape}")
    return flu_to_frd(w), thrust_N_to_normalized(thrust_N, params)


def rates_target_from_px4(w_frd, thrust_norm: float, params: MultirotorParams
                          ) -> tuple[np.ndarray, float]:
    """Inverse of :func:`rates_target_to_px4`."""
    w = _finite("SET_ATTITUDE_TARGET body rates", w_frd, "rad/s")
    return frd_to_flu(w), normalized_to_thrust_N(thrust_norm, params)


def yaw_rate_to_px4(yaw_rate_flu: float) -> float:
    """Yaw-rate feed-forward about body z, FLU (up) [rad/s] -> FRD (down) [rad/s]."""
    r = float(_finite("yaw_rate", yaw_rate_flu, "rad/s"))
    return float(flu_to_frd(np.array([0.0, 0.0, r]))[2])


def yaw_rate_from_px4(yaw_rate_frd: float) -> float:
    """Inverse of :func:`yaw_rate_to_px4`."""
    r = float(_finite("body_yaw_rate", yaw_rate_frd, "rad/s"))
    return float(frd_to_flu(np.array([0.0, 0.0, r]))[2])


# -- telemetry -------------------------------------------------------------------------------
def state_to_px4(p_world, v_world, q_wb, w_body) -> dict[str, np.ndarray]:
    """Our state (ENU/FLU) -> PX4's telemetry quantities (NED/FRD).

    Returns a dict with ``p_ned`` [m], ``v_ned`` [m/s] (``LOCAL_POSITION_NED``), ``q_ned_frd``
    (``ATTITUDE_QUATERNION.q1..q4``) and ``w_frd`` [rad/s] (its roll/pitch/yaw speeds).
    """
    return {"p_ned": enu_to_ned(p_world), "v_ned": enu_to_ned(v_world),
            "q_ned_frd": quat_enu_flu_to_ned_frd(q_wb), "w_frd": flu_to_frd(w_body)}


def state_from_px4(p_ned, v_ned, q_ned_frd, w_frd) -> dict[str, np.ndarray]:
    """Inverse of :func:`state_to_px4`: ``p_world``, ``v_world``, ``q_wb``, ``w_body``."""
    return {"p_world": ned_to_enu(p_ned), "v_world": ned_to_enu(v_ned),
            "q_wb": quat_ned_frd_to_enu_flu(q_ned_frd), "w_body": frd_to_flu(w_frd)}
