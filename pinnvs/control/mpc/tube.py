"""Tube MPC (Mayne, Seron & Rakovic 2005, the paper's [27]): a baseline of Table VI.

The nominal MPC (the same Eq. 20 problem and real-time iteration as the proposed controller,
on the *nominal* model) plans from a **nominal state** ``eta_nom`` that evolves by the model,
``eta_nom[k+1] = F(T, eta_nom[k], u_nom[k])``, and an **ancillary feedback** keeps the vehicle
near it:

``u[k] = u_nom[k] + K C (eta[k] - eta_nom[k])``, clipped to ``U``.

* ``C`` (:func:`servo_coordinates`) takes the six coordinates the force servos, ``z = [h,
  h_dot, c_x, c_y, c_x_dot, c_y_dot]`` (height, climb rate, the marker centroid's pixel and its
  rate): the nominal model's Euler angles move no pixel (Eq. 10) and the image shape around
  the centroid is not controllable (it follows ``h``), so the full 24-state linearisation at
  hover has uncontrollable modes on the unit circle and no LQR makes ``rho(A + BK) < 1`` there.
  The torques get no feedback (the controller sends only the force; the attitude loop makes
  the moments).
* ``K`` (:func:`ancillary_gain`) is the discrete LQR of the model linearised at hover
  (``DiscreteModel.linearize``) reduced to ``z`` (``A_z = C A E``, ``B_z = C B``, ``E`` the
  lift of :func:`servo_coordinates`), inputs ``[u_z, u_x, u_y]``.
* **The disturbance bound is measured** (:func:`measured_residual_bound`): the one-step
  prediction residual ``w = C (eta[k+1] - F(T, eta[k], u[k]))`` of the nominal model on a
  flight of the image PID, with the states from the same measurement path the NMPC uses
  (estimator + level camera) and ``u`` the commanded thrust along the estimated body z, i.e.
  what a real vehicle could log; ``w_bar`` is a high quantile (default 0.99) of ``|w|`` per
  component.
* **The tube** (:func:`tube_bound`): the error ``e = z - z_nom`` obeys
  ``e[k+1] = A_K e[k] + w[k]``, ``A_K = A_z + B_z K``. For the box ``W = {|w| <= w_bar}``
  the minimal robust invariant set has the outer bound (Rakovic et al. 2005)
  ``|e| <= (1 - alpha)^-1 sum_{j<M} |A_K^j| w_bar``, with ``alpha`` the smallest number with
  ``|A_K^M| w_bar <= alpha w_bar`` (so ``A_K^M W`` lies in ``alpha W``); per component.
* **Tightening** (:func:`tightened_bounds`): the state box of the nominal problem shrinks by
  the tube (height by ``e_h``, every image point by the centroid's ``e_cx, e_cy``), the input
  box by ``|K| e_bar``; each at most ``max_share`` of its half-width (reported when capped).

**Which variant.** The nominal state evolves by the model between ticks, as tube MPC does; it
is *reset to the measurement when the measured error leaves the tube* (any component of ``|e|``
above ``e_bar``). Mayne et al. make ``eta_nom[k]`` a decision variable constrained to
``eta[k] - Z``; with a moving target that the nominal model (a static target, Eq. 10) cannot
predict, the error leaves the tube whenever the AGV accelerates, and the reset is the
simple form of that choice (counted in :attr:`TubeMPCController.counters` ``"tube_resets"``).
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

from ...augmented import StateLayout, square_marker_corners, state_from_pose
from ..base import Command, Observation
from .controller import NMPCController
from .problem import MPCProblem, Plan

__all__ = ["servo_coordinates", "hover_state", "ancillary_gain", "tube_bound",
           "tightened_bounds", "measured_residual_bound", "TubeMPCController",
           "SERVO_NAMES", "FORCE_INPUTS"]

#: names of the servoed coordinates z (units: m, m/s, px, px, px/s, px/s)
SERVO_NAMES = ("h", "h_dot", "c_x", "c_y", "c_x_dot", "c_y_dot")
#: the inputs the ancillary feedback moves: u_z, u_x, u_y [N]
FORCE_INPUTS = (0, 1, 2)


def servo_coordinates(layout: StateLayout) -> tuple[np.ndarray, np.ndarray]:
    """``C (6, nx)`` taking ``eta`` to ``z`` (:data:`SERVO_NAMES`) and its lift ``E (nx, 6)``
    (height, climb rate; every image point shifted by the centroid's pixel and rate), with
    ``C E = I``."""
    n, nx = layout.n_points, layout.size
    C = np.zeros((6, nx))
    E = np.zeros((nx, 6))
    C[0, layout.h] = C[1, layout.h_dot] = 1.0
    E[layout.h, 0] = E[layout.h_dot, 1] = 1.0
    for j, sl in ((2, layout.r), (4, layout.r_dot)):
        idx = np.arange(sl.start, sl.stop)
        for ax in (0, 1):
            C[j + ax, idx[ax::2]] = 1.0 / n
            E[idx[ax::2], j + ax] = 1.0
    return C, E


def hover_state(problem: MPCProblem, h_m: float) -> np.ndarray:
    """The nominal model's hover over the centred marker at camera height ``h_m`` [m]."""
    cam = problem.camera
    return state_from_pose([0.0, 0.0, h_m], [0, 0, 0], [0, 0, 0], [0, 0, 0],
                           square_marker_corners(cam.marker_size_m),
                           f_px=getattr(problem.model, "f_px", cam.f_px))


def ancillary_gain(problem: MPCProblem, h_m: float, q_scale: float = 1.0,
                   r_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discrete LQR ``K (3, 6)`` of the model linearised at hover (``h_m``), reduced to ``z``.

    Weights: Bryson's ``Q`` of the problem mapped to ``z`` (``E' Q E`` per coordinate, times
    ``q_scale``) and the problem's ``R`` of the force inputs (times ``r_scale``).
    Returns ``K``, ``A_z (6, 6)``, ``B_z (6, 3)``; ``u = u_nom + K e`` (sign included).
    """
    C, E = servo_coordinates(problem.layout)
    eta0 = hover_state(problem, h_m)
    A, B = problem.model.linearize(eta0[None], problem.u_hover[None], problem.T_s)
    Az, Bz = C @ A[0] @ E, C @ B[0][:, list(FORCE_INPUTS)]
    Qz = q_scale * np.diag(E.T @ (problem.Q[:, None] * E)).copy()
    Qz = np.diag(Qz)
    Rz = r_scale * np.diag(problem.R[list(FORCE_INPUTS)])
    P = solve_discrete_are(Az, Bz, Qz, Rz)
    K = -np.linalg.solve(Rz + Bz.T @ P @ Bz, Bz.T @ P @ Az)
    return K, Az, Bz


def tube_bound(A_K: np.ndarray, w_bar: np.ndarray, M: int | None = None,
               alpha_max: float = 0.5, M_max: int = 5000) -> tuple[np.ndarray, float, int]:
    """Outer bound ``e_bar`` of the minimal robust invariant set of ``e+ = A_K e + w``,
    ``|w| <= w_bar`` (component-wise), after Rakovic et al. (2005).

    ``s_M = sum_{j=0}^{M-1} |A_K^j| w_bar``, ``alpha = max_i (|A_K^M| w_bar)_i / w_bar_i``
    (``A_K^M W`` within ``alpha W``), ``e_bar = s_M / (1 - alpha)``. ``M`` given: that one
    (raises when ``alpha >= 1``); None: the smallest ``M <= M_max`` with
    ``alpha <= alpha_max``. Returns ``(e_bar, alpha, M)``.
    """
    A_K = np.atleast_2d(np.asarray(A_K, dtype=float))
    w = np.asarray(w_bar, dtype=float).ravel()
    if np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError(f"w_bar must be finite and >= 0, got {w}")
    if M is not None and M < 1:
        raise ValueError(f"M must be >= 1, got {M}")
    w_safe = np.maximum(w, 1e-12 * max(1.0, float(w.max(initial=0.0))))
    s = np.zeros_like(w)
    Aj = np.eye(len(w))
    for j in range(1, (M if M is not None else M_max) + 1):
        s += np.abs(Aj) @ w
        Aj = Aj @ A_K
        alpha = float(np.max((np.abs(Aj) @ w_safe) / w_safe))
        if M is None and alpha <= alpha_max:
            break
    if not alpha < 1.0 or (M is None and alpha > alpha_max):
        raise ValueError(f"alpha = {alpha:.3g} after M = {j} steps: A_K^M does not contract W "
                         "(check that rho(A_K) < 1)")
    return s / (1.0 - alpha), alpha, j


def tightened_bounds(problem: MPCProblem, e_bar: np.ndarray, K: np.ndarray,
                     max_share: float = 0.5) -> dict:
    """The nominal problem's boxes shrunk by the tube ``e_bar`` (6,) (module docstring).

    Returns ``x_lo, x_hi`` (of ``problem.x_idx``), ``u_lo, u_hi`` and ``capped`` (names of the
    bounds whose tightening hit ``max_share`` of the half-width).
    """
    lay = problem.layout
    dx = np.empty(len(problem.x_idx))
    for k, i in enumerate(problem.x_idx):
        if i == lay.h:
            dx[k] = e_bar[0]
        else:                       # image point coordinate: x at even offsets, y at odd
            dx[k] = e_bar[2 + (int(i) - lay.r.start) % 2]
    du = np.zeros(problem.nu)
    du[list(FORCE_INPUTS)] = np.abs(K) @ np.asarray(e_bar, dtype=float)
    capped = []
    x_half = 0.5 * (problem.x_hi - problem.x_lo)
    if np.any(dx > max_share * x_half):
        capped.append("state")
    dx = np.minimum(dx, max_share * x_half)
    u_lo, u_hi = problem.u_lo.copy(), problem.u_hi.copy()
    u_half = 0.5 * (u_hi - u_lo)
    if np.any(du > max_share * u_half):
        capped.append("input")
    du = np.minimum(du, max_share * u_half)
    return {"x_lo": problem.x_lo + dx, "x_hi": problem.x_hi - dx,
            "u_lo": u_lo + du, "u_hi": u_hi - du, "dx": dx, "du": du, "capped": capped}


class _MeasuringPID(NMPCController):
    """The image PID flying, with the NMPC's measurement path logging ``(eta, u)`` per tick:
    ``u`` is the commanded thrust along the estimated body z as ``[u_z, u_x, u_y, 0, 0, 0]``
    (what a real vehicle logs). No solve is made."""

    name = "pid-measured"

    def reset(self) -> None:
        super().reset()
        self.records: list[tuple[float, np.ndarray, np.ndarray]] = []

    def _solve(self, eta, eta_d, N):                 # measure, never plan
        self._eta_now = eta
        return None

    def update(self, obs: Observation) -> Command:
        self._eta_now = None
        cmd = super().update(obs)                    # the PID's command (no plan is made)
        if self._eta_now is not None:
            f = cmd.thrust_N * _rotation(obs.q_wb)[:, 2]
            self.records.append((float(obs.t), self._eta_now.copy(),
                                 np.array([f[2], f[0], f[1], 0.0, 0.0, 0.0])))
        return cmd


def _rotation(q_wb) -> np.ndarray:
    import mujoco

    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(q_wb, dtype=float))
    return R.reshape(3, 3)


def measured_residual_bound(problem: MPCProblem, duration_s: float = 10.0, seed: int = 1,
                            quantile: float = 0.99, trajectory: str = "lemniscate",
                            radius_m: float = 1.0, speed_mps: float = 0.5, **fly_kw) -> dict:
    """``w_bar (6,)``: the ``quantile`` of ``|C (eta[k+1] - F(T, eta[k], u[k]))|`` over a flight
    of the image PID (module docstring), in :data:`SERVO_NAMES` units. Returns ``w_bar``, the
    residuals ``w (K, 6)`` and the flight's tick count."""
    from ...sim.runner import fly

    if not 0.0 < quantile <= 1.0:
        raise ValueError(f"quantile must be in (0, 1], got {quantile!r}")
    ctrl = _MeasuringPID(model=problem.model, rate_hz=1.0 / problem.T_s)
    fly(controller=ctrl, trajectory=trajectory, radius_m=radius_m, speed_mps=speed_mps,
        duration_s=duration_s, seed=seed, **fly_kw)
    rec = ctrl.records
    C, _ = servo_coordinates(problem.layout)
    w = []
    for (t0, e0, u0), (t1, e1, _) in zip(rec[:-1], rec[1:]):
        if abs((t1 - t0) - problem.T_s) > 0.25 * problem.T_s:
            continue                                 # a gap: not one step
        w.append(C @ (e1 - np.asarray(problem.F(e0, u0)).ravel()))
    if len(w) < 10:
        raise RuntimeError(f"only {len(w)} one-step residuals measured on the PID flight")
    w = np.array(w)
    return {"w_bar": np.quantile(np.abs(w), quantile, axis=0), "w": w, "ticks": len(rec)}


class TubeMPCController(NMPCController):
    """Tube MPC [27] as a simulator controller (module docstring): the NMPC's measurement path,
    solver and fallbacks (:class:`~.controller.NMPCController`), the solve made from the nominal
    state on the tightened problem, the ancillary feedback added to its first input.

    Args:
        w_bar: measured residual bound (6,) (:func:`measured_residual_bound`); None: measure it
            now on a PID flight (``residual_kw`` for :func:`measured_residual_bound`).
        M: steps of the tube's outer bound (:func:`tube_bound`; None: the smallest with
            ``alpha <= 0.5``).
        q_scale, r_scale: scales of the LQR weights (:func:`ancillary_gain`).
        max_share: cap of each tightening, share of the bound's half-width.
        **kw: :class:`~.controller.NMPCController`'s keywords (model, solver, N, altitude_m, ...).
    """

    name = "tube-mpc"

    def __init__(self, w_bar=None, M: int | None = None, q_scale: float = 1.0, r_scale: float = 1.0,
                 max_share: float = 0.5, residual_kw: dict | None = None, **kw):
        super().__init__(**kw)
        p = self.problem
        self.K, self.A_z, self.B_z = ancillary_gain(p, self.h_des_m, q_scale, r_scale)
        self.A_K = self.A_z + self.B_z @ self.K
        if w_bar is None:
            w_bar = measured_residual_bound(p, **(residual_kw or {}))["w_bar"]
        self.w_bar = np.asarray(w_bar, dtype=float).ravel()
        if self.w_bar.shape != (6,):
            raise ValueError(f"w_bar must be (6,) in {SERVO_NAMES}, got {self.w_bar.shape}")
        self.e_bar, self.alpha, self.M = tube_bound(self.A_K, self.w_bar, M)
        self.tight = tightened_bounds(p, self.e_bar, self.K, max_share)
        self.u_lo_full, self.u_hi_full = p.u_lo.copy(), p.u_hi.copy()
        # the nominal problem is the tightened one (the RTI and IPOPT read these per solve;
        # IPOPT's NLP bounds are built on first use, after this)
        p.x_lo, p.x_hi = self.tight["x_lo"], self.tight["x_hi"]
        p.u_lo, p.u_hi = self.tight["u_lo"], self.tight["u_hi"]
        self.C, _ = servo_coordinates(p.layout)

    def reset(self) -> None:
        super().reset()
        self.eta_nom: np.ndarray | None = None
        self.counters["tube_resets"] = 0

    def _usable(self, plan) -> bool:              # the sent input lies in the full box U
        if plan is None or not plan.success or plan.U.size == 0:
            return False
        p = self.problem
        lo, hi = p.u_lo, p.u_hi
        p.u_lo, p.u_hi = self.u_lo_full, self.u_hi_full
        try:
            return super()._usable(plan)
        finally:
            p.u_lo, p.u_hi = lo, hi

    def _solve(self, eta: np.ndarray, eta_d: np.ndarray, N: int) -> Plan | None:
        if self.eta_nom is None or np.any(np.abs(self.C @ (eta - self.eta_nom)) > self.e_bar):
            self.eta_nom = eta.copy()
            self.counters["tube_resets"] += 1
        plan = super()._solve(self.eta_nom, eta_d, N)
        if plan is None or not plan.success or plan.U.size == 0 or not np.all(np.isfinite(plan.U)):
            self.eta_nom = None
            return plan
        u_nom = plan.U[0].copy()
        e = self.C @ (eta - self.eta_nom)
        u = u_nom.copy()
        u[list(FORCE_INPUTS)] += self.K @ e
        U = plan.U.copy()
        U[0] = np.clip(u, self.u_lo_full, self.u_hi_full)
        self.eta_nom = np.asarray(self.problem.F(self.eta_nom, u_nom)).ravel()
        info = dict(plan.info, u_nom=u_nom, tube_error=e)
        return Plan(plan.X, U, plan.J, plan.slack_max, plan.success, info)
