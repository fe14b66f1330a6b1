"""Quad-X rotor geometry and its allocation matrix, once for the simulator and the fitting side.

PX4's quad-X numbering, body frame FLU, rotor ``i`` at ``rotor_positions_body_m(a)[i]``:

====  ============  ==================  ============  ==================
 #    where         position [m]        spin (above)  yaw torque on body
====  ============  ==================  ============  ==================
 1    front-right   (+a, -a, 0)          CCW          -k_m f_1
 2    rear-left     (-a, +a, 0)          CCW          -k_m f_2
 3    front-left    (+a, +a, 0)          CW           +k_m f_3
 4    rear-right    (-a, -a, 0)          CW           +k_m f_4
====  ============  ==================  ============  ==================

with ``a = arm_length / sqrt(2)`` and ``k_m`` the drag-torque to thrust ratio [m]. Each rotor
pushes along body +z with thrust ``f_i`` [N]; the moment of rotor ``i`` about the centre of
mass is ``r_i x f_i e3 = (y_i f_i, -x_i f_i, 0)`` plus the reaction yaw torque
``s_i k_m f_i``, so the wrench is

    T = sum f_i,   M_x = sum y_i f_i,   M_y = -sum x_i f_i,   M_z = sum s_i k_m f_i,

the linear map :func:`allocation_matrix` (in PX4's rotor order). It lives outside
:mod:`pinnvs.sim` so that the fitting side (:mod:`pinnvs.effects`) uses the same geometry
without importing the simulator.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

__all__ = ["ROTOR_YAW_SIGN", "rotor_positions_body_m", "allocation_matrix",
           "allocation_matrix_inverse"]

#: Sign of each rotor's reaction yaw torque on the body (-1: CCW rotor, +1: CW rotor).
ROTOR_YAW_SIGN = np.array([-1.0, -1.0, 1.0, 1.0])
ROTOR_YAW_SIGN.setflags(write=False)
_ROTOR_XY_UNIT = np.array([[1.0, -1.0], [-1.0, 1.0], [1.0, 1.0], [-1.0, -1.0]])
_ROTOR_XY_UNIT.setflags(write=False)


def rotor_positions_body_m(arm_length_m: float) -> np.ndarray:
    """Rotor hub positions in the body frame FLU [m], (4, 3), PX4 quad-X order.

    ``arm_length_m`` [m] is the distance from the centre of mass to each hub.
    """
    a = float(arm_length_m) / math.sqrt(2.0)
    return np.column_stack([a * _ROTOR_XY_UNIT, np.zeros(4)])


@lru_cache(maxsize=32)
def _allocation(arm_length_m: float, k_m: float) -> tuple[np.ndarray, np.ndarray]:
    pos = rotor_positions_body_m(arm_length_m)
    A = np.vstack([np.ones(4), pos[:, 1], -pos[:, 0], k_m * ROTOR_YAW_SIGN])
    A.setflags(write=False)
    A_inv = np.linalg.inv(A)
    A_inv.setflags(write=False)
    return A, A_inv


def allocation_matrix(arm_length_m: float, yaw_moment_coeff_m: float) -> np.ndarray:
    """``A`` (4, 4) with ``[T, M_x, M_y, M_z] = A @ f`` (f: rotor thrusts [N], T [N], M [N m]).

    ``arm_length_m`` [m]: centre of mass to hub; ``yaw_moment_coeff_m`` [m]: ``k_m``, the
    rotor drag torque per unit thrust. Read-only (cached).
    """
    return _allocation(float(arm_length_m), float(yaw_moment_coeff_m))[0]


def allocation_matrix_inverse(arm_length_m: float, yaw_moment_coeff_m: float) -> np.ndarray:
    """``A^-1`` (4, 4): rotor thrusts [N] from ``[T, M_x, M_y, M_z]``. Read-only (cached)."""
    return _allocation(float(arm_length_m), float(yaw_moment_coeff_m))[1]
