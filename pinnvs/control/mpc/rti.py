"""The real-time path: a real-time iteration (RTI) of the multiple-shooting problem.

Per control step, one Gauss-Newton SQP step (Diehl's real-time iteration) from the shifted
previous plan:

1. **linearise** at the warm plan ``(X_bar, U_bar)`` with ``X_bar[0] = eta[k]`` (the new state
   enters the linearisation directly): ``F`` and ``[A_i, B_i] = dF/d(eta, u)`` for all stages
   in one compiled call (:class:`~.codegen.StageDerivatives`), and the gaps
   ``d_i = F(X_bar_i, U_bar_i) - X_bar_{i+1}`` (multiple shooting: the plan need not be a
   rollout);
2. **condense** (:func:`condense`; its backward pass compiled from ``condense.c`` when a C
   compiler is there, else NumPy) the linearised dynamics
   ``dX_{i+1} = A_i dX_i + B_i dU_i + d_i``, ``dX_0 = 0``, into a dense QP in the input steps
   only, ``min 1/2 dU' H dU + h' dU`` with the Gauss-Newton Hessian of Eq. 20 (and of the
   slack penalty: the squared violation of the soft state box, whose active set is the one of
   the linearised prediction). The Hessian comes from a backward Riccati-like recursion
   ``M_i = W_i + A_i' M_{i+1} A_i`` and the forward sensitivities, ``O(N^2 nx nu^2)``, not
   from the ``(N nx) x (N nu)`` product;
3. **solve** the box-constrained QP (``U_bar + dU`` in ``U``) by a projected Newton method
   (:func:`box_qp`; Cholesky of the free block, exact for a convex box QP, typically 1-3
   factorisations);
4. **update** ``U = U_bar + dU``, ``X = X_bar + dX`` (the linearised prediction, as the RTI
   does), and keep the plan, shifted, for the next step.

Usage::

    rti = RTISolver(problem)                   # compiles the model's derivatives once (cached)
    plan = rti.step(eta, eta_d)                # one RTI from the shifted previous plan
    plan = rti.solve(eta, eta_d, warm=p, iters=20)  # SQP iterations from a given plan

``plan.J`` is Eq. 20 (+ slack penalty) at the new iterate, ``plan.success`` False when the
model or the QP gave a non-finite number (the controller's fallback takes over).
"""
from __future__ import annotations

import ctypes
import math
import time
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.linalg import lapack

from .codegen import StageDerivatives
from .problem import MPCProblem, Plan

__all__ = ["RTISolver", "condense", "forward_sensitivities", "box_qp"]


def forward_sensitivities(A: np.ndarray, B: np.ndarray, d: np.ndarray, P_out=None
                          ) -> tuple[np.ndarray, np.ndarray]:
    """The affine prediction ``dX_i = c_i + P_i dU`` of ``dx_{i+1} = A_i dx_i + B_i du_i + d_i``,
    ``dx_0 = 0``: ``c (N+1, nx)``, ``P (N+1, nx, N nu)`` (row ``i`` depends on ``dU_0..dU_{i-1}``
    only). Args: ``A (N, nx, nx)``, ``B (N, nx, nu)``, ``d (N, nx)``; ``P_out``: a zeroed
    ``(N+1, nx, N nu)`` buffer to fill (the blocks above the diagonal are never written, so a
    buffer reused for the same shape stays valid without zeroing it again)."""
    N, nx, nu = B.shape
    c = np.zeros((N + 1, nx))
    P = np.zeros((N + 1, nx, N * nu)) if P_out is None else P_out
    for i in range(N):
        c[i + 1] = A[i] @ c[i] + d[i]
        if i:
            np.matmul(A[i], P[i, :, :nu * i], out=P[i + 1, :, :nu * i])
        P[i + 1, :, nu * i:nu * (i + 1)] = B[i]
    return c, P


