"""Numerical checks of the adaptive-horizon NMPC's stability (Section IV-C).

The paper states a theorem (the monotonically weighted NMPC of Eq. 21 with the horizon rule of
Eq. 23 drives the state to the origin) and leaves its proof to a supplement that is not
available. The book's stability chapter writes the proof; this module checks each of its steps
on closed loops in which the "plant" *is* the prediction model
(:class:`~pinnvs.learn.base.NominalADVSModel`), so that the proof's assumptions are the ones
the loop meets, with the problem of :mod:`.problem` solved to convergence by IPOPT
(:class:`~.ipopt.IpoptSolver`).

For a plan ``(X, U)`` of horizon ``N`` at ``x`` the stage terms are
``q_i = |X_i - eta_d|_Q^2``, ``r_i = |U_{i-1} - u_hover|_R^2`` and the slack penalty ``s_i``
(``i = 1..N``), and ``J = sum_i w_x(i) q_i + w_u(i) r_i + s_i`` (Eq. 20, :func:`stage_terms`).
The Lyapunov candidate along a loop is ``W_k = V_{N_k}(x_k)``, the optimal cost at the horizon
in use. The proof bounds ``W_{k+1}`` by the cost of a *candidate* plan at ``x_{k+1}`` built from
the optimal plan at ``x_k`` (:func:`candidate_cost`), one per case of Eq. 23:

* unchanged ``N``: the shifted plan plus one *tail* step (the best single step from ``X_N``,
  ``tau = V_1(X_N)``); ``W_{k+1} <= W_k - D_N + tau`` with the monotone weights' decrease
  ``D_N = sum_j (w(j) - w(j-1)) * terms_j`` (Lemma 1 of the chapter);
* ``N -> N - 1``: the shifted plan alone, weighted for ``N - 1``: ``W_{k+1} <= W_k - w(1) terms_1``
  with no condition at all, because ``(i/(N-1))^m <= ((i+1)/N)^m`` (Lemma 2);
* ``N -> N + 1``: the shifted plan plus two tail steps (Lemma 3).

:func:`closed_loop` runs a loop and records per step the case, ``W``, the candidate's bound,
``D``, the tails, the contraction factor (Eq. 22) and the relaxed dynamic-programming
``alpha_k = (W_k - W_{k+1}) / l_k`` with the applied stage cost ``l_k = l(x_{k+1}, u_k)``
(weights 1). :func:`case_table`, :func:`alpha_by_horizon`, :func:`kappa_bounds` and
:func:`sample_region` summarise loops for the chapter.

The step used here (``T_s = 0.1 s``) is coarser than the controller's 20 ms so that hundreds
of converged solves fit in minutes; nothing in the proof depends on the step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ...augmented import StateLayout, flow_map, r_cam_uav
from ...params import CAMERA, EXPERIMENT, TABLE_I
from ...learn.base import DiscreteModel
from ...symbolic import NUMPY
from .horizon import AdaptiveHorizon, contraction_factor
from .ipopt import IpoptSolver
from .problem import MPCProblem, Plan, desired_state

__all__ = ["CASES", "stability_problem", "static_target", "initial_state", "stage_terms",
           "weighted_cost", "candidate_cost", "monotone_decrease", "ClosedLoop", "closed_loop",
           "case_table", "alpha_by_horizon", "kappa_bounds", "RegionSample", "sample_region",
           "circle_agv_disturbance", "min_weight_decrease", "fixed_horizon_loops", "CONVERGED_Q", "W_FLOOR",
           "ConvergedSQP", "SubSteps"]

#: the three cases of the proof, by the horizon change from step k to k+1
CASES = ("decreasing", "unchanged", "increasing")

#: a loop has converged when its final |x_K - eta_d|_Q^2 is below this
CONVERGED_Q = 1e-3

#: steps with W below this are at the solver's noise floor and are not judged
W_FLOOR = 1e-7


def stability_problem(model=None, T_s: float = 0.1, N: int = 10, weighting: str = "state",
                      **kw) -> MPCProblem:
    """The NMPC problem of :mod:`.problem` on the nominal model, at the checks' step.

    Args:
        model: default :class:`~pinnvs.learn.base.NominalADVSModel` ``("paper")`` with a
            50 /s RK4 rate (5 sub-steps at 0.1 s).
        T_s: step [s]; N: the default horizon [steps] (1 s); weighting: Eq. 20's variant.
        kw: further :class:`~.problem.MPCProblem` arguments.
    """
    from ...learn.base import NominalADVSModel

    if model is None:
        model = NominalADVSModel("paper", rk4_steps_per_s=50.0)
    return MPCProblem(model, T_s=T_s, N=N, weighting=weighting, **kw)


def static_target(problem: MPCProblem, eta0: np.ndarray, h_des_m: float) -> np.ndarray:
    """The fixed desired state of a loop on the restricted model (a static target).

    In the paper's model (Eq. 10: ``nu_z = 0``) the image only translates: the marker's size and
    shape in the image never change, so the desired image is the current shape *unscaled*,
    centred, at height ``h_des_m`` [m] (:func:`~.problem.desired_state` with scale 1).
    """
    lay = problem.layout
    eta0 = np.asarray(eta0, dtype=float)
    d = desired_state(eta0, lay, h_des_m=float(eta0[lay.h]))   # scale h / h_des = 1
    d[lay.h] = h_des_m
    return d


def initial_state(layout: StateLayout, offset_px, h_m: float, v_world_mps=(0.0, 0.0, 0.0),
                  h_des_m: float = EXPERIMENT.altitude_m, f_px: float = CAMERA.f_px,
                  marker_size_m: float = CAMERA.marker_size_m) -> np.ndarray:
    """An initial ADVS state ``(4n+8,)`` for the restricted model (level, yaw 0).

    The marker's image at the desired height ``h_des_m`` (a square of side
    ``f s / h_des`` [px]) moved by ``offset_px = (du, dv)`` [px]; height ``h_m`` [m]; the
    vehicle's velocity ``v_world_mps`` [m/s] gives ``h_dot = v_z`` and every point's pixel
    rate ``r_dot = -(f / h) R_cam^UAV v_xy`` (Eq. 10). Attitude and its rates zero.
    """
    n = layout.n_points
    if n != 4:
        raise ValueError(f"initial_state draws the marker's 4 corners; the layout has n = {n}")
    half = 0.5 * f_px * marker_size_m / h_des_m
    corners = np.array([[-half, half], [half, half], [half, -half], [-half, -half]])
    du, dv = (float(x) for x in offset_px)
    v = np.asarray(v_world_mps, dtype=float)
    R = np.asarray(r_cam_uav(NUMPY, 0.0), dtype=float)
    rdot = -(f_px / h_m) * (R @ v[:2])
    eta = np.zeros(layout.size)
    eta[layout.h], eta[layout.h_dot] = h_m, v[2]
    eta[layout.r] = (corners + [du, dv]).ravel()
    eta[layout.r_dot] = np.tile(rdot, n)
    return eta


# --- the cost's pieces ------------------------------------------------------------------------
def stage_terms(problem: MPCProblem, X: np.ndarray, U: np.ndarray, eta_d: np.ndarray):
    """Unweighted stage terms of a plan: ``(q, r, s)``, each ``(N,)`` for ``i = 1..N``.

    ``q_i = |X_i - eta_d|_Q^2``, ``r_i = |U_{i-1} - u_hover|_R^2``, ``s_i`` the slack penalty
    of ``X_i`` (dimensionless, Bryson-scaled).
    """
    X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
    ex = X[1:] - eta_d
    eu = U - problem.u_hover
    v = problem.violation(X[1:])
    return (ex * ex @ problem.Q, eu * eu @ problem.R, v * v @ problem.rho_x)


def weighted_cost(problem: MPCProblem, terms, N: int | None = None) -> float:
    """Eq. 20 (plus slack) of stage terms ``(q, r, s)`` under the weights of horizon ``N``
    (default: as many as there are terms)."""
    q, r, s = terms
    wx, wu = problem.weights(len(q) if N is None else N)
    return float(wx @ q + wu @ r + np.sum(s))


def monotone_decrease(problem: MPCProblem, terms) -> float:
    """``D_N = sum_j (w(j) - w(j-1)) * terms_j`` (``w(0) = 0``): what the shift of the
    monotone weights takes off the cost (Lemma 1)."""
    q, r, s = terms
    N = len(q)
    wx, wu = problem.weights(N)
    dwx, dwu = np.diff(np.r_[0.0, wx]), np.diff(np.r_[0.0, wu])
    ds = np.r_[1.0, np.zeros(N - 1)]
    return float(dwx @ q + dwu @ r + ds @ s)


def min_weight_decrease(N: int, m: int = 3) -> float:
    """``delta_N = 1 - ((N - 1) / N)^m``: the smallest ``(w(j) - w(j-1)) / w(j)`` of the weights
    ``(j/N)^m``; with Eq. 20's weights on both terms (``weighting="paper"``) and no soft
    bound violated, ``D_N >= delta_N V_N`` (the slack penalty has weight 1 at every stage)."""
    return 1.0 - ((N - 1) / N) ** m


def candidate_cost(problem: MPCProblem, terms, N_next: int, tails=()) -> float:
    """Cost at ``x_{k+1}`` of the candidate built from the plan at ``x_k`` (stage terms
    ``terms``, horizon ``N = len(terms[0])``) for the horizon ``N_next`` in ``{N-1, N, N+1}``.

    The candidate's stages are the plan's stages ``2..N`` (shifted), then ``N_next - N + 1``
    tail steps, whose stage terms ``(q, r, s)`` are given in ``tails`` (each a triple of
    scalars, e.g. from the one-step plan from ``X_N``); every stage is weighted with the
    weights of ``N_next``. The candidate keeps the inputs in ``U`` and the softened state
    bounds are priced, so it is feasible: ``V_{N_next}(x_{k+1})`` is at most this.
    """
    q, r, s = (np.asarray(t, dtype=float)[1:] for t in terms)
    N = len(terms[0])
    k = N_next - (N - 1)
    if k not in (0, 1, 2):
        raise ValueError(f"N_next = {N_next} must be N - 1, N or N + 1 for N = {N}")
    if len(tails) != k:
        raise ValueError(f"the candidate for N_next = {N_next} needs {k} tail step(s), "
                         f"got {len(tails)}")
    for t in tails:
        q = np.r_[q, float(np.sum(t[0]))]
        r = np.r_[r, float(np.sum(t[1]))]
        s = np.r_[s, float(np.sum(t[2]))]
    return weighted_cost(problem, (q, r, s), N_next)


# --- closed loops -----------------------------------------------------------------------------
@dataclass
class ClosedLoop:
    """One closed loop (``K`` solves) of the NMPC on the nominal plant.

    Arrays over the solves ``k = 0..K-1`` (``eta`` has ``K + 1`` rows):
        eta ``(K+1, nx)``, u ``(K, nu)``: states and applied inputs;
        N ``(K,)``: horizon of solve k; W ``(K,)``: its optimal cost ``V_{N_k}(x_k)``;
        kappa ``(K,)``: Eq. 22 between solves ``k-1`` and ``k`` (NaN at k = 0);
        branch ``(K,)``: the branch of Eq. 23 taken after solve k;
        case ``(K-1,)``: the proof's case for the step ``k -> k+1`` (:data:`CASES`);
        D ``(K,)``: the monotone decrease ``D_{N_k}(x_k)``; tau1, tau2 ``(K,)``: the tails
        (NaN where the case needs none); bound ``(K-1,)``: the candidate's cost at
        ``x_{k+1}`` (an upper bound on ``W_{k+1}``);
        ell ``(K,)``: the applied stage cost ``l(x_{k+1}, u_k)``;
        success ``(K,)``: IPOPT converged; iters ``(K,)``.
    """

    eta: np.ndarray
    u: np.ndarray
    N: np.ndarray
    W: np.ndarray
    kappa: np.ndarray
    branch: np.ndarray
    case: np.ndarray
    D: np.ndarray
    tau1: np.ndarray
    tau2: np.ndarray
    bound: np.ndarray
    ell: np.ndarray
    success: np.ndarray
    iters: np.ndarray
    eta_d: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def dW(self) -> np.ndarray:
        """``W_{k+1} - W_k`` ``(K-1,)``."""
        return np.diff(self.W)

    @property
    def alpha(self) -> np.ndarray:
        """Relaxed DP ``alpha_k = (W_k - W_{k+1}) / l(x_{k+1}, u_k)`` ``(K-1,)``."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return -self.dW / self.ell[:-1]

    @property
    def judged(self) -> np.ndarray:
        """Steps ``k -> k+1`` above the solver's noise floor (``W_k > W_FLOOR``) with both
        solves converged."""
        return (self.W[:-1] > W_FLOOR) & self.success[:-1] & self.success[1:]

    def error_norm(self) -> np.ndarray:
        """``|eta_k - eta_d|_Q^2`` over the loop ``(K+1,)``."""
        return problem_error(self.info["Q"], self.eta, self.eta_d)

    @property
    def converged(self) -> bool:
        """Every solve converged and the final state is near the target:
        ``|x_K - eta_d|_Q^2`` below :data:`CONVERGED_Q` (about 3 % of the Bryson excursions:
        0.8 px, 1.6 cm)."""
        return bool(self.error_norm()[-1] < CONVERGED_Q and self.success.all())


