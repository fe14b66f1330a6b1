"""The multirotor's nominal model (the paper's Eq. 4) and its auxiliary-input mapping.

State (12, SI units, world frame ENU with z up, Z-Y-X Euler angles as in :mod:`pinnvs.frames`)::

    index  0  1  2   3    4      5    6   7   8   9     10      11
    name   x  y  z   phi  theta  psi  vx  vy  vz  phi_d theta_d psi_d
           [m]       [rad]            [m/s]       [rad/s]

Input (6): ``[u_x, u_y, u_z, u_phi, u_theta, u_psi]``: the outer loop's *auxiliary* inputs
[N] (world-frame force components) and the inner loop's moments [N m].

Eq. 4::

    x_dd = u_x/m,  y_dd = u_y/m,  z_dd = -g + u_z/m
    phi_dd   = a1 theta_d psi_d + u_phi/J_x      a1 = (J_y - J_z)/J_x
    theta_dd = a2 psi_d phi_d   + u_theta/J_y    a2 = (J_z - J_x)/J_y
    psi_dd   = a3 phi_d theta_d + u_psi/J_z      a3 = (J_x - J_y)/J_z

plus bounded disturbances ``[D_o; D_i]`` added to the accelerations. Note that Eq. 4's inner loop
is Euler's rigid-body equation written for the Euler-angle rates, i.e. it identifies them with the
body rates (exact only near level flight); we keep the paper's form as the *nominal* model.

The auxiliary inputs are related to the collective thrust ``u_T`` [N] and the desired roll and
pitch by ``[u_x, u_y, u_z] = u_T R(phi_d, theta_d, psi) e_3`` (the standard relation the paper
takes from its ref. [9]); :func:`auxiliary_from_thrust` and :func:`thrust_from_auxiliary` are the
two directions.

Every function here takes NumPy arrays (with any leading batch shape), CasADi expressions or
torch tensors (see :mod:`pinnvs.symbolic`).
"""
from __future__ import annotations

import math

from .params import TABLE_I, MultirotorParams
from .symbolic import NUMPY, Backend, backend_of

#: plain Python floats (the 50 Hz closed loop's scalars): ``math``'s functions, the NumPy
#: backend's stack and split; ~4x faster than NumPy's on a float (same formulas)
_MATH = Backend("math", math.sin, math.cos, math.tan, math.sqrt, math.atan2, NUMPY.stack,
                NUMPY.split)

__all__ = ["STATE_NAMES", "INPUT_NAMES", "inertia_ratios", "nominal_accelerations",
           "nominal_state_derivative", "auxiliary_from_thrust", "thrust_from_auxiliary",
           "hover_input"]

STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi",
               "vx", "vy", "vz", "phi_dot", "theta_dot", "psi_dot")
INPUT_NAMES = ("u_x", "u_y", "u_z", "u_phi", "u_theta", "u_psi")


def inertia_ratios(params: MultirotorParams = TABLE_I) -> tuple[float, float, float]:
    """``(a1, a2, a3)`` of Eq. 4 from the principal inertias [dimensionless].

    >>> inertia_ratios()
    (-1.0, 1.0, 0.0)
    """
    Jx, Jy, Jz = params.inertia_kgm2
    return ((Jy - Jz) / Jx, (Jz - Jx) / Jy, (Jx - Jy) / Jz)


def nominal_accelerations(euler_rates, u, params: MultirotorParams = TABLE_I,
                          disturbance=None):
    """Eq. 4: ``[x_dd, y_dd, z_dd, phi_dd, theta_dd, psi_dd]`` as a list of components.

    Args:
        euler_rates: ``[phi_dot, theta_dot, psi_dot]`` components [rad/s].
        u: ``[u_x, u_y, u_z, u_phi, u_theta, u_psi]`` components [N, N m].
        disturbance: optional ``[D_o; D_i]`` components [m/s^2, rad/s^2], added as printed.
    """
    a1, a2, a3 = inertia_ratios(params)
    m, g = params.mass_kg, params.g_mps2
    Jx, Jy, Jz = params.inertia_kgm2
    p, q, r = euler_rates
    acc = [u[0] / m, u[1] / m, -g + u[2] / m,
           a1 * q * r + u[3] / Jx, a2 * r * p + u[4] / Jy, a3 * p * q + u[5] / Jz]
    if disturbance is not None:
        acc = [a + d for a, d in zip(acc, disturbance)]
    return acc