@lru_cache(maxsize=1)
def _c_condense():
    """The compiled backward pass (``condense.c`` beside this file), or None."""
    from .codegen import _compile

    path = Path(__file__).with_name("condense.c")
    if not path.exists():          # an install without the C source: NumPy does it
        return None
    src = path.read_text()
    lib = _compile(src, "pinnvs_condense", (("-O3", "-march=native"), ("-O2",)))
    if lib is None:
        return None
    f = ctypes.CDLL(str(lib)).pinnvs_condense_bwd
    f.restype = None
    f.argtypes = [ctypes.c_int] * 3 + [ctypes.c_void_p] * 10
    return f


def condense(A: np.ndarray, B: np.ndarray, d: np.ndarray, Wx: np.ndarray, qx: np.ndarray,
             Wu: np.ndarray, qu: np.ndarray, sens=None, impl: str = "auto"):
    """The condensed Gauss-Newton QP of a linear time-varying horizon.

    Dynamics ``dx_{i+1} = A_i dx_i + B_i du_i + d_i``, ``dx_0 = 0`` (``i = 0..N-1``); cost
    ``sum_{i=1}^{N} 1/2 dx_i' diag(Wx_{i-1}) dx_i + qx_{i-1}' dx_i
    + sum_{i=0}^{N-1} 1/2 du_i' diag(Wu_i) du_i + qu_i' du_i``.

    Args:
        A (N, nx, nx), B (N, nx, nu), d (N, nx); Wx, qx (N, nx); Wu, qu (N, nu);
        sens: ``(c, P)`` of :func:`forward_sensitivities` if already computed.
    Returns:
        ``H (N nu, N nu)``, ``h (N nu,)`` of ``1/2 dU' H dU + h' dU`` (plus a constant), and
        ``(c, P)`` of :func:`forward_sensitivities`.

    ``impl``: ``"numpy"`` (below), ``"c"`` (the same recursion compiled from ``condense.c``,
    no Python between the stages) or ``"auto"`` (C when a compiler built it).

    The Hessian without the ``(N nx) x (N nu)`` product: with ``M_N = W_N``,
    ``M_i = W_i + A_i' M_{i+1} A_i`` and ``lambda_i = q_i + A_i' lambda_{i+1}``,
    ``H_jj = B_j' M_{j+1} B_j + Wu_j``, ``H_ij = (P_{j+1})_i' M_{j+1} B_j`` (``i < j``),
    ``h_j = B_j' lambda_{j+1} + qu_j``.
    """
    N, nx, nu = B.shape
    c, P = forward_sensitivities(A, B, d) if sens is None else sens
    # the constant-term gradient of the state cost at dX = c: qx + Wx c
    qxc = qx + Wx * c[1:]
    if impl not in ("auto", "numpy", "c"):
        raise ValueError(f"impl must be 'auto', 'numpy' or 'c', got {impl!r}")
    f = _c_condense() if impl in ("auto", "c") and nu <= 64 else None
    if impl == "c" and f is None:
        raise RuntimeError("the C condensing could not be built (no compiler?)")
    if f is not None:
        arrs = [np.ascontiguousarray(a, dtype=float) for a in (A, B, P, Wx, qxc, Wu, qu)]
        H = np.empty((N * nu, N * nu))
        h = np.empty(N * nu)
        work = np.empty(3 * nx * nx + nx * nu + 2 * nx)
        f(N, nx, nu, *(a.ctypes.data for a in arrs), H.ctypes.data, h.ctypes.data,
          work.ctypes.data)
        return H, h, c, P
    H = np.empty((N * nu, N * nu))
    h = np.empty(N * nu)
    M = np.diag(Wx[N - 1])
    lam = qxc[N - 1].copy()
    dg = np.diag_indices(nx)
    for j in range(N - 1, -1, -1):
        # M = M_{j+1}, lam = lambda_{j+1}
        Bj = B[j]
        MB = M @ Bj
        sl = slice(nu * j, nu * (j + 1))
        Hjj = Bj.T @ MB
        Hjj[np.diag_indices(nu)] += Wu[j]
        H[sl, sl] = Hjj
        h[sl] = Bj.T @ lam + qu[j]
        if j:
            Hc = P[j + 1, :, :nu * j].T @ MB
            H[:nu * j, sl] = Hc
            H[sl, :nu * j] = Hc.T
            Aj = A[j]
            M = Aj.T @ (M @ Aj)
            M[dg] += Wx[j - 1]
            lam = qxc[j - 1] + Aj.T @ lam
    return H, h, c, P