class SubSteps(DiscreteModel):
    """A model's flow map at step ``dt_s`` composed to a longer step: ``step(eta, u, T)``
    applies ``model.step(., u, T / n)`` ``n = ceil(T / dt_s)`` times with ``u`` held.

    For a learned model trained on steps up to ``dt_s`` (the PINN's physics set P and data set
    D have ``T <= 20 ms``) the checks' 0.1 s step is then five of its own steps, not an
    extrapolation in ``T``. Any backend (the inner model's ``step`` is); :meth:`linearize`
    chains the inner model's batched Jacobians (``A = A_n ... A_1``,
    ``B = sum_j A_n ... A_{j+1} B_j``), from its C kernel where it has one
    (:func:`~.codegen.model_kernel`: ``F`` and ``[A_j, B_j]`` of all rows in one call), and
    :meth:`step_and_linearize` gives the flow map with them.
    """

    def __init__(self, model, dt_s: float = 0.02):
        if not dt_s > 0:
            raise ValueError(f"dt_s [s] must be > 0, got {dt_s!r}")
        self.model, self.dt_s = model, float(dt_s)
        self.layout, self.n_inputs = model.layout, model.n_inputs
        self.name = f"{getattr(model, 'name', 'model')}-x{dt_s * 1e3:g}ms"

    def step(self, eta, u, T: float):
        n = self._n(T)
        for _ in range(n):
            eta = self.model.step(eta, u, T / n)
        return eta

    def linearize(self, eta, u, T: float):
        return self._linearize(eta, u, T)[1:]

    def step_and_linearize(self, eta, u, T: float):
        """``(F, A, B)`` in one pass (the flow map comes with the chained Jacobians)."""
        return self._linearize(eta, u, T)

    def _n(self, T: float) -> int:
        if not T > 0:
            raise ValueError(f"T must be > 0 s, got {T!r}")
        return max(1, int(math.ceil(T / self.dt_s - 1e-9)))

    def _linearize(self, eta, u, T):
        n = self._n(T)
        x = np.ascontiguousarray(np.atleast_2d(np.asarray(eta, dtype=float)))
        u = np.ascontiguousarray(np.atleast_2d(np.asarray(u, dtype=float)))
        nx = x.shape[1]
        A = np.broadcast_to(np.eye(nx), (len(x),) + (nx,) * 2).copy()
        B = np.zeros((len(x), nx, u.shape[1]))
        kernel = self._kernel(T / n)
        for _ in range(n):
            if kernel is not None:          # F and [A_i, B_i] of all rows in one C call
                x, J = kernel(x, u)
                Ai, Bi = J[:, :, :nx], J[:, :, nx:]
            else:
                Ai, Bi = self.model.linearize(x, u, T / n)
                x = np.asarray(self.model.step(x, u, T / n), dtype=float)
            A, B = Ai @ A, Ai @ B + Bi
        return x, A, B

    def _kernel(self, dt: float):
        """The inner model's C kernel at step ``dt`` [s] (:func:`~.codegen.model_kernel`, checked
        against the model when made), or None (a model without one, or no compiler)."""
        kernels = self.__dict__.setdefault("_kernels", {})
        if dt not in kernels:
            from .codegen import model_kernel

            kernels[dt] = model_kernel(self.model, dt)
        return kernels[dt]


