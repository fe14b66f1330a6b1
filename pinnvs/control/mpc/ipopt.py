"""The reference solver: Eqs. 20-21 solved to convergence by IPOPT, multiple shooting.

Decision variables, for a horizon of ``N`` steps: the states ``eta_1..eta_N`` (``eta_0`` is
the measured state, a parameter), the inputs ``u_0..u_{N-1}`` (bounded by the box ``U``) and
one slack per bounded state and stage (``>= 0``). Constraints: the gaps
``eta_{i+1} - F(T, eta_i, u_i) = 0`` (the model evaluated by CasADi on the same graph the
learned model's ``step`` builds) and the softened state box. IPOPT with its exact Hessian
(CasADi's second derivatives of the model), the NLP expanded to ``SX``; one NLP per horizon
length, built on first use and cached.

Usage (also what the stability checks call)::

    solver = IpoptSolver(problem)
    plan = solver.solve(eta0, eta_d)                 # cold start: hover
    plan = solver.solve(eta1, eta_d, warm=plan.shifted())  # warm start: the shifted plan

``plan.X (N+1, nx)``, ``plan.U (N, nu)``, ``plan.J`` (the optimal cost ``J*``, Eq. 20 with the
slack penalty), ``plan.success``, ``plan.info`` (IPOPT's status, iterations, wall time).
"""
from __future__ import annotations

import math
import time

import numpy as np

from .problem import MPCProblem, Plan

__all__ = ["IpoptSolver"]