def _chol_solve(H: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``H^-1 b`` by LAPACK's Cholesky (``dpotrf``/``dpotrs``: no wrapper overhead)."""
    L, info = lapack.dpotrf(H, lower=1, clean=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"the condensed Hessian is not positive definite "
                                    f"(dpotrf info {info})")
    x, info = lapack.dpotrs(L, b, lower=1)
    return x


def box_qp(H: np.ndarray, h: np.ndarray, lb: np.ndarray, ub: np.ndarray,
           tol: float = 1e-9, max_iter: int = 50) -> tuple[np.ndarray, int]:
    """``argmin 1/2 x' H x + h' x`` subject to ``lb <= x <= ub`` (``H`` positive definite).

    Projected Newton: the unconstrained minimiser if it is inside the box; else, from its
    projection, repeated Newton steps on the free variables (those not on a bound with the
    gradient pushing outwards) followed by projection and an Armijo backtrack, until the
    projected gradient vanishes (the KKT conditions of the box QP, to ``tol`` relative).

    Returns ``(x, factorisations)``.
    """
    x = _chol_solve(H, -h)
    if np.all(x >= lb) and np.all(x <= ub):
        return x, 1
    x = np.minimum(np.maximum(x, lb), ub)
    scale = max(1.0, float(np.abs(h).max()))
    nfac = 1
    for _ in range(max_iter):
        g = H @ x + h
        at_lo, at_hi = x <= lb, x >= ub
        active = (at_lo & (g > 0)) | (at_hi & (g < 0))
        free = ~active
        if not np.any(free):
            break
        gf = g[free]
        if float(np.abs(gf).max()) <= tol * scale:
            break
        Hff = H[np.ix_(free, free)]
        dx = np.zeros_like(x)
        dx[free] = _chol_solve(Hff, -gf)
        nfac += 1
        f0 = 0.5 * x @ (H @ x) + h @ x
        alpha = 1.0
        for _ls in range(30):
            xn = np.minimum(np.maximum(x + alpha * dx, lb), ub)
            if 0.5 * xn @ (H @ xn) + h @ xn <= f0 + 1e-4 * g @ (xn - x):
                break
            alpha *= 0.5
        if np.array_equal(xn, x):
            break
        x = xn
    return x, nfac


class RTISolver:
    """Real-time iteration on a :class:`~.problem.MPCProblem` (see the module docstring).

    Args:
        problem: the optimal-control problem.
        derivatives: :class:`~.codegen.StageDerivatives` backend, ``"auto"`` (compiled C when
            a compiler is there), ``"compiled"`` or ``"casadi"``.
        regularisation: added to the condensed Hessian's diagonal (relative to its largest
            entry) to keep it positive definite on flat directions.
    """

    def __init__(self, problem: MPCProblem, derivatives: str = "auto",
                 regularisation: float = 1e-10):
        self.problem = problem
        self.derivs = StageDerivatives(problem.model, problem.T_s, derivatives)
        self.regularisation = float(regularisation)
        self.reset()

    def reset(self) -> None:
        """Forget the stored plan (the next :meth:`step` starts from hover)."""
        self.plan: Plan | None = None

    def _P_buffer(self, N: int) -> np.ndarray:
        bufs = self.__dict__.setdefault("_P_bufs", {})
        if N not in bufs:
            bufs[N] = np.zeros((N + 1, self.problem.nx, N * self.problem.nu))
        return bufs[N]

    # --- one Gauss-Newton SQP step ---------------------------------------------------------
    def iterate(self, X_bar: np.ndarray, U_bar: np.ndarray, eta_d: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, dict]:
        """One Gauss-Newton step from ``(X_bar (N+1, nx), U_bar (N, nu))`` with ``X_bar[0]``
        the measured state; returns the new ``(X, U)`` and facts (QP factorisations)."""
        p = self.problem
        N = U_bar.shape[0]
        Fx, J = self.derivs(X_bar[:N], U_bar)
        nx = p.nx
        A, B = J[:, :, :nx], J[:, :, nx:]
        d = Fx - X_bar[1:]
        wx, wu = p.weights(N)
        Wx = wx[:, None] * p.Q[None, :]
        qx = Wx * (X_bar[1:] - eta_d)
        Wu = wu[:, None] * p.R[None, :]
        qu = Wu * (U_bar - p.u_hover)
        # the soft state box: the squared violation at the linearised prediction X_bar + c
        # (computed after condensing; the Hessian term needs the active set first)
        sens = forward_sensitivities(A, B, d, self._P_buffer(N))
        c = sens[0]
        Xhat = X_bar[1:] + c[1:]
        Xb = Xhat[:, p.x_idx]
        over, under = Xb > p.x_hi, Xb < p.x_lo
        if np.any(over) or np.any(under):
            act = (over | under) * p.rho_x
            bound = np.where(over, p.x_hi, p.x_lo)
            Wx = Wx.copy()
            Wx[:, p.x_idx] += act
            qx = qx.copy()
            qx[:, p.x_idx] += act * (X_bar[1:, p.x_idx] - bound)
        H, h, c, P = condense(A, B, d, Wx, qx, Wu, qu, sens)
        if self.regularisation:
            H[np.diag_indices_from(H)] += self.regularisation * float(np.abs(H).max())
        lb = (p.u_lo[None, :] - U_bar).ravel()
        ub = (p.u_hi[None, :] - U_bar).ravel()
        dU, nfac = box_qp(H, h, lb, ub)
        U = U_bar + dU.reshape(N, p.nu)
        U = np.minimum(np.maximum(U, p.u_lo), p.u_hi)   # round-off only
        X = X_bar.copy()
        X[1:] += c[1:] + P[1:] @ dU
        return X, U, {"qp_factorisations": nfac}

    def solve(self, eta0, eta_d, N: int | None = None, warm: Plan | None = None,
              iters: int = 1) -> Plan:
        """``iters`` Gauss-Newton steps from ``warm`` (default: hover rolled out) with
        ``X[0] = eta0``. Does not touch the stored plan of :meth:`step`."""
        from .ipopt import solve_arguments
        p = self.problem
        N, eta0, eta_d, warm = solve_arguments(p, eta0, eta_d, N, warm)
        t0 = time.perf_counter()
        X, U = warm.X.copy(), warm.U.copy()
        X[0] = eta0
        info: dict = {}
        try:
            for _ in range(int(iters)):
                X, U, info = self.iterate(X, U, eta_d)
            ok = bool(np.all(np.isfinite(X)) and np.all(np.isfinite(U)))
        except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
            ok, info = False, {"error": f"{type(exc).__name__}: {exc}"}
        wall = time.perf_counter() - t0
        J = p.cost(X, U, eta_d) if ok else math.nan
        if not math.isfinite(J):
            ok = False
        info.update({"wall_s": wall, "solver": "rti", "iters": int(iters)})
        return Plan(X, U, J, p.slack(X) if ok else math.nan, ok, info)

    def step(self, eta0, eta_d, N: int | None = None) -> Plan:
        """One RTI from the shifted stored plan (hover at the first call); stores the result
        when it succeeded (a failed one leaves the stored plan as it was)."""
        N = self.problem.N if N is None else int(N)
        warm = None if self.plan is None else self.plan.shifted(N)
        plan = self.solve(eta0, eta_d, N, warm)
        if plan.success:
            self.plan = plan
        return plan
