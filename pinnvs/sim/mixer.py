"""Quad-X mixing for the plant and the PX4 side (READY: interface agreed).

The rotor geometry and the allocation matrix ``[T, M_x, M_y, M_z] = A f`` live in
:mod:`pinnvs.rotors` (shared with the fitting side); this module binds them to a
:class:`~pinnvs.params.MultirotorParams`. :func:`mix` inverts ``A`` exactly (no clipping: the
plant clips each rotor to ``[0, max_rotor_thrust_N]``), :func:`unmix` applies it.

>>> import numpy as np
>>> from pinnvs.params import TABLE_I
>>> f = mix(TABLE_I.hover_thrust_N, np.zeros(3), TABLE_I)
>>> np.allclose(f, TABLE_I.hover_thrust_N / 4)
True
"""
from __future__ import annotations

import numpy as np

from .. import rotors
from ..params import TABLE_I, MultirotorParams
from ..rotors import ROTOR_YAW_SIGN

__all__ = ["ROTOR_YAW_SIGN", "ROTOR_POSITIONS_BODY_M", "rotor_positions_body_m",
           "allocation_matrix", "mix", "unmix"]


def rotor_positions_body_m(params: MultirotorParams = TABLE_I) -> np.ndarray:
    """Rotor hub positions in the body frame FLU [m], (4, 3), PX4 quad-X order
    (:func:`pinnvs.rotors.rotor_positions_body_m` for ``params.arm_length_m``)."""
    return rotors.rotor_positions_body_m(params.arm_length_m)


#: Rotor hub positions for Table I's arm length [m], (4, 3).
ROTOR_POSITIONS_BODY_M = rotor_positions_body_m(TABLE_I)


def allocation_matrix(params: MultirotorParams = TABLE_I) -> np.ndarray:
    """``A`` (4, 4) with ``[T, M_x, M_y, M_z] = A @ f`` (f: rotor thrusts [N]);
    see :func:`pinnvs.rotors.allocation_matrix`."""
    return rotors.allocation_matrix(params.arm_length_m, params.yaw_moment_coeff_m)


def mix(thrust_N: float, moments_body_Nm, params: MultirotorParams = TABLE_I) -> np.ndarray:
    """Rotor thrusts [N], (4,), producing collective thrust ``thrust_N`` [N] along body +z and
    body moments ``moments_body_Nm`` [N m] (FLU). Unclipped: may be negative or too large."""
    A_inv = rotors.allocation_matrix_inverse(params.arm_length_m, params.yaw_moment_coeff_m)
    m = moments_body_Nm
    return A_inv @ np.array([thrust_N, m[0], m[1], m[2]], dtype=float)


def unmix(rotor_thrust_N, params: MultirotorParams = TABLE_I) -> tuple[float, np.ndarray]:
    """``(thrust_N [N], moments_body_Nm [N m] (3,))`` produced by rotor thrusts (4,) [N]."""
    A = allocation_matrix(params)
    w = A @ np.asarray(rotor_thrust_N, dtype=float)
    return float(w[0]), w[1:].copy()
