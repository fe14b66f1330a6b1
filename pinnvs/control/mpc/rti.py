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

**One C call.** With a C compiler and SciPy's BLAS (the default, ``qp="auto"``), steps 2-4,
the cost weights, the soft box and the judging of the new plan (Eq. 20 and the largest slack)
run in one call of ``pinnvs_rti_qp`` (``condense.c``): every buffer is allocated once per
horizon (:class:`_QPKernel`), the model's ``F`` and ``J`` are written straight into them
(:meth:`~.codegen.StageDerivatives.fill`), and the products and Cholesky factors go through
BLAS/LAPACK (SciPy's OpenBLAS, called through the function pointers SciPy exports:
:func:`blas_pointers`). The NumPy path (``qp="numpy"``) is the same arithmetic, kept as the
reference the C path is tested against.

**Move blocking** (``blocks=``, off by default): the inputs are held over blocks of stages
(:func:`block_map`), ``u_i = u_bar_i + dv_{b(i)}``, so the QP has ``n_blocks * nu`` variables;
the sensitivities are condensed onto the blocks (``P (N+1, nx, n_blocks nu)``,
``H = sum_i P_i' W_i P_i + sum_i E_i' W_u,i E_i``) and the warm plan's inputs are first made
blocked (each stage takes its block's first stage's input). A different (coarser) problem than
the default: its cost is above the unblocked plan's (the benchmark prints by how much).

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

import numpy as np
from scipy.linalg import lapack

from .codegen import StageDerivatives
from .ipopt import solve_arguments
from .problem import MPCProblem, Plan

__all__ = ["RTISolver", "condense", "forward_sensitivities", "box_qp", "block_map", "blas_pointers"]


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
def _c_lib():
    """The compiled kernels of ``condense.c`` beside this file (a ``ctypes.CDLL``), or None."""
    from .codegen import load_package_library

    # None also for an install without the C source or its header: NumPy does it
    return load_package_library("condense.c", "pinnvs_condense", {
        "pinnvs_condense_bwd": (None, [ctypes.c_int] * 3 + [ctypes.c_void_p] * 10),
        "pinnvs_rti_qp": (ctypes.c_int, [ctypes.c_void_p]),
        "pinnvs_rti_work_size": (ctypes.c_long, [ctypes.c_int] * 4)})


def _c_condense():
    """The compiled backward pass of :func:`condense`, or None."""
    lib = _c_lib()
    return None if lib is None else lib.pinnvs_condense_bwd


@lru_cache(maxsize=1)
def blas_pointers() -> dict | None:
    """Function pointers of SciPy's BLAS/LAPACK (``dgemm``, ``dpotrf``, ``dpotrs``: the
    OpenBLAS NumPy and SciPy use) from ``scipy.linalg.cython_blas`` / ``cython_lapack``'s
    exported capsules, for C code that calls them without linking; None where unavailable.
    Also ``dgemv``."""
    try:
        from scipy.linalg import cython_blas, cython_lapack

        name = ctypes.pythonapi.PyCapsule_GetName
        name.restype, name.argtypes = ctypes.c_char_p, [ctypes.py_object]
        ptr = ctypes.pythonapi.PyCapsule_GetPointer
        ptr.restype, ptr.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
        out = {}
        for mod, f in ((cython_blas, "dgemm"), (cython_blas, "dgemv"),
                       (cython_lapack, "dpotrf"), (cython_lapack, "dpotrs")):
            cap = mod.__pyx_capi__[f]
            out[f] = ptr(cap, name(cap))
        return out if all(out.values()) else None
    except (ImportError, AttributeError, KeyError, ValueError):
        return None


class _RTIArgs(ctypes.Structure):
    """``rti_args`` of ``condense.c`` (same order)."""

    _fields_ = ([(k, ctypes.c_int) for k in ("N", "nx", "nu", "nb", "nblk", "max_iter")]
                + [("reg", ctypes.c_double), ("tol", ctypes.c_double)]
                + [(k, ctypes.c_void_p) for k in (
                    "J", "F", "Xbar", "Ubar", "eta_d", "u_ref", "wx", "wu", "Q", "R", "x_idx",
                    "x_lo", "x_hi", "rho_x", "u_lo", "u_hi", "blk", "X", "U", "out", "P", "c",
                    "Wx", "qx", "H", "h", "work", "iwork")]
                + [("warm_qp", ctypes.c_int)]
                + [(k, ctypes.c_void_p) for k in ("guess", "act", "dgemm", "dpotrf", "dpotrs",
                                                  "dgemv")])


