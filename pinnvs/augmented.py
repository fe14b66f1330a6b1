"""Augmented dynamics visual servoing (ADVS): the paper's Eqs. 8-15.

The ADVS state joins the depth subsystem, the image of ``n`` points and the attitude (Eq. 14);
with each second-order equation written as two first-order ones it has ``4n + 8`` components.
Our layout (:class:`StateLayout`; ``n = 4`` gives the paper's 24)::

    index            name                       unit    meaning
    0                h                          m       height of the camera above the target
                                                        plane (eta_dep; world z up)
    1                h_dot                      m/s
    2 .. 2n+1        u1 v1 ... un vn            px      r: the points' pixels (principal point
                                                        at 0)
    2n+2 .. 4n+1     u1_dot v1_dot ...          px/s    r_dot
    4n+2 .. 4n+4     phi theta psi              rad     eta_i (Z-Y-X Euler angles)
    4n+5 .. 4n+7     phi_dot theta_dot psi_dot  rad/s

Inputs (Eq. 14's ``u_ADVS = [u_dep, u_pos, u_i]``)::

    index  0              1    2    3      4        5
    name   u_z (u_dep)    u_x  u_y  u_phi  u_theta  u_psi        [N, N, N, N m, N m, N m]

where ``u_x, u_y, u_z`` are Eq. 4's auxiliary inputs (world-frame force components).

Choices the paper leaves open, made here (and tested):

* **dep/pos split** (Eq. 9): for the downward camera ``eta_dep`` is the height ``h`` (world z) and
  ``eta_pos = (x, y)`` the horizontal position, world frame. So ``h_dd = -g + u_z/m`` and
  ``eta_pos_dd = u_pos / m`` (``f_pos = 0``, ``J_pos = I/m``: Eq. 4's outer loop).
* **R_cam^UAV** (Eq. 10): the 2x2 map from the world horizontal velocity to the camera's
  ``(nu_x, nu_y)``. The camera is mounted as :data:`pinnvs.frames.R_BODY_CAM_NOMINAL`
  (``x_c = -y_b``, ``y_c = -x_b``), so body ``(x, y)`` -> camera ``(x, y)`` is
  ``C = [[0, -1], [-1, 0]]``; with the yaw ``psi`` (a state) we use
  ``R_cam^UAV(psi) = C Rz(psi)^T`` (:func:`r_cam_uav`), which is the paper's constant matrix at
  ``psi = 0``.
* **depth**: the points lie on the horizontal target plane (the ArUco marker). With Eq. 10's
  level camera every point's depth is ``h``; in the full model the depth of the point seen at
  pixel ``(u, v)`` is ``h / (-(R_wc [u/f, v/f, 1])_z)``.
* **the target is static** in both nominal models: the ground vehicle's own motion is not in
  ``f_N-ADVS`` (it is part of what the PINN must learn, the paper's ``D_ADVS``).
* **the camera sits at the centre of mass** (no lever arm).

Two nominal models:

* :func:`advs_derivative_paper` is ``f_N-ADVS`` as the paper writes it (Eqs. 9-14 with Eq. 10:
  ``V = [R_cam^UAV eta_pos_dot, 0, 0, 0, 0]``). The horizontal velocity it needs is recovered
  from ``r_dot`` (``r_dot_i = -(f/h) R_cam^UAV eta_pos_dot``). With Eq. 10 every quadratic term
  of Eq. 6 vanishes (the ``nu_x, nu_y`` block of ``Delta`` and ``Xi`` is zero), so the image
  model reduces to ``r_dd_i = -(f/h) R_cam^UAV u_pos / m``, the same for every point.
* :func:`advs_derivative_full` lifts the restriction: the camera turns with the body
  (``omega != 0``) and climbs (``nu_z != 0``), with per-point depths, so tilting to accelerate
  moves the image. The horizontal velocity is recovered from ``r_dot`` by least squares.

:func:`flow_map` is the discrete ``F_ADVS(T, eta[k], u[k])`` of Eq. 15: classical RK4 with the
input held over ``T``. All functions take NumPy arrays ``(..., 4n+8)``, torch tensors (a batch
for the PINN) or CasADi vectors (the NMPC's model).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import camera_twist as twist_of_camera
from .camera import (depth_on_plane, interaction_matrix, interaction_rows, marker_corners_world,
                     pixel_motion, project, world_to_camera)
from .frames import R_BODY_CAM_NOMINAL, euler_to_rotmat, zyx_rotation
from .nominal import nominal_accelerations
from .params import CAMERA, TABLE_I, MultirotorParams
from .symbolic import NUMPY, backend_of, cross, matmul, matvec, rk4, transpose

__all__ = ["StateLayout", "INPUT_NAMES", "r_cam_uav", "rotation_world_body",
           "advs_derivative_paper", "advs_derivative_full", "advs_derivative", "flow_map",
           "pixels_from_pose", "state_from_pose", "camera_twist", "MODELS"]

INPUT_NAMES = ("u_z", "u_x", "u_y", "u_phi", "u_theta", "u_psi")
MODELS = ("paper", "full")


@dataclass(frozen=True)
class StateLayout:
    """Index layout of the ``4n + 8`` ADVS state (see the module docstring).

    >>> lay = StateLayout(4)
    >>> lay.size, lay.r, lay.euler
    (24, slice(2, 10, None), slice(18, 21, None))
    """

    n_points: int = 4

    def __post_init__(self):
        if self.n_points < 1:
            raise ValueError(f"n_points must be >= 1, got {self.n_points}")

    @property
    def size(self) -> int:
        return 4 * self.n_points + 8

    @property
    def h(self) -> int:
        return 0

    @property
    def h_dot(self) -> int:
        return 1

    @property
    def r(self) -> slice:
        return slice(2, 2 + 2 * self.n_points)

    @property
    def r_dot(self) -> slice:
        return slice(2 + 2 * self.n_points, 2 + 4 * self.n_points)

    @property
    def euler(self) -> slice:
        return slice(2 + 4 * self.n_points, 5 + 4 * self.n_points)

    @property
    def euler_rates(self) -> slice:
        return slice(5 + 4 * self.n_points, 8 + 4 * self.n_points)

    @property
    def names(self) -> tuple[str, ...]:
        n = self.n_points
        pix = [f"{c}{i}" for i in range(1, n + 1) for c in "uv"]
        return (("h", "h_dot") + tuple(pix) + tuple(p + "_dot" for p in pix)
                + ("phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot"))

    @property
    def units(self) -> tuple[str, ...]:
        n = self.n_points
        return ("m", "m/s") + ("px",) * (2 * n) + ("px/s",) * (2 * n) + ("rad",) * 3 + ("rad/s",) * 3

    def table(self) -> list[tuple[int, str, str]]:
        """``(index, name, unit)`` rows."""
        return list(zip(range(self.size), self.names, self.units))


# --- small helpers on nested lists (any backend) --------------------------------------------

_R_BC = [[float(x) for x in row] for row in R_BODY_CAM_NOMINAL]  # camera -> body
_C2 = [[_R_BC[0][0], _R_BC[1][0]], [_R_BC[0][1], _R_BC[1][1]]]    # body xy -> camera xy


def rotation_world_body(be, phi, theta, psi):
    """``R = Rz(psi) Ry(theta) Rx(phi)`` (body -> world) as a nested list, any backend
    (:func:`pinnvs.frames.zyx_rotation` with the backend's ``cos``/``sin``)."""
    return zyx_rotation(be.cos, be.sin, phi, theta, psi)


def r_cam_uav(be, psi):
    """Eq. 10's ``R_cam^UAV`` (2x2 nested list): world horizontal -> camera ``(x_c, y_c)``.

    ``C Rz(psi)^T`` with ``C = [[0, -1], [-1, 0]]`` for the nominal downward camera; at
    ``psi = 0`` it is the constant matrix of the paper.
    """
    cp, sp = be.cos(psi), be.sin(psi)
    rzt = [[cp, sp], [-sp, cp]]
    return matmul(_C2, rzt)


def _split_state(be, eta, n):
    s = be.split(eta)
    if len(s) != 4 * n + 8:
        raise ValueError(f"the ADVS state for n = {n} points has {4 * n + 8} components "
                         f"(4n + 8), got {len(s)}")
    lay = StateLayout(n)
    return (s[0], s[1], s[lay.r], s[lay.r_dot], s[lay.euler], s[lay.euler_rates])


def _split_input(be, u):
    uu = be.split(u)
    if len(uu) != 6:
        raise ValueError(f"the ADVS input has 6 components {INPUT_NAMES}, got {len(uu)}")
    return uu


def _inner_loop(euler_rates, uu, params, disturbance):
    # Eq. 4 in our input order: [u_x, u_y, u_z, u_phi, u_theta, u_psi]
    u4 = [uu[1], uu[2], uu[0], uu[3], uu[4], uu[5]]
    return nominal_accelerations(euler_rates, u4, params, disturbance)


def advs_derivative_paper(eta, u, n_points: int = 4, params: MultirotorParams = TABLE_I,
                          f_px: float = CAMERA.f_px, disturbance=None):
    """``f_N-ADVS`` exactly as the paper writes it (Eqs. 9-14 with Eq. 10's restriction).

    Args:
        eta: ADVS state, ``(..., 4n+8)`` (layout: :class:`StateLayout`).
        u: ``(..., 6)`` input ``[u_z, u_x, u_y, u_phi, u_theta, u_psi]`` [N, N m].
        n_points: n; params: nominal parameters; f_px: focal length [px].
        disturbance: optional ``(..., 6)`` ``[D_o; D_i]`` of Eq. 4 [m/s^2, rad/s^2].

    Returns:
        ``eta_dot`` with the same layout (CasADi: a column vector).
    """
    be = backend_of(eta, u, disturbance)
    h, h_dot, r, r_dot, euler, rates = _split_state(be, eta, n_points)
    uu = _split_input(be, u)
    d = None if disturbance is None else be.split(disturbance)
    acc = _inner_loop(rates, uu, params, d)            # [x_dd, y_dd, z_dd, eul_dd...]
    R2 = r_cam_uav(be, euler[2])
    a_cam = matvec(R2, acc[0:2])                        # R_cam^UAV eta_pos_dd
    # R_cam^UAV eta_pos_dot from r_dot = -(f/h) R_cam^UAV eta_pos_dot (mean over the points)
    n = n_points
    nu_x = -(h / f_px) * sum(r_dot[2 * i] for i in range(n)) / n
    nu_y = -(h / f_px) * sum(r_dot[2 * i + 1] for i in range(n)) / n
    zero = 0.0 * h
    V = [nu_x, nu_y, zero, zero, zero, zero]            # Eq. 10
    A = [a_cam[0], a_cam[1], zero, zero, zero, zero]    # Eq. 10
    r_dd = []
    for i in range(n):
        _, acc_i = pixel_motion(r[2 * i], r[2 * i + 1], h, f_px, V, A)   # Eq. 11
        r_dd += list(acc_i)
    return be.stack([h_dot, acc[2]] + list(r_dot) + r_dd + list(rates) + acc[3:6])


def _body_rates(be, euler, rates, euler_acc):
    """Body rates and their derivative from Euler angles, rates and accelerations (Z-Y-X)."""
    phi, theta, _ = euler
    pd, td, sd = rates
    cf, sf, ct, st = be.cos(phi), be.sin(phi), be.cos(theta), be.sin(theta)
    W = [[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]]
    Wd = [[0.0, 0.0, -ct * td], [0.0, -sf * pd, cf * ct * pd - sf * st * td],
          [0.0, -cf * pd, -sf * ct * pd - cf * st * td]]
    w = matvec(W, rates)
    wd = [a + b for a, b in zip(matvec(W, euler_acc), matvec(Wd, rates))]
    return w, wd


def camera_twist(be, euler, rates, euler_acc, v_world, a_world):
    """Camera twist ``V`` and ``A = dV/dt`` (camera-frame components) from the body motion.

    ``V`` is :func:`pinnvs.camera.camera_twist` for a static target and no lever arm
    (``nu_c = R_cw v``, ``omega_c = R_cb omega_b``); its derivative is
    ``nu_c_dot = R_cw a - omega_c x nu_c``, ``omega_c_dot = R_cb omega_b_dot``. Returns
    ``(V, A, R_wc)`` as lists (any backend).
    """
    R_wb = rotation_world_body(be, *euler)
    R_wc = matmul(R_wb, _R_BC)
    R_cw = transpose(R_wc)
    R_cb = transpose(_R_BC)
    w_b, wd_b = _body_rates(be, euler, rates, euler_acc)
    nu_c, w_c = twist_of_camera(R_wb, w_b, v_world, _R_BC)
    nud_c = [a - b for a, b in zip(matvec(R_cw, a_world), cross(w_c, nu_c))]
    return nu_c + w_c, nud_c + matvec(R_cb, wd_b), R_wc


def advs_derivative_full(eta, u, n_points: int = 4, params: MultirotorParams = TABLE_I,
                         f_px: float = CAMERA.f_px, disturbance=None):
    """The ADVS model without Eq. 10's restriction: the camera turns and climbs with the body.

    Same state, input and return layout as :func:`advs_derivative_paper`. The twist is the
    camera's full ``[nu; omega]``: the horizontal velocity is recovered from ``r_dot`` by least
    squares (the vertical one is ``h_dot``, the rotation comes from the Euler rates), each point's
    depth follows from the target plane, and the pixel accelerations are Eq. 6 with the derived
    Eq. 7 (:func:`pinnvs.camera.pixel_motion`).
    """
    be = backend_of(eta, u, disturbance)
    h, h_dot, r, r_dot, euler, rates = _split_state(be, eta, n_points)
    uu = _split_input(be, u)
    d = None if disturbance is None else be.split(disturbance)
    acc = _inner_loop(rates, uu, params, d)
    f = f_px
    R_wb = rotation_world_body(be, *euler)
    R_wc = matmul(R_wb, _R_BC)
    R_cw = transpose(R_wc)
    w_c = matvec(transpose(_R_BC), _body_rates(be, euler, rates, acc[3:6])[0])
    # per-point depth on the plane, and least squares for the horizontal velocity
    depths, N11, N12, N22, b1, b2 = [], 0.0, 0.0, 0.0, 0.0, 0.0
    for i in range(n_points):
        ui, vi = r[2 * i], r[2 * i + 1]
        Z = depth_on_plane(ui, vi, f, R_wc[2], h)
        depths.append(Z)
        Lu, Lv = interaction_rows(ui, vi, Z, f)
        rows = []
        for L, rd in ((Lu, r_dot[2 * i]), (Lv, r_dot[2 * i + 1])):
            g = [sum(L[k] * R_cw[k][j] for k in range(3)) for j in range(3)]  # L_nu R_cw
            y = rd - sum(L[3 + k] * w_c[k] for k in range(3)) - g[2] * h_dot
            rows.append((g[0], g[1], y))
        for g0, g1, y in rows:
            N11, N12, N22 = N11 + g0 * g0, N12 + g0 * g1, N22 + g1 * g1
            b1, b2 = b1 + g0 * y, b2 + g1 * y
    det = N11 * N22 - N12 * N12
    vx = (N22 * b1 - N12 * b2) / det
    vy = (N11 * b2 - N12 * b1) / det
    V, A, _ = camera_twist(be, euler, rates, acc[3:6], [vx, vy, h_dot], acc[0:3])
    r_dd = []
    for i in range(n_points):
        _, acc_i = pixel_motion(r[2 * i], r[2 * i + 1], depths[i], f, V, A)
        r_dd += list(acc_i)
    return be.stack([h_dot, acc[2]] + list(r_dot) + r_dd + list(rates) + acc[3:6])


def advs_derivative(eta, u, model: str = "paper", **kwargs):
    """``eta_dot`` of the chosen nominal model: ``"paper"`` (Eq. 10) or ``"full"``."""
    if model == "paper":
        return advs_derivative_paper(eta, u, **kwargs)
    if model == "full":
        return advs_derivative_full(eta, u, **kwargs)
    raise ValueError(f"model must be one of {MODELS}, got {model!r}")


def flow_map(T: float, eta, u, model: str = "paper", steps: int = 4, **kwargs):
    """``F_ADVS(T, eta[k], u[k])`` (Eq. 15): RK4 over ``T`` [s] in ``steps`` steps, ``u`` held.

    The default, ``steps = 4`` at the 50 Hz outer loop (``T = 0.02 s``), is a 5 ms RK4 step.
    Any backend; keyword arguments go to :func:`advs_derivative` (``n_points``, ``params``,
    ``f_px``, ``disturbance``).
    """
    return rk4(lambda x, uu: advs_derivative(x, uu, model=model, **kwargs), eta, u, T, steps)


# --- from a pose to the ADVS state (NumPy) --------------------------------------------------
def pixels_from_pose(p_world, euler, points_world, f_px: float = CAMERA.f_px,
                     R_body_cam=R_BODY_CAM_NOMINAL) -> np.ndarray:
    """Pixels ``r = [u1, v1, ...]`` [px] of world points ``(n, 3)`` [m] seen from a pose.

    The camera is at ``p_world`` [m] with body Euler angles ``euler`` [rad]; its rotation is
    ``R_wb R_body_cam``.
    """
    P_c = world_to_camera(points_world, euler_to_rotmat(*euler), p_world, R_body_cam)
    return project(P_c, f_px).reshape(-1)   # raises for a point behind the camera


def state_from_pose(p_world, v_world, euler, euler_rates, points_world,
                    plane_height_m: float = 0.0, f_px: float = CAMERA.f_px) -> np.ndarray:
    """The ADVS state of a vehicle moving over static points on the plane ``z = plane_height``.

    ``r`` by projection, ``r_dot = L V`` with the camera's full twist, ``h = z - plane_height``.
    """
    pts = np.asarray(points_world, dtype=float)
    if not np.allclose(pts[:, 2], plane_height_m):
        raise ValueError("points_world must lie on the plane z = plane_height_m")
    r = pixels_from_pose(p_world, euler, pts, f_px)
    depth = world_to_camera(pts, euler_to_rotmat(*euler), p_world, R_BODY_CAM_NOMINAL)[:, 2]
    V, _, _ = camera_twist(NUMPY, [float(a) for a in euler], [float(a) for a in euler_rates],
                           [0.0, 0.0, 0.0], [float(a) for a in v_world], [0.0, 0.0, 0.0])
    r_dot = interaction_matrix(r[0::2], r[1::2], depth, f_px) @ np.asarray(V, dtype=float)
    h = float(p_world[2]) - plane_height_m
    return np.concatenate([[h, float(v_world[2])], r, r_dot, np.asarray(euler, dtype=float),
                           np.asarray(euler_rates, dtype=float)])


# --- a manoeuvre that tilts to accelerate -----------------------------------------------------
def square_marker_corners(size_m: float = CAMERA.marker_size_m, center_world=(0.0, 0.0, 0.0),
                          yaw_rad: float = 0.0) -> np.ndarray:
    """Corners ``(4, 3)`` [m] of a horizontal square marker, in ArUco order: the size-first
    spelling of :func:`pinnvs.camera.marker_corners_world` (centred at the origin by default)."""
    return marker_corners_world(center_world, yaw_rad, size_m)


@dataclass(frozen=True)
class ManoeuvreResult:
    """A tilt-to-accelerate manoeuvre flown on the full model, with both models evaluated.

    Arrays over time (``K`` samples at ``dt``):
        t [s]; eta ``(K, 4n+8)`` the state; u ``(K, 6)`` the inputs;
        r_ddot_full, r_ddot_paper ``(K, 2n)`` [px/s^2] on the same states;
        r_dot_left_out ``(K, 2n)`` [px/s]: the pixel velocity of the twist components Eq. 10
        sets to zero (``omega``, ``nu_z``);
        horizon_error ``(K_h,)`` [px]: the largest pixel error of the paper model's open-loop
        prediction over ``horizon_s`` started at ``t_horizon``.
    """

    t: np.ndarray
    eta: np.ndarray
    u: np.ndarray
    r_ddot_full: np.ndarray
    r_ddot_paper: np.ndarray
    r_dot_left_out: np.ndarray
    t_horizon: np.ndarray
    horizon_error: np.ndarray
    horizon_s: float


def tilt_manoeuvre(tilt_rad: float = np.radians(10.0), period_s: float = 2.0,
                   altitude_m: float = 4.0, dt: float = 0.02, horizon_s: float = 1.0,
                   n_horizons: int = 8, params: MultirotorParams = TABLE_I,
                   f_px: float = CAMERA.f_px, marker_size_m: float = CAMERA.marker_size_m,
                   progress: bool = False) -> ManoeuvreResult:
    """Hover over the marker, pitch forward to accelerate, pitch back to stop (``period_s``).

    The pitch follows ``theta(t) = tilt sin(w t) (1 - cos(w t)) / 2``, ``w = 2 pi / period``, through a PD law on Eq. 4's inner
    loop, the thrust holds the altitude (``u_T = m g / (cos phi cos theta)``) and the auxiliary
    inputs are ``u_T R e_3`` (:func:`pinnvs.nominal.auxiliary_from_thrust`), so the vehicle
    accelerates *because* it tilts. The truth is the full model (which reproduces the projected
    image exactly: see the tests); both models are evaluated on it, and the paper model's 1 s
    open-loop prediction (the NMPC's horizon) is compared with it.
    """
    from .progress import tqdm

    from .nominal import auxiliary_from_thrust, inertia_ratios

    n = 4
    lay = StateLayout(n)
    m, g = params.mass_kg, params.g_mps2
    _, a2, _ = inertia_ratios(params)
    w = 2 * np.pi / period_s
    K = int(round(period_s / dt)) + int(round(horizon_s / dt)) + 1
    pts = square_marker_corners(marker_size_m)
    eta = state_from_pose([0.0, 0.0, altitude_m], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
                          [0.0, 0.0, 0.0], pts, f_px=f_px)
    t = np.arange(K) * dt
    etas, us = np.empty((K, lay.size)), np.empty((K, 6))
    kp, kd = 400.0, 40.0
    for k in tqdm(range(K), disable=not progress, desc="manoeuvre"):
        tk = t[k]
        # theta = tilt sin(w t) (1 - cos(w t)) / 2: starts and ends level and at rest
        on = tk < period_s
        sn, cs = np.sin(w * tk), np.cos(w * tk)
        th_ref = tilt_rad * sn * (1 - cs) / 2 if on else 0.0
        thd_ref = tilt_rad * w * (cs - cs * cs + sn * sn) / 2 if on else 0.0
        thdd_ref = tilt_rad * w * w * (-sn + 4 * sn * cs) / 2 if on else 0.0
        phi, theta, psi = eta[lay.euler]
        pd, td, sd = eta[lay.euler_rates]
        u_theta = params.Jy_kgm2 * (thdd_ref + kp * (th_ref - theta) + kd * (thd_ref - td)
                                    - a2 * sd * pd)
        u_phi = params.Jx_kgm2 * (-kp * phi - kd * pd)
        u_psi = params.Jz_kgm2 * (-kp * psi - kd * sd)
        u_T = (m * g - 2.0 * m * eta[lay.h_dot] - m * (eta[lay.h] - altitude_m)) / (
            np.cos(phi) * np.cos(theta))
        ux, uy, uz = auxiliary_from_thrust(u_T, phi, theta, psi)
        us[k] = [uz, ux, uy, u_phi, u_theta, u_psi]
        etas[k] = eta
        eta = flow_map(dt, eta, us[k], model="full", n_points=n, params=params, f_px=f_px)
    kw = dict(n_points=n, params=params, f_px=f_px)
    full = advs_derivative_full(etas, us, **kw)[:, lay.r_dot]
    paper = advs_derivative_paper(etas, us, **kw)[:, lay.r_dot]
    # pixel velocity of the components Eq. 10 drops: omega and nu_z
    left_out = np.empty((K, 2 * n))
    for k in range(K):
        e = etas[k]
        R_wc = euler_to_rotmat(*e[lay.euler]) @ R_BODY_CAM_NOMINAL
        r = e[lay.r]
        depth = depth_on_plane(r[0::2], r[1::2], f_px, R_wc[2], e[lay.h])
        V, _, _ = camera_twist(NUMPY, list(e[lay.euler]), list(e[lay.euler_rates]),
                               [0.0] * 3, [0.0, 0.0, e[lay.h_dot]], [0.0] * 3)
        V = np.asarray(V, dtype=float)
        V[:2] = 0.0  # keep nu_z (from the climb rate) and omega only
        left_out[k] = interaction_matrix(r[0::2], r[1::2], depth, f_px) @ V
    # open-loop prediction of the paper model over the horizon, from several start times
    steps_h = int(round(horizon_s / dt))
    starts = np.linspace(0, K - steps_h - 1, n_horizons).astype(int)
    errs = np.empty(len(starts))
    for j, k0 in enumerate(starts):
        e = etas[k0]
        worst = 0.0
        for k in range(k0, k0 + steps_h):
            e = flow_map(dt, e, us[k], model="paper", **kw)
            worst = max(worst, float(np.abs(e[lay.r] - etas[k + 1][lay.r]).max()))
        errs[j] = worst
    return ManoeuvreResult(t, etas, us, full, paper, left_out, t[starts], errs, horizon_s)
