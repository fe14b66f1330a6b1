"""The pinhole camera: image motion of static points seen by a moving camera (Eqs. 5-7).

Conventions (the same everywhere in pinnvs):

* camera frame: ``z_c`` along the optical axis, ``x_c`` along image ``u``, ``y_c`` along image
  ``v`` (for the downward camera see :data:`pinnvs.frames.R_BODY_CAM_NOMINAL`);
* pixel coordinates ``(u, v)`` [px] are relative to the principal point: ``u = f X_c / Z_c``,
  ``v = f Y_c / Z_c``; ``f`` [px] is the focal length in pixels (ours, 249.6 px at 320x240, is
  argued in :class:`pinnvs.params.CameraParams`: Table I's 27 mm is read as the 35 mm-equivalent
  focal length of the Logitech BRIO 500);
* ``depth`` [m] is the point's ``Z_c`` (the paper's ``P_z``);
* the camera twist ``V = [nu; omega]`` is the camera's linear velocity [m/s] and angular
  velocity [rad/s], both with camera-frame components; ``A = dV/dt`` is the time derivative of
  those components [m/s^2, rad/s^2]. The point is static; the camera moves.

The pixel velocity is ``r_dot = L(u, v, Z) V`` (Eq. 5, :func:`interaction_matrix`); the pixel
acceleration is ``r_ddot = L A + [V^T Delta V ; V^T Xi V]`` (Eqs. 6-7,
:func:`pixel_acceleration`). ``Delta``, ``Xi`` are only defined by that quadratic form, so
:func:`second_order_terms` returns the unique *symmetric* pair. The same matrices are derived
symbolically with CasADi in :func:`derive_symbolic` and compared with every entry printed in the
paper's Eq. 7 (:func:`paper_second_order_terms`, :func:`compare_with_paper`, :func:`paper_errata`).

The component-level functions (:func:`interaction_rows`, :func:`second_order_entries`,
:func:`pixel_motion`) take NumPy arrays, CasADi expressions or torch tensors alike
(see :mod:`pinnvs.symbolic`); the NumPy-facing functions build arrays from them.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .symbolic import Laurent, cross, laurent_from_casadi, matmul, matvec, transpose

__all__ = [
    "interaction_rows", "second_order_entries", "quadratic_form", "pixel_motion",
    "interaction_matrix", "second_order_terms", "pixel_velocity", "pixel_acceleration",
    "project", "level_camera_pixels", "level_camera_pixels_batch",
    "world_to_camera", "marker_corners_world", "depth_on_plane",
    "camera_twist",
    "simulate_static_point_pixels", "derive_symbolic", "SymbolicCameraModel",
    "PAPER_EQ7", "paper_second_order_terms", "compare_with_paper", "paper_errata",
    "TWIST_NAMES",
]

#: Names of the twist components, in order (camera frame).
TWIST_NAMES = ("nu_x", "nu_y", "nu_z", "omega_x", "omega_y", "omega_z")


# --- the equations, once, for any backend ----------------------------------------------------
def interaction_rows(u, v, depth, f):
    """The interaction matrix of one point (Eq. 5), as two rows of six components.

    ``L = [[-f/Z, 0, u/Z, u v/f, -(f + u^2/f), v], [0, -f/Z, v/Z, f + v^2/f, -u v/f, -u]]``
    with ``u, v`` [px], ``Z = depth`` [m], ``f`` [px]. Any backend (NumPy, CasADi, torch).
    """
    iz = 1.0 / depth
    return ([-f * iz, 0.0 * u, u * iz, u * v / f, -(f + u * u / f), v],
            [0.0 * u, -f * iz, v * iz, f + v * v / f, -u * v / f, -u])


def second_order_entries(u, v, depth, f):
    """The symmetric second-order matrices ``(Delta, Xi)`` of one point (Eqs. 6-7, derived).

    Each is a 6x6 nested list of components such that the pixel acceleration of a static point
    is ``[u_ddot, v_ddot] = L A + [V^T Delta V, V^T Xi V]``. These are the matrices the paper's
    Eq. 7 intends; the printed ones differ in 12 entries (see :func:`paper_errata`). This closed
    form is checked exactly against the CasADi derivation (:func:`derive_symbolic`) in the tests.
    Any backend.
    """
    iz = 1.0 / depth
    iz2 = iz * iz
    u2, v2, uv = u * u, v * v, u * v
    z = 0.0 * u
    d45 = -v / 2 - 2 * u2 * v / f ** 2
    d46 = f / 2 - u2 / (2 * f) + v2 / f
    d35 = -(f / 2 + 2 * u2 / f) * iz
    delta = [
        [z, z, -f * iz2, -v * iz, 1.5 * u * iz, z],
        [z, z, z, -0.5 * u * iz, z, -0.5 * f * iz],
        [-f * iz2, z, 2 * u * iz2, 2 * uv * iz / f, d35, v * iz],
        [-v * iz, -0.5 * u * iz, 2 * uv * iz / f, u + 2 * u * v2 / f ** 2, d45, d46],
        [1.5 * u * iz, z, d35, d45, 2 * u + 2 * u * u2 / f ** 2, -1.5 * uv / f],
        [z, -0.5 * f * iz, v * iz, d46, -1.5 * uv / f, -u],
    ]
    x34 = (f / 2 + 2 * v2 / f) * iz
    x45 = -u / 2 - 2 * u * v2 / f ** 2
    x56 = f / 2 + u2 / f - v2 / (2 * f)
    xi = [
        [z, z, z, z, 0.5 * v * iz, 0.5 * f * iz],
        [z, z, -f * iz2, -1.5 * v * iz, u * iz, z],
        [z, -f * iz2, 2 * v * iz2, x34, -2 * uv * iz / f, -u * iz],
        [z, -1.5 * v * iz, x34, 2 * v + 2 * v * v2 / f ** 2, x45, -1.5 * uv / f],
        [0.5 * v * iz, u * iz, -2 * uv * iz / f, x45, v + 2 * u2 * v / f ** 2, x56],
        [0.5 * f * iz, z, -u * iz, -1.5 * uv / f, x56, -v],
    ]
    return delta, xi


def quadratic_form(M, V):
    """``V^T M V`` for a nested-list matrix ``M`` and a list of components ``V``."""
    n = len(V)
    return sum(M[i][j] * V[i] * V[j] for i in range(n) for j in range(n))


def pixel_motion(u, v, depth, f, V, A=None):
    """Pixel velocity and acceleration of one static point (Eqs. 5-6), any backend.

    Args:
        u, v: pixel coordinates [px]; depth: ``Z_c`` [m]; f: focal length [px].
        V: camera twist ``[nu_x, nu_y, nu_z, omega_x, omega_y, omega_z]`` (camera frame;
            a list of six components) [m/s, rad/s].
        A: its time derivative [m/s^2, rad/s^2], or ``None`` for the velocity only.

    Returns:
        ``((u_dot, v_dot), (u_ddot, v_ddot))`` [px/s, px/s^2]; the second is ``None`` if ``A``
        is ``None``.
    """
    lu, lv = interaction_rows(u, v, depth, f)
    vel = (sum(a * b for a, b in zip(lu, V)), sum(a * b for a, b in zip(lv, V)))
    if A is None:
        return vel, None
    delta, xi = second_order_entries(u, v, depth, f)
    acc = (sum(a * b for a, b in zip(lu, A)) + quadratic_form(delta, V),
           sum(a * b for a, b in zip(lv, A)) + quadratic_form(xi, V))
    return vel, acc


# --- NumPy interface ------------------------------------------------------------------------
def _points(u, v, depth):
    u, v, depth = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (u, v, depth)))
    if u.ndim > 1:
        raise ValueError(f"u, v, depth must be scalars or 1-D arrays of n points, got shape "
                         f"{u.shape}")
    if np.any(~np.isfinite(depth)) or np.any(depth <= 0):
        raise ValueError(f"depth [m] must be finite and positive (point in front of the "
                         f"camera), got {depth}")
    return u, v, depth


def interaction_matrix(u, v, depth, f) -> np.ndarray:
    """Interaction matrix (Eq. 5): ``(2, 6)`` for one point, stacked ``(2n, 6)`` for n points.

    Rows are ``u_1, v_1, u_2, v_2, ...``; columns are the camera twist
    ``[nu_x, nu_y, nu_z, omega_x, omega_y, omega_z]``.

    >>> interaction_matrix(0.0, 0.0, 2.0, 250.0)[:, :3]
    array([[-125.,    0.,    0.],
           [   0., -125.,    0.]])
    """
    u, v, depth = _points(u, v, depth)
    lu, lv = interaction_rows(u, v, depth, float(f))
    rows = np.stack([np.stack(np.broadcast_arrays(*lu), -1),
                     np.stack(np.broadcast_arrays(*lv), -1)], axis=-2)  # (..., 2, 6)
    return rows.reshape(-1, 6) if u.ndim else rows


def second_order_terms(u, v, depth, f) -> tuple[np.ndarray, np.ndarray]:
    """The symmetric ``(Delta, Xi)`` of Eqs. 6-7: each ``(6, 6)`` for one point, ``(n, 6, 6)``
    for n points (see :func:`second_order_entries`)."""
    u, v, depth = _points(u, v, depth)
    delta, xi = second_order_entries(u, v, depth, float(f))
    shape = u.shape + (6, 6)

    def arr(M):
        return np.stack([np.stack(np.broadcast_arrays(*row), -1) for row in M], -2).reshape(shape)

    return arr(delta), arr(xi)


def _twist(V, name):
    V = np.asarray(V, dtype=float)
    if V.shape != (6,):
        raise ValueError(f"{name} must be the 6-vector [nu_x, nu_y, nu_z, omega_x, omega_y, "
                         f"omega_z] in the camera frame, got shape {V.shape}")
    return V


def pixel_velocity(u, v, depth, f, V) -> np.ndarray:
    """Pixel velocity ``L V`` [px/s] (Eq. 5): ``(2,)`` for one point, ``(2n,)`` for n."""
    return interaction_matrix(u, v, depth, f) @ _twist(V, "V")


def pixel_acceleration(u, v, depth, f, V, A) -> np.ndarray:
    """Pixel acceleration [px/s^2] of static points (Eq. 6 with the derived Eq. 7).

    ``L A + [V^T Delta V ; V^T Xi V]``: ``(2,)`` for one point, ``(2n,)`` for n points
    (ordered ``u_1, v_1, u_2, ...``). ``V`` [m/s, rad/s] and ``A`` [m/s^2, rad/s^2] are the
    camera twist and its derivative, camera-frame components.
    """
    V = _twist(V, "V")
    A = _twist(A, "A")
    L = interaction_matrix(u, v, depth, f)
    delta, xi = second_order_terms(u, v, depth, f)
    quad = np.stack([V @ delta @ V, V @ xi @ V], axis=-1).reshape(-1)
    return L @ A + quad


def project(P_cam, f) -> np.ndarray:
    """Pixel coordinates ``(u, v)`` [px] of camera-frame points ``P_cam`` ``(..., 3)`` [m]."""
    P = np.asarray(P_cam, dtype=float)
    if np.any(P[..., 2] <= 0):
        raise ValueError("a point is behind the camera (Z_c <= 0)")
    return f * P[..., :2] / P[..., 2:3]


def level_camera_pixels_batch(uv_px, R_world_body, f_px: float, R_body_cam=None) -> np.ndarray:
    """Pixels ``(K, n, 2)`` [px] the points seen at ``uv_px (K, n, 2)`` in ``K`` frames, with the
    attitudes ``R_world_body (K, 3, 3)``, would have in a *level camera* (NaN for a ray above
    its horizon).

    The level camera is the body camera's mount turned by the body's yaw only:
    ``R_wv = Rz(psi) R_bc`` (no roll, no pitch). A pixel's ray ``d_c = (u/f, v/f, 1)`` is
    ``R_wb R_bc d_c`` in the world and ``R_wv^T R_wb R_bc d_c`` in the level camera, projected
    with the same ``f``. This is the "virtual camera" of image-based visual servoing that makes
    Eq. 10's camera (which translates but does not turn) hold for a camera fixed to a tilting
    body. The mount's 6 cm lever arm is neglected (a 0.02 % depth change at 4 m).
    """
    from .frames import R_BODY_CAM_NOMINAL

    R = np.asarray(R_world_body, dtype=float)
    psi = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    c, s = np.cos(psi), np.sin(psi)
    Rz = np.zeros_like(R)
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    Rbc = np.asarray(R_BODY_CAM_NOMINAL if R_body_cam is None else R_body_cam, dtype=float)
    M = Rbc.T @ (np.swapaxes(Rz, 1, 2) @ R) @ Rbc        # camera -> level-camera rays
    uv = np.asarray(uv_px, dtype=float)
    rays = np.concatenate([uv / f_px, np.ones(uv.shape[:-1] + (1,))], axis=-1)
    lv = rays @ np.swapaxes(M, 1, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = f_px * lv[..., :2] / lv[..., 2:3]
    out[lv[..., 2] <= 0] = np.nan
    return out


def level_camera_pixels(uv_px, R_world_body, f_px: float, R_body_cam=None) -> np.ndarray:
    """Pixels ``(n, 2)`` [px] the points seen at ``uv_px (n, 2)`` would have in a *level camera*
    (one frame of :func:`level_camera_pixels_batch`, where the level camera is defined).

    Raises ValueError where a ray points above the level camera's horizon.
    """
    uv = np.asarray(uv_px, dtype=float).reshape(1, -1, 2)
    out = level_camera_pixels_batch(uv, np.asarray(R_world_body, dtype=float)[None], f_px,
                                    R_body_cam)[0]
    if np.isnan(out).any() and not np.isnan(uv).any():
        raise ValueError("a point is behind the camera (Z_c <= 0)")
    return out


def world_to_camera(P_world, R_wb, p_world, R_bc=None, t_bc=None) -> np.ndarray:
    """World points [m] in the camera frame [m]: ``X_c = R_wc^T (P - p_c)``.

    ``R_wc = R_wb R_bc`` and ``p_c = p_world + R_wb t_bc``: the camera->body rotation ``R_bc``
    and the camera's position ``t_bc`` [m] in the body frame (FLU) are the mount; leave them out
    (identity, zero) to pass the camera's own pose as ``R_wb, p_world``. One pose: ``R_wb``
    (3, 3), ``p_world`` (3,), ``P_world`` (..., 3). ``N`` poses: ``R_wb`` (N, 3, 3),
    ``p_world`` (N, 3), ``P_world`` (N, 3) or (N, k, 3). The projection that follows is
    :func:`project`.
    """
    P = np.asarray(P_world, dtype=float)
    R_wb = np.asarray(R_wb, dtype=float)
    p = np.asarray(p_world, dtype=float)
    R_wc = R_wb if R_bc is None else R_wb @ np.asarray(R_bc, dtype=float)
    if t_bc is not None:
        p = p + R_wb @ np.asarray(t_bc, dtype=float)
    if R_wb.ndim == 2:
        return (P - p) @ R_wc
    if P.ndim == 2:
        return np.einsum("nji,nj->ni", R_wc, P - p)
    return np.einsum("nji,nkj->nki", R_wc, P - p[:, None, :])


def marker_corners_world(centre_world, yaw_rad, size_m) -> np.ndarray:
    """Corners ``(4, 3)`` [m] of a horizontal square marker of side ``size_m`` [m] centred at
    ``centre_world`` [m], turned by ``yaw_rad`` [rad] about world z, in ArUco order (top-left,
    top-right, bottom-right, bottom-left seen from above with the marker's x to the right and
    y up, at yaw 0)."""
    a = size_m / 2
    local = np.array([[-a, a], [a, a], [a, -a], [-a, -a]])
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    xy = local @ np.array([[c, s], [-s, c]])
    return np.column_stack([xy, np.zeros(4)]) + np.asarray(centre_world, dtype=float)


def depth_on_plane(u, v, f, R_wc_row_z, height_m):
    """Depth ``Z_c`` [m] of the point seen at pixel ``(u, v)`` [px] on a horizontal plane.

    The ray ``R_wc (u/f, v/f, 1)`` meets the plane ``height_m`` [m] below the camera at
    ``Z_c = h / (-ray_z)`` (the depths of Eq. 5's points on the target plane). ``R_wc_row_z``
    is the third row ``(r_zx, r_zy, r_zz)`` of the camera->world rotation, as three components.
    Any backend; NumPy components broadcast.
    """
    r0, r1, r2 = R_wc_row_z
    ray_z = r0 * u / f + r1 * v / f + r2
    return height_m / (-ray_z)


def camera_twist(R_wb, w_body, v_world, R_bc, t_bc=None, p_world=None, target_p_world=None,
                 target_v_world=None, target_yaw_rate=None):
    """The camera twist ``(nu, omega)`` relative to the target frame, camera-frame components.

    The ``V = [nu; omega]`` of Eqs. 5-7 for points static in a target frame that moves at
    ``v_t`` (``target_v_world`` [m/s]) and turns at ``w_t = (0, 0, psi_dot)``
    (``target_yaw_rate`` [rad/s]) about its centre ``p_t`` (``target_p_world`` [m]); the
    camera is mounted at ``t_bc`` [m] (body frame) with rotation ``R_bc`` (camera->body)::

        R_wc = R_wb R_bc,  p_c = p + R_wb t_bc,  v_c = v + R_wb (w_b x t_bc)
        nu    = R_wc^T (v_c - v_t - w_t x (p_c - p_t)) = R_wc^T (v - v_t - w_t x (p_c - p_t))
                + R_bc^T (w_b x t_bc)
        omega = R_wc^T (R_wb w_b - w_t) = R_bc^T w_b - R_wc^T w_t

    so that a target point ``P_c`` obeys ``dP_c/dt = -nu - omega x P_c``. Left out: a static
    target (``v_t = 0``, ``w_t = 0``, then ``p_world`` and ``target_p_world`` are not needed)
    and no lever arm (``t_bc = 0``). Components, any backend: ``R_wb`` and ``R_bc`` are
    nested 3x3 lists, the vectors 3-lists (NumPy components may be ``(N,)`` arrays, a batch);
    returns two 3-lists.
    """
    R_wc = matmul(R_wb, R_bc)
    R_cw = transpose(R_wc)
    R_cb = transpose(R_bc)
    v_rel = list(v_world)
    if target_v_world is not None:
        v_rel = [a - b for a, b in zip(v_rel, target_v_world)]
    w_t = None
    if target_yaw_rate is not None:
        w_t = [0.0 * target_yaw_rate, 0.0 * target_yaw_rate, target_yaw_rate]
        p_c = list(p_world)
        if t_bc is not None:
            p_c = [a + b for a, b in zip(p_c, matvec(R_wb, t_bc))]
        r = [a - b for a, b in zip(p_c, target_p_world)]
        v_rel = [a - b for a, b in zip(v_rel, cross(w_t, r))]
    nu = matvec(R_cw, v_rel)
    if t_bc is not None:
        nu = [a + b for a, b in zip(nu, matvec(R_cb, cross(w_body, t_bc)))]
    omega = matvec(R_cb, w_body)
    if w_t is not None:
        omega = [a - b for a, b in zip(omega, matvec(R_cw, w_t))]
    return nu, omega


def simulate_static_point_pixels(P_cam0, V0, A0, t, f) -> np.ndarray:
    """Pixels of a static point seen by a camera whose twist is ``V0 + A0 t`` (camera frame).

    An independent check of Eqs. 5-7 that uses none of them: the camera pose is integrated in
    the world frame (``p_dot = R nu``, ``R_dot = R [omega]x``, from the identity pose at
    ``t = 0``, with SciPy's DOP853 at rtol = atol = 1e-12), and the world point ``P_cam0`` is
    projected at each time of ``t`` (which may be negative).

    Returns:
        ``(len(t), 2)`` pixel coordinates [px].
    """
    from scipy.integrate import solve_ivp

    P_w = np.asarray(P_cam0, dtype=float)
    V0 = _twist(V0, "V0")
    A0 = _twist(A0, "A0")
    t = np.atleast_1d(np.asarray(t, dtype=float))

    def rhs(time, y):
        R = y[3:].reshape(3, 3)
        tw = V0 + A0 * time
        w = tw[3:]
        W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
        return np.concatenate([R @ tw[:3], (R @ W).ravel()])

    y0 = np.concatenate([np.zeros(3), np.eye(3).ravel()])
    out = np.empty((t.size, 2))
    for sign in (1.0, -1.0):
        mask = (t >= 0) if sign > 0 else (t < 0)
        if not mask.any():
            continue
        ts = t[mask]
        end = ts.max() if sign > 0 else ts.min()
        if end == 0.0:
            states = np.tile(y0, (ts.size, 1))
        else:
            sol = solve_ivp(rhs, (0.0, end), y0, method="DOP853", rtol=1e-12, atol=1e-12,
                            dense_output=True)
            states = sol.sol(ts).T
        for k, (time, y) in enumerate(zip(ts, states)):
            R, p = y[3:].reshape(3, 3), y[:3]
            out[np.flatnonzero(mask)[k]] = project(R.T @ (P_w - p), f)
    return out


# --- the CasADi derivation ------------------------------------------------------------------
@dataclass(frozen=True)
class SymbolicCameraModel:
    """Eqs. 5-7 derived with CasADi SX (see :func:`derive_symbolic`).

    Attributes:
        u, v, depth, f: the scalar symbols (named ``u``, ``v``, ``Z``, ``f``).
        V, A: the twist and its derivative, ``SX`` 6-vectors.
        P_cam: the point in the camera frame, ``[u Z/f, v Z/f, Z]``.
        P_cam_dot: its time derivative for a static point, ``-nu - omega x P``.
        r_dot: the pixel velocity ``(2, 1)``; L: ``jacobian(r_dot, V)``, ``(2, 6)``.
        r_ddot: the pixel acceleration ``(2, 1)`` (``d r_dot / dt`` by the chain rule).
        Delta, Xi: ``hessian(r_ddot_k, V) / 2``, symmetric ``(6, 6)``.
    """

    u: object
    v: object
    depth: object
    f: object
    V: object
    A: object
    P_cam: object
    P_cam_dot: object
    r_dot: object
    L: object
    r_ddot: object
    Delta: object
    Xi: object

    variables = ("u", "v", "f", "Z")

    def laurent(self, expr) -> Laurent:
        """Exact expanded form of a scalar expression of this model's symbols."""
        return laurent_from_casadi(expr, self.variables)


@lru_cache(maxsize=1)
def derive_symbolic() -> SymbolicCameraModel:
    """Derive Eqs. 5-7 from the kinematics of a static point seen by a moving camera (CasADi SX).

    1. The point in the camera frame is ``P = [u Z/f, v Z/f, Z]``; static in the world, it moves
       in the camera frame as ``P_dot = -nu - omega x P``.
    2. Pixels are ``r = [f X/Z, f Y/Z]``; so ``r_dot = (dr/dP) P_dot``, and ``L = dr_dot/dV``
       (Eq. 5).
    3. ``r_dot = L(u, v, Z) V``; differentiating in time with ``V_dot = A`` gives
       ``r_ddot = L A + (d(L V)/d(u, v, Z)) [u_dot, v_dot, Z_dot]``, the last term quadratic in
       ``V``; half its Hessian in ``V`` is the symmetric ``Delta`` (u row) and ``Xi`` (v row)
       (Eqs. 6-7).
    """
    import casadi as ca

    u, v, Z, f = (ca.SX.sym(n) for n in ("u", "v", "Z", "f"))
    V = ca.SX.sym("V", 6)
    A = ca.SX.sym("A", 6)
    nu, om = V[:3], V[3:]
    P = ca.vertcat(u * Z / f, v * Z / f, Z)
    P_dot = -nu - ca.cross(om, P)
    X, Y, ZZ = (ca.SX.sym(n) for n in ("X", "Y", "ZZ"))
    r_of_P = ca.vertcat(f * X / ZZ, f * Y / ZZ)
    dr_dP = ca.substitute(ca.jacobian(r_of_P, ca.vertcat(X, Y, ZZ)), ca.vertcat(X, Y, ZZ), P)
    r_dot = dr_dP @ P_dot
    L = ca.jacobian(r_dot, V)
    s = ca.vertcat(u, v, Z)
    s_dot = ca.vertcat(r_dot, P_dot[2])
    quad = ca.jacobian(L @ V, s) @ s_dot
    r_ddot = L @ A + quad
    Delta = 0.5 * ca.hessian(quad[0], V)[0]
    Xi = 0.5 * ca.hessian(quad[1], V)[0]
    return SymbolicCameraModel(u, v, Z, f, V, A, P, P_dot, r_dot, L, r_ddot, Delta, Xi)


# --- Eq. 7 as printed ------------------------------------------------------------------------
#: Eq. 7 exactly as printed (1-based rows/columns in the paper), transcribed entry by entry
#: from the paper's text, with ``P_{z_i}`` written ``Z`` and the subscript ``i`` dropped.
PAPER_EQ7: dict[str, tuple[tuple[str, ...], ...]] = {
    "Delta": (
        ("0", "0", "f/Z**2", "-v/Z", "3*u/(2*Z)", "0"),
        ("0", "0", "0", "-u/(2*Z)", "0", "-f/(2*Z)"),
        ("f/Z**2", "0", "2*u/Z**2", "2*u*v/(f*Z)", "-f/(2*Z) - 2*u**2/(f*Z)", "v/Z"),
        ("-v/Z", "-u/(2*Z)", "2*u*v/(f*Z)", "u + 2*u*v**2/f**2", "-v/2 - 2*u**2*v/f**2",
         "f/2 - u**2/(2*f) + v**2/f"),
        ("3*u/(2*Z)", "0", "-f/(2*Z) - 2*u**2/(f*Z)", "-v/2 - 2*u**2*v/f**2",
         "2*u + 2*u**3/f**2", "-3*u*v/(2*f)"),
        ("0", "-f/(2*Z)", "v/Z", "f/2 - u**2/(2*f) + v**2/f", "-3*u*v/(2*f)", "-u"),
    ),
    "Xi": (
        ("0", "0", "0", "0", "2*v/Z", "f/(2*Z)"),
        ("0", "0", "f/Z**2", "-3*v/(2*Z)", "u/Z", "0"),
        ("0", "f/Z**2", "2*v/Z**2", "f/(2*Z) + 2*v**2/(f*Z)", "-u*v/(f*Z)", "-u/Z"),
        ("0", "-3*v/(2*Z)", "-f/(2*Z) + 2*v**2/(f*Z)", "2*v + 2*v**3/f**2",
         "-u/2 - 2*u*v**2/f**2", "-3*u*v/(2*f)"),
        ("f/(2*Z)", "u/v", "-u*v/(f*Z)", "-u/2 - 2*u*v**2/f**2", "v + 2*u*v/f**2",
         "f/2 + u**2/f - v**2/(2*f)"),
        ("f/(2*Z)", "0", "-u/Z", "3*u*v/(2*f)", "f/2 + u**2/f - v**2/(2*f)", "-v"),
    ),
}


def _eval_printed(expr: str, u, v, depth, f):
    return eval(compile(expr, "<Eq. 7>", "eval"), {"__builtins__": {}},
                {"u": u, "v": v, "Z": depth, "f": f})


def paper_second_order_terms(u, v, depth, f) -> tuple[np.ndarray, np.ndarray]:
    """``(Delta, Xi)`` exactly as printed in the paper's Eq. 7, ``(6, 6)`` each, for one point.

    Kept to show what a controller using the printed matrices would compute; do not use them
    as a model (see :func:`paper_errata`).
    """
    u, v, depth, f = (float(x) for x in (u, v, depth, f))
    return tuple(np.array([[_eval_printed(e, u, v, depth, f) for e in row]
                           for row in PAPER_EQ7[name]]) for name in ("Delta", "Xi"))


def _classify(printed: Laurent, derived: Laurent) -> str:
    if (printed + derived).is_zero():
        return "sign"
    if not derived.is_zero() and set(printed.terms) == set(derived.terms):
        ratios = {printed.terms[k] / derived.terms[k] for k in derived.terms}
        if len(ratios) == 1:
            return f"factor {ratios.pop()}"
        if all(abs(r) == 1 for r in ratios):
            return "sign of a term"
        return "coefficient of a term"
    return "wrong term"


@lru_cache(maxsize=1)
def _comparison() -> tuple[dict, ...]:
    import casadi as ca

    model = derive_symbolic()
    rows = []
    for name, derived_M in (("Delta", model.Delta), ("Xi", model.Xi)):
        printed_M = PAPER_EQ7[name]
        for i in range(6):
            for j in range(6):
                printed_sx = _eval_printed(printed_M[i][j], model.u, model.v, model.depth,
                                           model.f)
                difference = model.laurent(ca.SX(printed_sx) - derived_M[i, j])
                printed = model.laurent(ca.SX(printed_sx))
                derived = model.laurent(derived_M[i, j])
                mirror = model.laurent(ca.SX(_eval_printed(printed_M[j][i], model.u, model.v,
                                                           model.depth, model.f)))
                term = (f"{TWIST_NAMES[i]}**2" if i == j
                        else f"{TWIST_NAMES[min(i, j)]}*{TWIST_NAMES[max(i, j)]}")
                length_power = -(i < 3) - (j < 3)   # nu: [m/s], omega: [rad/s]
                consistent = all(e[0] + e[1] + e[2] == 1 and e[3] == length_power
                                 for e in printed.terms)
                rows.append({
                    "matrix": name, "row": i + 1, "col": j + 1,
                    "printed": printed_M[i][j], "derived": str(derived),
                    "difference": str(difference), "equal": difference.is_zero(),
                    "kind": "" if difference.is_zero() else _classify(printed, derived),
                    "asymmetric": not (printed - mirror).is_zero(),
                    "term": term, "dimensionally_consistent": consistent,
                })
    return tuple(rows)


def compare_with_paper() -> list[dict]:
    """Every printed entry of Eq. 7 (both matrices, both triangles) against the derivation.

    Each row: ``matrix`` ("Delta"/"Xi"), 1-based ``row``/``col`` as printed, ``printed`` (our
    transcription), ``derived`` (the symmetric derived entry, expanded exactly), ``difference``
    (printed - derived, expanded exactly: "0" when they agree), ``equal``, ``kind`` (how they
    differ: "sign", "factor c", "sign of a term", "coefficient of a term", "wrong term"),
    ``asymmetric`` (the printed matrix differs from its own transpose there) and ``term`` (the
    product of twist components the entry multiplies), ``dimensionally_consistent`` (every
    printed term has the units the entry needs: [px] times [1/m] per linear-velocity factor,
    so that ``V^T Delta V`` is in [px/s^2]).
    """
    return [dict(r) for r in _comparison()]


def paper_errata() -> list[dict]:
    """The printed entries of Eq. 7 that do not equal the derived symmetric matrices.

    Computed, not typed: each printed entry is parsed into CasADi, the derived entry subtracted,
    and the difference expanded exactly (:func:`pinnvs.symbolic.laurent_from_casadi`). Returns
    dicts with ``matrix, row, col, printed, derived, kind`` (1-based positions as printed; see
    :func:`compare_with_paper` for ``kind``) plus ``asymmetric`` and ``term``.
    """
    keys = ("matrix", "row", "col", "printed", "derived", "kind", "asymmetric", "term")
    return [{k: r[k] for k in keys} for r in _comparison() if not r["equal"]]