class _Rollout:
    """``X (N+1, nx)`` of a problem's model under ``U (N, nu)`` from ``eta0``: the problem's
    CasADi step ``F`` accumulated over the ``N`` stages (``F.mapaccum``) in one call on NumPy
    memory; the same graph and arithmetic as :meth:`~.problem.MPCProblem.rollout`, which calls
    ``F`` once a stage (the cost of that loop dominated :class:`ConvergedSQP`)."""

    def __init__(self, problem: MPCProblem):
        self.F, self.nx = problem.F, problem.nx
        self._acc: dict[int, object] = {}

    def __call__(self, eta0, U) -> np.ndarray:
        U = np.ascontiguousarray(U, dtype=float)
        N = U.shape[0]
        f = self._acc.get(N)
        if f is None:
            f = self._acc[N] = self.F.mapaccum(N)
        X = np.empty((N + 1, self.nx))
        X[0] = np.asarray(eta0, dtype=float).ravel()
        buf, ev = f.buffer()
        buf.set_arg(0, memoryview(X[0]))
        buf.set_arg(1, memoryview(U))          # row-major (N, nu): CasADi's (nu, N)
        buf.set_res(0, memoryview(X[1:]))      # CasADi's (nx, N): row-major (N, nx)
        ev()
        return X


class ConvergedSQP:
    """The real-time iteration's Gauss-Newton SQP step (:class:`~.rti.RTISolver`) repeated to
    convergence: a converged solver with the interface of :class:`~.ipopt.IpoptSolver`
    (``solve(eta0, eta_d, N, warm) -> Plan``), for the checks where IPOPT's exact Hessian is
    too slow (the 20 ms step's five times as many solves, learned models).

    Each iteration linearises at the current plan and takes the Gauss-Newton step, halved
    until the rolled-out cost does not rise (a backtracking line search from twice the last
    step taken, at most the full step: the full step oscillates on learned models); the plan
    returned is a true rollout (:class:`_Rollout`), so ``J`` is Eq. 20 of a feasible plan.
    Stops when ``J`` changes by less than ``tol`` (relative) and the inputs by less than
    ``u_tol`` times the box's width, or after ``max_iters`` (then ``success`` False).

    ``accelerate = m > 0``: Anderson acceleration of the damped Gauss-Newton iteration
    (Walker & Ni, SIAM J. Numer. Anal. 49, 2011) over its last ``m`` steps: the inputs'
    extrapolation from the secant of the steps taken, projected on the box ``U`` and taken only
    where its rolled-out cost is below the plain step's (so the cost still falls every
    iteration, and the stopping rule is unchanged). Where the Gauss-Newton step is a poor
    model of the cost (a learned model far from an equilibrium: the damped step converges
    linearly and slowly) it converges in fewer iterations; on the nominal model, where the
    full step converges in a few, it only costs a rollout an iteration (default 0: off).
    """

    def __init__(self, problem: MPCProblem, tol: float = 1e-11, u_tol: float = 1e-7,
                 max_iters: int = 60, derivatives: str = "auto", accelerate: int = 0):
        from .rti import RTISolver

        if accelerate < 0:
            raise ValueError(f"accelerate must be >= 0 steps, got {accelerate!r}")
        self.problem = problem
        self.rti = RTISolver(problem, derivatives)
        self.rollout = _Rollout(problem)
        self.tol, self.u_tol, self.max_iters = float(tol), float(u_tol), int(max_iters)
        self.accelerate = int(accelerate)
        self._du_scale = problem.u_hi - problem.u_lo

    def _anderson(self, hist: list, U, U_plain, X_plain, J_plain, eta0, eta_d):
        """The plain step's ``(U, X, J)`` or, where it costs less, the Anderson extrapolation
        from the last ``accelerate`` steps in ``hist`` (updated here)."""
        p = self.problem
        f = (U_plain - U).ravel()                 # the damped iteration's residual
        hist.append((U.ravel().copy(), f))
        del hist[:-(self.accelerate + 1)]
        if len(hist) < 2:
            return U_plain, X_plain, J_plain
        Us = np.array([h[0] for h in hist])
        Fs = np.array([h[1] for h in hist])
        dU, dF = np.diff(Us, axis=0).T, np.diff(Fs, axis=0).T
        gamma = np.linalg.lstsq(dF, f, rcond=None)[0]
        U_aa = np.clip((U.ravel() + f - (dU + dF) @ gamma).reshape(U.shape), p.u_lo, p.u_hi)
        X_aa = self.rollout(eta0, U_aa)
        J_aa = p.cost(X_aa, U_aa, eta_d)
        if math.isfinite(J_aa) and J_aa < J_plain:
            return U_aa, X_aa, J_aa
        return U_plain, X_plain, J_plain

    def solve(self, eta0, eta_d, N: int | None = None, warm: Plan | None = None) -> Plan:
        from .ipopt import solve_arguments

        p = self.problem
        N, eta0, eta_d, warm = solve_arguments(p, eta0, eta_d, N, warm)
        U = warm.U.copy()
        X = self.rollout(eta0, U)
        J = p.cost(X, U, eta_d)
        ok, it, a = False, 0, 1.0
        hist: list = []
        try:
            for it in range(1, self.max_iters + 1):
                _, U_gn, _ = self.rti.iterate(X, U, eta_d)
                step = U_gn - U
                a = min(1.0, 2.0 * a)        # from twice the last step taken (fewer rollouts)
                while True:                  # backtracking on the cost of the rollout
                    U_new = U + a * step      # a convex combination: stays in the box U
                    X_new = self.rollout(eta0, U_new)
                    J_new = p.cost(X_new, U_new, eta_d)
                    if (math.isfinite(J_new) and J_new <= J) or a < 1e-6:
                        break
                    a *= 0.5
                if not math.isfinite(J_new) or J_new > J:
                    ok = J_new <= J * (1 + self.tol) if math.isfinite(J_new) else False
                    break
                if self.accelerate:
                    U_new, X_new, J_new = self._anderson(hist, U, U_new, X_new, J_new, eta0,
                                                         eta_d)
                dJ = abs(J - J_new)
                du = float(np.max(np.abs(U_new - U) / self._du_scale))
                X, U, J = X_new, U_new, J_new
                if dJ <= self.tol * max(1.0, abs(J)) and du <= self.u_tol:
                    ok = True
                    break
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            ok = False
        return Plan(X, U, J if ok else math.nan, p.slack(X) if ok else math.nan, ok,
                    {"iters": it, "solver": "sqp"})