class IpoptSolver:
    """IPOPT on the multiple-shooting NLP of a :class:`~.problem.MPCProblem`.

    Args:
        problem: the optimal-control problem.
        tol: IPOPT's ``tol`` (default 1e-8: "converged").
        max_iter: IPOPT's iteration limit.
        options: further IPOPT options (``{"ipopt.<name>": value}`` or plain names).
    """

    def __init__(self, problem: MPCProblem, tol: float = 1e-8, max_iter: int = 500,
                 options: dict | None = None):
        self.problem = problem
        self.tol, self.max_iter = float(tol), int(max_iter)
        self.options = dict(options or {})
        self._nlps: dict[int, tuple] = {}

    # --- the NLP, per horizon ------------------------------------------------------------
    def _nlp(self, N: int):
        if N in self._nlps:
            return self._nlps[N]
        import casadi as ca

        p = self.problem
        nx, nu, nb = p.nx, p.nu, len(p.x_idx)
        X = ca.MX.sym("X", nx, N)        # eta_1 .. eta_N
        U = ca.MX.sym("U", nu, N)        # u_0 .. u_{N-1}
        S = ca.MX.sym("S", nb, N)        # slacks of eta_1 .. eta_N
        eta0 = ca.MX.sym("eta0", nx)
        eta_d = ca.MX.sym("eta_d", nx)
        wx, wu = p.weights(N)
        Fm = p.F.map(N)
        Xprev = ca.horzcat(eta0, X[:, :N - 1])
        gaps = X - Fm(Xprev, U)
        Q, R = ca.DM(p.Q), ca.DM(p.R)
        ex = X - ca.repmat(eta_d, 1, N)
        eu = U - ca.repmat(ca.DM(p.u_hover), 1, N)
        J = (ca.sum2(ca.DM(wx).T * ca.sum1(ex * ex * ca.repmat(Q, 1, N)))
             + ca.sum2(ca.DM(wu).T * ca.sum1(eu * eu * ca.repmat(R, 1, N)))
             + ca.sum2(ca.sum1(S * S * ca.repmat(ca.DM(p.rho_x), 1, N))))
        Xb = X[list(map(int, p.x_idx)), :]
        g = ca.vertcat(ca.vec(gaps), ca.vec(Xb - S), ca.vec(Xb + S))
        w = ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(S))
        opts = {"expand": True, "print_time": False, "ipopt.print_level": 0,
                "ipopt.sb": "yes", "ipopt.tol": self.tol, "ipopt.max_iter": self.max_iter,
                "ipopt.hessian_approximation": "exact", "ipopt.bound_relax_factor": 0.0}
        for k, v in self.options.items():
            opts[k if "." in k or k in ("expand", "print_time") else f"ipopt.{k}"] = v
        solver = ca.nlpsol(f"mpc_ipopt_N{N}", "ipopt",
                           {"x": w, "p": ca.vertcat(eta0, eta_d), "f": J, "g": g}, opts)
        inf = np.inf
        lbg = np.concatenate([np.zeros(nx * N), np.full(nb * N, -inf), np.tile(p.x_lo, N)])
        ubg = np.concatenate([np.zeros(nx * N), np.tile(p.x_hi, N), np.full(nb * N, inf)])
        lbx = np.concatenate([np.full(nx * N, -inf), np.tile(p.u_lo, N), np.zeros(nb * N)])
        ubx = np.concatenate([np.full(nx * N, inf), np.tile(p.u_hi, N), np.full(nb * N, inf)])
        self._nlps[N] = (solver, lbg, ubg, lbx, ubx)
        return self._nlps[N]

    # --- one solve -----------------------------------------------------------------------
    def solve(self, eta0, eta_d, N: int | None = None, warm: Plan | None = None) -> Plan:
        """Solve from ``eta0`` (nx,) towards ``eta_d`` (nx,) over ``N`` steps (default the
        problem's), warm-started from ``warm`` (a plan of that horizon, e.g.
        ``previous.shifted(N)``; default: hover inputs rolled out). Returns a :class:`Plan`
        with ``X[0] = eta0``; ``success`` is IPOPT's."""
        p = self.problem
        N, eta0, eta_d, warm = solve_arguments(p, eta0, eta_d, N, warm)
        solver, lbg, ubg, lbx, ubx = self._nlp(N)
        Xw, Uw = warm.X[1:], np.clip(warm.U, p.u_lo, p.u_hi)
        Sw = p.violation(Xw)
        w0 = np.concatenate([Xw.ravel(), Uw.ravel(), Sw.ravel()])
        t0 = time.perf_counter()
        sol = solver(x0=w0, p=np.concatenate([eta0, eta_d]), lbg=lbg, ubg=ubg, lbx=lbx, ubx=ubx)
        wall = time.perf_counter() - t0
        stats = solver.stats()
        w = np.asarray(sol["x"]).ravel()
        nx, nu = p.nx, p.nu
        X = np.vstack([eta0, w[:nx * N].reshape(N, nx)])
        U = w[nx * N:nx * N + nu * N].reshape(N, nu)
        J = float(sol["f"])
        ok = bool(stats.get("success", False)) and np.all(np.isfinite(w)) and math.isfinite(J)
        return Plan(X, U, J, p.slack(X), ok,
                    {"status": stats.get("return_status"), "iters": stats.get("iter_count"),
                     "wall_s": wall, "solver": "ipopt"})


def solve_arguments(p: MPCProblem, eta0, eta_d, N: int | None, warm: Plan | None):
    """The arguments of a solve checked and completed, for both solvers: the horizon (the
    problem's by default), ``eta0`` and ``eta_d`` as ``(nx,)`` arrays, and a warm start of that
    horizon (hover inputs rolled out by default, else ``warm`` resized)."""
    N = p.N if N is None else int(N)
    eta0 = np.asarray(eta0, dtype=float).ravel()
    eta_d = np.asarray(eta_d, dtype=float).ravel()
    if eta0.shape != (p.nx,) or eta_d.shape != (p.nx,):
        raise ValueError(f"eta0 and eta_d must be ({p.nx},), got {eta0.shape}, {eta_d.shape}")
    if warm is None:
        warm = p.hover_plan(eta0, N)
    elif warm.N != N:
        warm = _resized(warm, N)
    return N, eta0, eta_d, warm


def _resized(plan: Plan, N: int) -> Plan:
    """``plan`` cut or extended to ``N`` stages without shifting (repeat the last)."""
    X, U = plan.X, plan.U
    if N <= plan.N:
        return Plan(X[:N + 1].copy(), U[:N].copy(), math.nan)
    k = N - plan.N
    return Plan(np.vstack([X, np.repeat(X[-1:], k, axis=0)]),
                np.vstack([U, np.repeat(U[-1:], k, axis=0)]), math.nan)