def nominal_state_derivative(state, u, params: MultirotorParams = TABLE_I, disturbance=None):
    """Time derivative of the 12-state (Eq. 4 as a first-order system).

    Args:
        state: ``(..., 12)`` NumPy/torch array or CasADi 12-vector (layout in the module doc).
        u: ``(..., 6)`` inputs ``[u_x, u_y, u_z, u_phi, u_theta, u_psi]`` [N, N m].
        params: the nominal parameters (``TABLE_I``).
        disturbance: optional ``(..., 6)`` ``[D_o; D_i]`` [m/s^2, rad/s^2].

    Returns:
        ``(..., 12)`` (CasADi: 12-vector): ``[velocities, accelerations]``.
    """
    be = backend_of(state, u, disturbance)
    s = be.split(state)
    if len(s) != 12:
        raise ValueError(f"state must have 12 components {STATE_NAMES}, got {len(s)}")
    uu = be.split(u)
    if len(uu) != 6:
        raise ValueError(f"u must have 6 components {INPUT_NAMES}, got {len(uu)}")
    d = None if disturbance is None else be.split(disturbance)
    acc = nominal_accelerations(s[9:12], uu, params, d)
    return be.stack(list(s[6:12]) + acc)


def auxiliary_from_thrust(u_T, phi_d, theta_d, psi):
    """``(u_x, u_y, u_z) = u_T R(phi_d, theta_d, psi) e_3`` [N] (thrust along body z).

    ``u_x = u_T (cos phi sin theta cos psi + sin phi sin psi)``,
    ``u_y = u_T (cos phi sin theta sin psi - sin phi cos psi)``,
    ``u_z = u_T cos phi cos theta``.
    """
    be = backend_of(u_T, phi_d, theta_d, psi)
    cf, sf = be.cos(phi_d), be.sin(phi_d)
    ct, st = be.cos(theta_d), be.sin(theta_d)
    cp, sp = be.cos(psi), be.sin(psi)
    return (u_T * (cf * st * cp + sf * sp), u_T * (cf * st * sp - sf * cp), u_T * cf * ct)


def thrust_from_auxiliary(u_x, u_y, u_z, psi):
    """Inverse of :func:`auxiliary_from_thrust` for a given yaw: ``(u_T, phi_d, theta_d)``.

    ``u_T = |u|`` [N], ``phi_d = atan2(u_x sin psi - u_y cos psi,
    sqrt((u_x cos psi + u_y sin psi)^2 + u_z^2))``, ``theta_d = atan2(u_x cos psi + u_y sin psi,
    u_z)`` [rad]. Unique for ``u_z > 0`` with ``|phi_d|, |theta_d| < pi/2`` (Eq. 4's range).
    """
    if type(u_x) is float and type(u_y) is float and type(u_z) is float and type(psi) is float:
        be = _MATH   # plain floats (the 50 Hz closed loop): the same formulas, on ``math``
    else:
        be = backend_of(u_x, u_y, u_z, psi)
    cp, sp = be.cos(psi), be.sin(psi)
    forward = u_x * cp + u_y * sp
    lateral = u_x * sp - u_y * cp
    u_T = be.sqrt(u_x * u_x + u_y * u_y + u_z * u_z)
    return u_T, be.atan2(lateral, be.sqrt(forward * forward + u_z * u_z)), be.atan2(forward, u_z)


def hover_input(params: MultirotorParams = TABLE_I):
    """The input that holds Eq. 4 at rest: ``[0, 0, m g, 0, 0, 0]`` [N, N m]."""
    return [0.0, 0.0, params.mass_kg * params.g_mps2, 0.0, 0.0, 0.0]


