"""Quad-X rotor geometry and mixing (READY: interface agreed, used by the plant and PX4 side).

PX4's quad-X numbering, body frame FLU, rotor ``i`` at ``ROTOR_POSITIONS_BODY_M[i]``:

====  ============  ==================  ===========  ==================
 #    where         position [m]        spin (above)  yaw torque on body
====  ============  ==================  ===========  ==================
 1    front-right   (+a, -a, 0)          CCW          -k_m f_1
 2    rear-left     (-a, +a, 0)          CCW          -k_m f_2
 3    front-left    (+a, +a, 0)          CW           +k_m f_3
 4    rear-right    (-a, -a, 0)          CW           +k_m f_4
====  ============  ==================  ===========  ==================

with ``a = arm_length / sqrt(2)`` and ``k_m`` the drag-torque to thrust ratio [m]. Each rotor
pushes along body +z with thrust ``f_i`` [N], so the wrench about the centre of mass is

    T = sum f_i,   M_x = sum y_i f_i,   M_y = -sum x_i f_i,   M_z = sum s_i k_m f_i,

which is the linear map :func:`allocation_matrix`. :func:`mix` inverts it exactly (no
clipping: the plant clips each rotor to ``[0, max_rotor_thrust_N]``), :func:`unmix` applies it.

>>> import numpy as np
>>> from pinnvs.params import TABLE_I
>>> f = mix(TABLE_I.hover_thrust_N, np.zeros(3), TABLE_I)
>>> np.allclose(f, TABLE_I.hover_thrust_N / 4)
True
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ..params import TABLE_I, MultirotorParams

__all__ = ["ROTOR_YAW_SIGN", "ROTOR_POSITIONS_BODY_M", "rotor_positions_body_m",
           "allocation_matrix", "mix", "unmix"]

#: Sign of each rotor's reaction yaw torque on the body (-1: CCW rotor, +1: CW rotor).
ROTOR_YAW_SIGN = np.array([-1.0, -1.0, 1.0, 1.0])
_ROTOR_XY_UNIT = np.array([[1.0, -1.0], [-1.0, 1.0], [1.0, 1.0], [-1.0, -1.0]])


def rotor_positions_body_m(params: MultirotorParams = TABLE_I) -> np.ndarray:
    """Rotor hub positions in the body frame FLU [m], (4, 3), PX4 quad-X order."""
    a = params.arm_length_m / math.sqrt(2.0)
    return np.column_stack([a * _ROTOR_XY_UNIT, np.zeros(4)])


#: Rotor hub positions for Table I's arm length [m], (4, 3).
ROTOR_POSITIONS_BODY_M = rotor_positions_body_m(TABLE_I)


@lru_cache(maxsize=32)
def _allocation(arm_length_m: float, k_m: float) -> tuple[np.ndarray, np.ndarray]:
    a = arm_length_m / math.sqrt(2.0)
    x, y = a * _ROTOR_XY_UNIT[:, 0], a * _ROTOR_XY_UNIT[:, 1]
    A = np.vstack([np.ones(4), y, -x, k_m * ROTOR_YAW_SIGN])
    A.setflags(write=False)
    A_inv = np.linalg.inv(A)
    A_inv.setflags(write=False)
    return A, A_inv


def allocation_matrix(params: MultirotorParams = TABLE_I) -> np.ndarray:
    """``A`` (4, 4) with ``[T, M_x, M_y, M_z] = A @ f`` (f: rotor thrusts [N])."""
    return _allocation(params.arm_length_m, params.yaw_moment_coeff_m)[0]


def mix(thrust_N: float, moments_body_Nm, params: MultirotorParams = TABLE_I) -> np.ndarray:
    """Rotor thrusts [N], (4,), producing collective thrust ``thrust_N`` [N] along body +z and
    body moments ``moments_body_Nm`` [N m] (FLU). Unclipped: may be negative or too large."""
    A_inv = _allocation(params.arm_length_m, params.yaw_moment_coeff_m)[1]
    m = moments_body_Nm
    return A_inv @ np.array([thrust_N, m[0], m[1], m[2]], dtype=float)


def unmix(rotor_thrust_N, params: MultirotorParams = TABLE_I) -> tuple[float, np.ndarray]:
    """``(thrust_N [N], moments_body_Nm [N m] (3,))`` produced by rotor thrusts (4,) [N]."""
    A = _allocation(params.arm_length_m, params.yaw_moment_coeff_m)[0]
    w = A @ np.asarray(rotor_thrust_N, dtype=float)
    return float(w[0]), w[1:].copy()