def problem_error(Q, eta, eta_d):
    e = np.asarray(eta) - eta_d
    return e * e @ np.asarray(Q)


def _tail(solver: IpoptSolver, x: np.ndarray, eta_d: np.ndarray) -> Plan:
    return solver.solve(x, eta_d, N=1)


def closed_loop(problem: MPCProblem, solver: IpoptSolver, eta0, eta_d, horizon, steps: int,
                plant=None, bounds: bool = True, progress: bool = False) -> ClosedLoop:
    """Run the NMPC for ``steps`` solves from ``eta0`` towards the fixed ``eta_d``.

    Args:
        problem, solver: the problem and its converged solver.
        eta0, eta_d: initial and desired state ``(nx,)``.
        horizon: an :class:`~.horizon.AdaptiveHorizon` (reset here) or a fixed ``int`` [steps].
        steps: number of solves K.
        plant: ``plant(k, eta, u) -> eta_next``; default the model itself (the proof's plant:
            the problem's CasADi step ``F``, the graph the solvers predict with).
        bounds: compute the tails and the candidate bounds (1-2 extra one-step solves a step).
        progress: a tqdm bar.
    """
    from ...progress import tqdm

    eta = np.asarray(eta0, dtype=float).copy()
    eta_d = np.asarray(eta_d, dtype=float)
    T = problem.T_s
    if plant is None:
        def plant(k, x, u):
            return np.asarray(problem.F(x, u), dtype=float).ravel()
    adaptive = isinstance(horizon, AdaptiveHorizon)
    if adaptive:
        horizon.reset()
        N = horizon.n
    else:
        N = int(horizon)
        if N < 2:
            raise ValueError(f"a fixed horizon needs N >= 2 steps, got {N}")
    K = int(steps)
    nx, nu = problem.nx, problem.nu
    out = {k: np.full(K, np.nan) for k in ("W", "kappa", "D", "tau1", "tau2", "ell")}
    etas, us = np.empty((K + 1, nx)), np.empty((K, nu))
    Ns, iters = np.empty(K, int), np.empty(K, int)
    branch, success = np.empty(K, dtype=object), np.empty(K, bool)
    bound = np.full(max(K - 1, 0), np.nan)
    cases = np.empty(max(K - 1, 0), dtype=object)
    warm, J_prev, terms_prev = None, math.nan, None
    etas[0] = eta
    for k in tqdm(range(K), disable=not progress, desc="closed loop"):
        plan = solver.solve(eta, eta_d, N=N, warm=warm)
        Ns[k], success[k], iters[k] = N, plan.success, plan.info.get("iters", -1)
        terms = stage_terms(problem, plan.X, plan.U, eta_d)
        out["W"][k] = plan.J
        out["D"][k] = monotone_decrease(problem, terms)
        out["kappa"][k] = (contraction_factor(J_prev, plan.J)
                           if k > 0 and math.isfinite(J_prev) else math.nan)
        if adaptive:
            N_next = horizon.update(plan.J if plan.success else math.nan)
            branch[k] = horizon.history[-1].branch
        else:
            N_next, branch[k] = N, "fixed"
        u = plan.U[0]
        eta_next = plant(k, eta, u)
        us[k], etas[k + 1] = u, eta_next
        out["ell"][k] = weighted_cost(problem, stage_terms(
            problem, np.vstack([eta, eta_next]), u[None, :], eta_d))
        if k < K - 1:
            cases[k] = CASES[N_next - N + 1]
            if bounds:
                tails = []
                if N_next >= N:
                    t1 = _tail(solver, plan.X[-1], eta_d)
                    out["tau1"][k] = t1.J
                    tails.append(stage_terms(problem, t1.X, t1.U, eta_d))
                    if N_next == N + 1:
                        t2 = _tail(solver, t1.X[-1], eta_d)
                        out["tau2"][k] = t2.J
                        tails.append(stage_terms(problem, t2.X, t2.U, eta_d))
                bound[k] = candidate_cost(problem, terms, N_next, tails)
        J_prev, terms_prev = plan.J, terms
        warm = plan.shifted(N_next)
        eta, N = eta_next, N_next
    del terms_prev
    return ClosedLoop(etas, us, Ns, out["W"], out["kappa"], branch, cases, out["D"],
                      out["tau1"], out["tau2"], bound, out["ell"], success, iters, eta_d,
                      {"Q": problem.Q.copy(), "T_s": T, "weighting": problem.weighting,
                       "m": problem.m})