def block_map(N: int, blocks) -> np.ndarray | None:
    """The block of each of ``N`` stages for move blocking: ``blocks`` None (no blocking), a
    number of blocks (as equal as they divide, the longer ones last) or the block lengths
    (summing to ``N``). Returns ``blk (N,)`` (non-decreasing from 0 by steps of 0 or 1), or
    None when every stage is its own block."""
    if blocks is None:
        return None
    if np.isscalar(blocks):
        nb = int(blocks)
        if nb < 1:
            raise ValueError(f"move blocking needs >= 1 block, got {blocks!r}")
        if nb >= N:
            return None
        return (np.arange(N) * nb // N).astype(np.intc)
    lengths = np.asarray(blocks, dtype=int).ravel()
    if lengths.size == 0 or np.any(lengths < 1) or lengths.sum() != N:
        raise ValueError(f"block lengths must be >= 1 and sum to the horizon N = {N}, got "
                         f"{lengths.tolist()}")
    if lengths.size == N:
        return None
    return np.repeat(np.arange(lengths.size), lengths).astype(np.intc)


class _QPKernel:
    """One RTI's QP part in one C call (``pinnvs_rti_qp``) for a horizon ``N`` (and a move
    blocking ``blk``), with every buffer allocated once."""

    def __init__(self, lib, blas: dict, p: MPCProblem, N: int, blk, reg: float,
                 tol: float = 1e-9, max_iter: int = 50, warm_qp: bool = True):
        nx, nu = p.nx, p.nu
        nblk = N if blk is None else int(blk[-1]) + 1
        nV = nblk * nu
        self.N, self.nV, self.blk = N, nV, blk
        wx, wu = p.weights(N)
        f = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
        self._keep = {
            "wx": f(wx), "wu": f(wu), "Q": f(p.Q), "R": f(p.R), "u_ref": f(p.u_hover),
            "x_idx": np.ascontiguousarray(p.x_idx, dtype=np.intc), "x_lo": f(p.x_lo),
            "x_hi": f(p.x_hi), "rho_x": f(p.rho_x), "u_lo": f(p.u_lo), "u_hi": f(p.u_hi),
            "out": np.zeros(8), "P": np.zeros((N + 1, nx, nV)), "c": np.zeros((N + 1, nx)),
            "Wx": np.zeros((N, nx)), "qx": np.zeros((N, nx)), "H": np.zeros((nV, nV)),
            "h": np.zeros(nV), "work": np.zeros(lib.pinnvs_rti_work_size(N, nx, nu, nblk)),
            "iwork": np.zeros(2 * nV, dtype=np.intc),
            # the box QP's active set (-1 lower, +1 upper, 0 free) and the next call's guess
            "act": np.zeros(nV, dtype=np.int8), "guess": np.zeros(nV, dtype=np.int8),
            # the step's own inputs and outputs, at fixed addresses (no pointer look-up per
            # step): the plan in, the model's F and J, the new plan out
            "Xbar": np.zeros((N + 1, nx)), "Ubar": np.zeros((N, nu)), "eta_d": np.zeros(nx),
            "F": np.zeros((N, nx)), "J": np.zeros((N, nx, nx + nu)), "X": np.zeros((N + 1, nx)),
            "U": np.zeros((N, nu))}
        if blk is not None:
            self._keep["blk"] = np.ascontiguousarray(blk, dtype=np.intc)
        a = self.args = _RTIArgs(N=N, nx=nx, nu=nu, nb=len(p.x_idx), nblk=nblk,
                                 max_iter=int(max_iter), reg=float(reg), tol=float(tol),
                                 warm_qp=int(bool(warm_qp)))
        for k, v in self._keep.items():
            setattr(a, k, v.ctypes.data)
        a.dgemm, a.dpotrf, a.dpotrs, a.dgemv = (blas["dgemm"], blas["dpotrf"], blas["dpotrs"],
                                                blas["dgemv"])
        self.out = self._keep["out"]
        self._fn = lib.pinnvs_rti_qp
        self._ref = ctypes.byref(a)
        self.nx, self.nu = nx, nu
        kp = self._keep
        self.Xbar, self.Ubar, self.eta_d, self.F, self.J, self.X, self.U = (
            kp[k] for k in ("Xbar", "Ubar", "eta_d", "F", "J", "X", "U"))
        self.ptrs = {k: kp[k].ctypes.data for k in ("Xbar", "Ubar", "F", "J")}

    def step(self, derivs, X_bar, U_bar, eta_d):
        """One Gauss-Newton step with the model's F and J from ``derivs``
        (:meth:`~.codegen.StageDerivatives.fill`) written straight into this kernel's buffers:
        ``(X, U, J, slack_max, factorisations)`` as :meth:`__call__`."""
        np.copyto(self.Xbar, X_bar)
        np.copyto(self.Ubar, U_bar)
        np.copyto(self.eta_d, eta_d)
        q = self.ptrs
        derivs.fill(self.Xbar[:self.N], self.Ubar, self.F, self.J,
                    (q["Xbar"], q["Ubar"], q["F"], q["J"]))
        nfac = self._fn(self._ref)
        o = self.out
        return self.X.copy(), self.U.copy(), float(o[0]), float(o[1]), nfac

    def __call__(self, F, J, X_bar, U_bar, eta_d):
        """``(X, U, J, slack_max, factorisations)`` of one Gauss-Newton step (C-contiguous
        float64 inputs: ``F (N, nx)``, ``J (N, nx, nx+nu)``, ``X_bar (N+1, nx)``,
        ``U_bar (N, nu)``, ``eta_d (nx,)``); ``factorisations`` -1 if the condensed Hessian
        was not positive definite."""
        np.copyto(self.F, F)
        np.copyto(self.J, J)
        np.copyto(self.Xbar, X_bar)
        np.copyto(self.Ubar, U_bar)
        np.copyto(self.eta_d, eta_d)
        nfac = self._fn(self._ref)
        o = self.out
        return self.X.copy(), self.U.copy(), float(o[0]), float(o[1]), nfac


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
        derivatives: :class:`~.codegen.StageDerivatives` backend, ``"auto"`` (the model's own
            C kernel where there is one, else compiled C when a compiler is there),
            ``"kernel"``, ``"compiled"``, ``"casadi"`` or ``"model"``.
        regularisation: added to the condensed Hessian's diagonal (relative to its largest
            entry) to keep it positive definite on flat directions.
        qp: ``"auto"`` (the QP part in one C call, ``pinnvs_rti_qp`` of ``condense.c``, when it
            builds and SciPy's BLAS pointers are there, else NumPy), ``"c"`` or ``"numpy"``
            (:func:`condense` + :func:`box_qp`, the reference the C path is tested against).
        blocks: move blocking: None (every stage its own input, the default), a number of
            blocks or the block lengths (:func:`block_map`); the inputs of a block are one
            value, so the QP has ``blocks * nu`` variables instead of ``N * nu``.
        warm_qp: the C box QP starts from the active set the warm plan suggests (its inputs
            on a bound) instead of the unconstrained minimiser: the same minimiser (the QP is
            strictly convex; to round-off and the QP's tolerance), fewer Cholesky factors on
            a saturated flight. False: :func:`box_qp`'s start exactly.
    """

    def __init__(self, problem: MPCProblem, derivatives: str = "auto",
                 regularisation: float = 1e-10, qp: str = "auto", blocks=None,
                 warm_qp: bool = True):
        if qp not in ("auto", "c", "numpy"):
            raise ValueError(f"qp must be 'auto', 'c' or 'numpy', got {qp!r}")
        self.problem = problem
        self.derivs = StageDerivatives(problem.model, problem.T_s, derivatives)
        self.regularisation = float(regularisation)
        self.blocks = blocks
        self.warm_qp = bool(warm_qp)
        block_map(problem.N, blocks)            # a bad blocking is an error now, not later
        lib, blas = (_c_lib(), blas_pointers()) if qp != "numpy" else (None, None)
        if qp == "c" and (lib is None or blas is None):
            raise RuntimeError("the C QP kernel could not be built (no compiler, or no "
                               "SciPy BLAS pointers); use qp='numpy'")
        self._c = (lib, blas) if lib is not None and blas is not None else None
        self.qp = "c" if self._c is not None else "numpy"
        self._kernels: dict = {}
        self.reset()

    def reset(self) -> None:
        """Forget the stored plan (the next :meth:`step` starts from hover)."""
        self.plan: Plan | None = None

    def _P_buffer(self, N: int) -> np.ndarray:
        bufs = self.__dict__.setdefault("_P_bufs", {})
        if N not in bufs:
            bufs[N] = np.zeros((N + 1, self.problem.nx, N * self.problem.nu))
        return bufs[N]

    def _kernel(self, N: int) -> _QPKernel:
        k = self._kernels.get(N)
        if k is None:
            k = self._kernels[N] = _QPKernel(*self._c, self.problem, N,
                                             block_map(N, self.blocks), self.regularisation,
                                             warm_qp=self.warm_qp)
        return k

    def _blocked_warm(self, U_bar: np.ndarray) -> np.ndarray:
        """With move blocking, each stage's warm input is its block's first stage's (so the
        linearisation point is a blocked plan and the step keeps it blocked)."""
        if self.blocks is None:
            return U_bar
        blk = block_map(U_bar.shape[0], self.blocks)
        if blk is None:
            return U_bar
        first = np.searchsorted(blk, blk)       # first stage of each stage's block
        return np.ascontiguousarray(U_bar[first])

    # --- one Gauss-Newton SQP step ---------------------------------------------------------
    def iterate(self, X_bar: np.ndarray, U_bar: np.ndarray, eta_d: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, dict]:
        """One Gauss-Newton step from ``(X_bar (N+1, nx), U_bar (N, nu))`` with ``X_bar[0]``
        the measured state; returns the new ``(X, U)`` and facts (QP factorisations; with the
        C path also ``J`` and ``slack_max`` of the new plan)."""
        X_bar = np.ascontiguousarray(X_bar, dtype=float)
        U_bar = self._blocked_warm(np.ascontiguousarray(U_bar, dtype=float))
        eta_d = np.ascontiguousarray(eta_d, dtype=float)
        N = U_bar.shape[0]
        if self._c is not None:
            k = self._kernel(N)
            X, U, cost, slack, nfac = k.step(self.derivs, X_bar, U_bar, eta_d)
            t_derivs = self.derivs.last_s
            if nfac < 0:
                raise np.linalg.LinAlgError("the condensed Hessian is not positive definite")
            # where the time went [s]: the model's F and J, then the C kernel's phases
            # (sensitivities, condensing, box QP, update + cost)
            return X, U, {"qp_factorisations": nfac, "J": cost, "slack_max": slack,
                          "derivs_s": t_derivs, "c_phases_s": tuple(k.out[3:7])}
        Fx, J = self.derivs(X_bar[:N], U_bar)
        if block_map(N, self.blocks) is not None:
            return self._iterate_blocked_numpy(X_bar, U_bar, eta_d, Fx, J)
        return self._iterate_numpy(X_bar, U_bar, eta_d, Fx, J)

    def _linearised(self, X_bar, U_bar, eta_d, Fx, J):
        """The Gauss-Newton QP's data at the linearisation point (NumPy paths): ``A, B`` from
        ``J``, the shooting gaps ``d = F(x_i, u_i) - x_(i+1)``, the weighted state and input
        Hessian diagonals ``Wx, Wu`` (Eq. 20's ``(i/N)^m`` weights) and gradients ``qx, qu``."""
        p = self.problem
        nx = p.nx
        A, B = J[:, :, :nx], J[:, :, nx:]
        d = Fx - X_bar[1:]
        wx, wu = p.weights(U_bar.shape[0])
        Wx = wx[:, None] * p.Q[None, :]
        qx = Wx * (X_bar[1:] - eta_d)
        Wu = wu[:, None] * p.R[None, :]
        qu = Wu * (U_bar - p.u_hover)
        return A, B, d, Wx, qx, Wu, qu

    def _iterate_numpy(self, X_bar, U_bar, eta_d, Fx, J):
        p = self.problem
        N = U_bar.shape[0]
        nx = p.nx
        A, B, d, Wx, qx, Wu, qu = self._linearised(X_bar, U_bar, eta_d, Fx, J)
        # the soft state box: the squared violation at the linearised prediction X_bar + c
        # (computed after condensing; the Hessian term needs the active set first)
        sens = forward_sensitivities(A, B, d, self._P_buffer(N))
        c = sens[0]
        Wx, qx = self._soft_box(X_bar, c, Wx, qx)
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

    def _soft_box(self, X_bar, c, Wx, qx):
        """The soft state box's Gauss-Newton terms at the linearised prediction ``X_bar + c``
        (its active set): ``(Wx, qx)`` with ``rho`` added on the violated components."""
        p = self.problem
        Xb = (X_bar[1:] + c[1:])[:, p.x_idx]
        over, under = Xb > p.x_hi, Xb < p.x_lo
        if np.any(over) or np.any(under):
            act = (over | under) * p.rho_x
            bound = np.where(over, p.x_hi, p.x_lo)
            Wx = Wx.copy()
            Wx[:, p.x_idx] += act
            qx = qx.copy()
            qx[:, p.x_idx] += act * (X_bar[1:, p.x_idx] - bound)
        return Wx, qx

    def _iterate_blocked_numpy(self, X_bar, U_bar, eta_d, Fx, J):
        """The move-blocked step in NumPy: the dense sensitivities ``P`` times the blocking
        matrix ``E`` (``dU = E dV``), ``H = E' (G' W G + W_u) E`` (the reference of the C
        path's blocked condensing)."""
        p = self.problem
        N, nx, nu = U_bar.shape[0], p.nx, p.nu
        blk = block_map(N, self.blocks)
        nb = int(blk[-1]) + 1
        A, B, d, Wx, qx, Wu, qu = self._linearised(X_bar, U_bar, eta_d, Fx, J)
        c, P = forward_sensitivities(A, B, d)
        Wx, qx = self._soft_box(X_bar, c, Wx, qx)
        E = np.kron(np.eye(nb)[blk], np.eye(nu))               # (N nu, nb nu)
        G = P[1:].reshape(N * nx, N * nu) @ E
        H = G.T @ (Wx.ravel()[:, None] * G) + E.T @ (Wu.ravel()[:, None] * E)
        h = G.T @ (qx + Wx * c[1:]).ravel() + E.T @ qu.ravel()
        if self.regularisation:
            H[np.diag_indices_from(H)] += self.regularisation * float(np.abs(H).max())
        lo = (p.u_lo[None, :] - U_bar).ravel()
        hi = (p.u_hi[None, :] - U_bar).ravel()
        lb = np.full(nb * nu, -np.inf)
        ub = np.full(nb * nu, np.inf)
        col = (blk[:, None] * nu + np.arange(nu)).ravel()
        np.maximum.at(lb, col, lo)
        np.minimum.at(ub, col, hi)
        dV, nfac = box_qp(H, h, lb, ub)
        dU = E @ dV
        U = np.minimum(np.maximum(U_bar + dU.reshape(N, nu), p.u_lo), p.u_hi)
        X = X_bar.copy()
        X[1:] += c[1:] + (G @ dV).reshape(N, nx)
        return X, U, {"qp_factorisations": nfac}

    def solve(self, eta0, eta_d, N: int | None = None, warm: Plan | None = None,
              iters: int = 1) -> Plan:
        """``iters`` Gauss-Newton steps from ``warm`` (default: hover rolled out) with
        ``X[0] = eta0``. Does not touch the stored plan of :meth:`step`."""
        p = self.problem
        N, eta0, eta_d, warm = solve_arguments(p, eta0, eta_d, N, warm)
        t0 = time.perf_counter()
        X, U = warm.X.copy(), warm.U.copy()
        X[0] = eta0
        info: dict = {}
        try:
            for _ in range(int(iters)):
                X, U, info = self.iterate(X, U, eta_d)
            if "J" in info:            # the C path judged the plan already (Eq. 20, slack)
                J, slack = info.pop("J"), info.pop("slack_max")
                ok = math.isfinite(J)   # J sums every X[1:] and U entry: finite iff they are
            else:
                ok = bool(np.all(np.isfinite(X)) and np.all(np.isfinite(U)))
                J = p.cost(X, U, eta_d) if ok else math.nan
                slack = p.slack(X) if ok else math.nan
        except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
            ok, info, J, slack = False, {"error": f"{type(exc).__name__}: {exc}"}, math.nan, \
                math.nan
        wall = time.perf_counter() - t0
        if not math.isfinite(J):
            ok = False
        info.update({"wall_s": wall, "solver": "rti", "iters": int(iters)})
        return Plan(X, U, J if ok else math.nan, slack if ok else math.nan, ok, info)

    def step(self, eta0, eta_d, N: int | None = None) -> Plan:
        """One RTI from the shifted stored plan (hover at the first call); stores the result
        when it succeeded (a failed one leaves the stored plan as it was)."""
        N = self.problem.N if N is None else int(N)
        prev = self.plan
        if prev is None:
            warm = None
        elif prev.N == N:     # Plan.shifted for the same horizon, in two slice copies
            X = np.empty_like(prev.X)
            U = np.empty_like(prev.U)
            X[:-1], X[-1] = prev.X[1:], prev.X[-1]
            U[:-1], U[-1] = prev.U[1:], prev.U[-1]
            warm = Plan(X, U, math.nan, 0.0, True, {"shifted": True})
        else:
            warm = prev.shifted(N)
        plan = self.solve(eta0, eta_d, N, warm)
        if plan.success:
            self.plan = plan
        return plan