def simulate_nominal(x0, input_fn, duration_s: float, dt: float = 0.02,
                     params: MultirotorParams = TABLE_I, substeps: int = 4,
                     progress: bool = False):
    """Integrate Eq. 4 (NumPy) with ``u = input_fn(t, x)`` held over each ``dt`` [s].

    RK4 with ``substeps`` steps per ``dt`` (default: 5 ms at the 50 Hz outer loop).

    Returns:
        ``(t, X, U)``: times ``(K+1,)`` [s], states ``(K+1, 12)``, inputs ``(K, 6)``.
    """
    import numpy as np
    from .progress import tqdm

    from .symbolic import rk4

    K = int(round(duration_s / dt))
    X = np.empty((K + 1, 12))
    U = np.empty((K, 6))
    X[0] = np.asarray(x0, dtype=float)
    for k in tqdm(range(K), disable=not progress, desc="Eq. 4"):
        U[k] = np.asarray(input_fn(k * dt, X[k]), dtype=float)
        X[k + 1] = rk4(lambda x, u: nominal_state_derivative(x, u, params), X[k], U[k], dt,
                       substeps)
    return np.arange(K + 1) * dt, X, U


__all__.append("simulate_nominal")


def rigid_body_accelerations(R_world_body, thrust_N, moments_body_Nm, w_body,
                             mass_kg: float = TABLE_I.mass_kg,
                             inertia_kgm2=TABLE_I.inertia_kgm2, g_mps2: float = TABLE_I.g_mps2):
    """Newton-Euler accelerations of the rigid multirotor in body-rate form (behind Eq. 4).

    ``a_world = R e3 T / m - g e3`` [m/s^2] (world ENU) and
    ``w_dot_body = J^-1 (M - w x J w)`` [rad/s^2] (body FLU, principal inertia ``J``).

    Relation to Eq. 4: its outer loop is the first line with ``[u_x, u_y, u_z] = T R e3``
    (:func:`auxiliary_from_thrust`); its inner loop is the second line written for the Euler
    rates, ``phi_dd = a1 theta_d psi_d + u_phi / J_x`` etc., which is Euler's equation with the
    body rates ``(p, q, r)`` replaced by ``(phi_d, theta_d, psi_d)``: equal at level attitude
    (the Euler-rate kinematics ``w = W(phi, theta) eta_d`` has ``W = I`` there), and off by
    O(angle x rate) terms elsewhere. This body-rate form is exact at any attitude; logs hold
    body rates, so the diagnosis (:class:`pinnvs.diagnose.models.NominalModel`) uses it.

    Args:
        R_world_body: ``(..., 3, 3)`` body->world rotation.
        thrust_N: ``(...)`` collective thrust along body +z [N].
        moments_body_Nm: ``(..., 3)`` body moments [N m].
        w_body: ``(..., 3)`` body rates [rad/s].
        mass_kg, inertia_kgm2 (``[J_x, J_y, J_z]``), g_mps2: the (nominal) vehicle.

    Returns:
        ``(a_world (..., 3), w_dot_body (..., 3))`` NumPy arrays.

    >>> import numpy as np
    >>> a, wd = rigid_body_accelerations(np.eye(3), 1.5 * 9.8, np.zeros(3), np.zeros(3))
    >>> np.allclose(a, 0.0) and np.allclose(wd, 0.0)
    True
    """
    import numpy as np

    R = np.asarray(R_world_body, dtype=float)
    T = np.asarray(thrust_N, dtype=float)
    w = np.asarray(w_body, dtype=float)
    J = np.asarray(inertia_kgm2, dtype=float)
    a = R[..., :, 2] * (T / mass_kg)[..., None]
    a[..., 2] -= g_mps2
    w_dot = (np.asarray(moments_body_Nm, dtype=float) - np.cross(w, w * J)) / J
    return a, w_dot


__all__.append("rigid_body_accelerations")