# --- summaries ----------------------------------------------------------------------------------
def _rel_tol(W):
    return 1e-6 * np.maximum(1.0, np.abs(W))


def case_table(loops) -> list[dict]:
    """Per case of the proof: steps judged, steps where ``W`` decreased, steps where the
    candidate's bound held (``W_{k+1} <= bound_k`` up to the solver's tolerance), the largest
    relative change ``max (W_{k+1} - W_k) / W_k`` and the smallest ``alpha_k``."""
    rows = []
    for c in CASES:
        n = dec = held = 0
        worst, amin = -np.inf, np.inf
        for L in loops:
            sel = L.judged & (L.case == c)
            if not sel.any():
                continue
            dW = L.dW[sel]
            n += int(sel.sum())
            dec += int(np.sum(dW < 0))
            b = L.bound[sel]
            ok = np.isfinite(b)
            held += int(np.sum(L.W[1:][sel][ok] <= b[ok] + _rel_tol(b[ok])))
            worst = max(worst, float(np.max(dW / L.W[:-1][sel])))
            amin = min(amin, float(np.min(L.alpha[sel])))
        rows.append({"case": c, "steps": n, "decreased": dec, "bound held": held,
                     "max dW/W": worst if n else math.nan, "min alpha": amin if n else math.nan})
    return rows


def alpha_by_horizon(loops) -> dict[int, dict]:
    """``{N: {"steps", "min", "median", "kappa_median", "theta_max"}}``: the relaxed DP
    ``alpha_k`` of the steps solved at horizon ``N`` (judged steps), the median contraction
    factor there and the largest tail ratio ``theta = tau1 / D`` (unchanged steps)."""
    acc: dict[int, dict[str, list]] = {}
    for L in loops:
        sel = L.judged
        for k in np.flatnonzero(sel):
            d = acc.setdefault(int(L.N[k]), {"alpha": [], "kappa": [], "theta": []})
            d["alpha"].append(L.alpha[k])
            if np.isfinite(L.kappa[k + 1]) and L.N[k + 1] == L.N[k]:
                d["kappa"].append(L.kappa[k + 1])
            if np.isfinite(L.tau1[k]) and L.case[k] == "unchanged":
                d["theta"].append(L.tau1[k] / L.D[k])
    return {N: {"steps": len(d["alpha"]), "min": float(np.min(d["alpha"])),
                "median": float(np.median(d["alpha"])),
                "kappa_median": float(np.median(d["kappa"])) if d["kappa"] else math.nan,
                "theta_max": float(np.max(d["theta"])) if d["theta"] else math.nan}
            for N, d in sorted(acc.items())}


def kappa_bounds(fixed_loops: dict[int, list], quantile: float = 0.1) -> dict:
    """Choose ``(kappa_min, kappa_max)`` from fixed-horizon closed loops: the paper's
    "determined heuristically by simulating the model alongside the NMPC", as a procedure.

    Args:
        fixed_loops: ``{N: [ClosedLoop, ...]}`` run at fixed horizons ``N`` from the same
            initial conditions.
        quantile: the tails of the contraction factors cut off on each side.

    Returns:
        ``{"N_safe", "kappa_min", "kappa_max", "per_N"}``. ``N_safe`` is the shortest horizon
        from which on (every longer horizon of the grid included) every loop converged with
        ``W`` falling at every judged step. ``kappa_min`` and ``kappa_max`` are the
        ``quantile`` and ``1 - quantile`` quantiles of ``kappa_f`` over the judged steps of the
        loops at ``N >= N_safe``: a contraction slower than the safe horizons show asks for a
        longer horizon, a faster one has horizon to spare. ``per_N[N]`` holds ``loops``,
        ``converged``, ``monotone`` and the ``kappa_f`` quantiles at that horizon.
    """
    if not 0 < quantile < 0.5:
        raise ValueError(f"quantile must be in (0, 0.5), got {quantile}")

    def kappas(loops):
        ks = [L.kappa[1:][L.judged] for L in loops]
        ks = np.concatenate(ks) if ks else np.array([])
        return ks[np.isfinite(ks)]

    per_N, safe = {}, []
    for N in sorted(fixed_loops):
        loops = fixed_loops[N]
        conv = sum(L.converged for L in loops)
        mono = all(np.all(L.dW[L.judged] < 0) for L in loops)
        ks = kappas(loops)
        per_N[N] = {"loops": len(loops), "converged": conv, "monotone": mono,
                    "kappa_lo": float(np.quantile(ks, quantile)) if ks.size else math.nan,
                    "kappa_median": float(np.median(ks)) if ks.size else math.nan,
                    "kappa_hi": float(np.quantile(ks, 1 - quantile)) if ks.size else math.nan}
        if loops and conv == len(loops) and mono:
            safe.append(N)
    grid = sorted(per_N)
    ok = [N for N in safe if all(M in safe for M in grid if M >= N)]
    if not ok:
        raise ValueError(f"no horizon of the grid {grid} gave converging loops with a "
                         "falling value at every longer horizon: extend the grid or the loops")
    N_safe = min(ok)
    ks = kappas([L for N in grid if N >= N_safe for L in fixed_loops[N]])
    return {"N_safe": N_safe, "kappa_min": float(np.quantile(ks, quantile)),
            "kappa_max": float(np.quantile(ks, 1 - quantile)), "per_N": per_N}


@dataclass
class RegionSample:
    """Sampled initial conditions and whether the loop converged.

    Arrays ``(S,)``: offset_px ``(S, 2)`` [px], h_m [m], v_mps ``(S, 3)`` [m/s],
    converged (bool, :attr:`ClosedLoop.converged`), monotone (``W`` fell at every judged
    step), final_error (``|x_K - eta_d|_Q^2``) and N_range ``(S, 2)`` (shortest and longest
    horizon used); loops: the :class:`ClosedLoop` records when kept.
    """

    offset_px: np.ndarray
    h_m: np.ndarray
    v_mps: np.ndarray
    converged: np.ndarray
    monotone: np.ndarray
    final_error: np.ndarray
    N_range: np.ndarray
    loops: list = field(default_factory=list, repr=False)


def sample_region(problem: MPCProblem, solver: IpoptSolver, n: int, horizon_factory,
                  steps: int, seed: int = 0, offset_max_px=(140.0, 100.0),
                  h_range_m=(2.0, 8.0), v_max_mps: float = 1.5, vz_max_mps: float = 0.5,
                  h_des_m: float = EXPERIMENT.altitude_m, keep_loops: bool = False,
                  bounds: bool = False, progress: bool = False) -> RegionSample:
    """Closed loops from ``n`` seeded random initial conditions (uniform): marker offset in the
    image ``|du| <= offset_max_px[0]``, ``|dv| <= offset_max_px[1]`` [px], height in
    ``h_range_m`` [m], horizontal speed up to ``v_max_mps`` in a random direction and a climb
    rate up to ``vz_max_mps`` [m/s]. ``horizon_factory()`` gives the horizon of each loop
    (an :class:`AdaptiveHorizon` or an int); ``bounds`` as in :func:`closed_loop`; the same
    ``seed`` draws the same initial conditions."""
    from ...progress import tqdm

    rng = np.random.default_rng(seed)
    lay = problem.layout
    off = rng.uniform(-1, 1, (n, 2)) * np.asarray(offset_max_px)
    hs = rng.uniform(*h_range_m, n)
    sp = v_max_mps * np.sqrt(rng.uniform(0, 1, n))
    th = rng.uniform(0, 2 * np.pi, n)
    vs = np.c_[sp * np.cos(th), sp * np.sin(th), rng.uniform(-1, 1, n) * vz_max_mps]
    conv, mono, err = np.zeros(n, bool), np.zeros(n, bool), np.full(n, np.nan)
    Nr, loops = np.zeros((n, 2), int), []
    for i in tqdm(range(n), disable=not progress, desc="region"):
        eta0 = initial_state(lay, off[i], hs[i], vs[i], h_des_m=h_des_m)
        eta_d = static_target(problem, eta0, h_des_m)
        L = closed_loop(problem, solver, eta0, eta_d, horizon_factory(), steps, bounds=bounds)
        conv[i], err[i] = L.converged, L.error_norm()[-1]
        mono[i] = bool(np.all(L.dW[L.judged] < 0))
        Nr[i] = L.N.min(), L.N.max()
        if keep_loops:
            loops.append(L)
    return RegionSample(off, hs, vs, conv, mono, err, Nr, loops)


def fixed_horizon_loops(problem: MPCProblem, solver: IpoptSolver, horizons, n: int,
                        steps: int, seed: int = 0, progress: bool = False, **kw) -> dict:
    """``{N: [ClosedLoop] * n}``: loops at each fixed horizon ``N`` [steps] from the same ``n``
    seeded initial conditions (:func:`sample_region`'s draws; ``kw`` go to it)."""
    from ...progress import tqdm

    return {int(N): sample_region(problem, solver, n, lambda N=N: int(N), steps, seed=seed,
                                  keep_loops=True, **kw).loops
            for N in tqdm(list(horizons), disable=not progress, desc="fixed horizons")}


def circle_agv_disturbance(T_s: float, radius_m: float = EXPERIMENT.lemniscate_radius_m,
                           speed_mps: float = EXPERIMENT.agv_speed_mps, problem=None):
    """A plant in which the target moves on a circle (radius [m], speed [m/s]).

    In the target's frame the vehicle's relative acceleration is its own minus the target's,
    so the target's motion enters the nominal model exactly as Eq. 4's additive disturbance
    ``D_o = -a_AGV(t)`` (held over each step): a persistent disturbance, not in the prediction
    model. Returns ``plant(k, eta, u) -> eta_next`` for :func:`closed_loop`.
    """
    w = speed_mps / radius_m
    a = speed_mps * w
    model = problem.model

    def plant(k, eta, u):
        t = (k + 0.5) * T_s
        d = np.array([a * np.cos(w * t), a * np.sin(w * t), 0.0, 0.0, 0.0, 0.0])  # -a_AGV
        return np.asarray(flow_map(T_s, eta, u, model=model.model, steps=model.rk4_steps(T_s),
                                   n_points=model.layout.n_points, params=model.params,
                                   f_px=model.f_px, disturbance=d), dtype=float)
    return plant
