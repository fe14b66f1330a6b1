"""The model's flow map and Jacobians for all stages in one call: compiled C, cached on disk.

:class:`StageDerivatives` turns a :class:`~pinnvs.learn.base.DiscreteModel` into one function
``(eta (N, nx), u (N, nu)) -> (F (N, nx), J (N, nx, nx+nu))`` with ``J = [dF/deta, dF/du]``:

* ``"compiled"``: the CasADi ``SX`` graph of ``F`` and its Jacobian is code-generated, built by
  the system C compiler (``cc -O2``, then ``-O1`` and ``-O0`` should the compiler fail on a
  large graph) into a shared library named by the SHA-256 of the generated source (so a
  changed model is a new library and the same model is compiled once), cached in
  ``$PINNVS_CACHE/mpc`` (default ``~/.cache/pinnvs/mpc``), written atomically, and loaded with
  ``casadi.external``;
* ``"kernel"``: a learned model's network evaluated by generic C code with its weights as
  data (``model_kernels.c``, compiled once for every model and architecture: a newly trained
  model costs no compile), its Jacobians in closed form, and the nominal physics (KNODE's
  vector field, the GP model's flow map) compiled once per nominal model, independent of the
  weights (:func:`model_kernel`): the PINN and the data-driven net (the flow map all in C),
  KNODE (the network in C, the nominal field compiled, RK4 and its chain rule over the stacked
  stages in NumPy) and the GP model (the nominal flow map compiled, the posterior mean and its
  gradient in closed form). Each kernel is checked against the model's own ``step`` (and its
  Jacobian against finite differences of ``step``) when it is made; a mismatch (a model whose
  form changed) falls back to the next backend with a warning;
* ``"casadi"``: the same graph run by CasADi's SX virtual machine (no compiler needed);
* ``"model"``: the model's own batched NumPy ``step`` and ``linearize`` (a learned model that
  writes its Jacobians in closed form from its weights, e.g. an MLP through BLAS, is faster
  this way than through any expression graph; an optional
  ``step_and_linearize(eta, u, T) -> (F, A, B)`` gives both in one pass); ``"auto"`` picks
  ``"kernel"`` for the model classes it knows, else ``"model"`` when the model's class
  overrides :meth:`~pinnvs.learn.base.DiscreteModel.linearize`, else ``"compiled"`` when a
  C compiler builds the graph, else ``"casadi"``.

The compiled and CasADi graphs are mapped over the ``N`` stages inside CasADi (one call from
Python per control step) and called through ``Function.buffer()`` on NumPy memory (no array
conversion: the notes measured ~50 ns an element for a conversion).

Why the kernels: a learned model's weights baked into a CasADi graph make every trained model a
new C source to compile, and a large one: KNODE's RK4 of the nominal field plus a 64-64 network
generated 49 MB of C that ``gcc -O2`` had not finished after 25 min (on a loaded machine), a GP
model with 300 inducing points took 410 s; with the weights as data a new model costs well
under a second (``python -m benchmarks bench_mpc`` prints it per kind).
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np

__all__ = ["StageDerivatives", "cache_dir", "compiled_function", "model_kernel", "check_kernel",
           "BACKENDS", "compile_package_source", "load_package_library"]


def cache_dir() -> Path:
    """Where compiled model derivatives are kept: ``$PINNVS_CACHE/mpc`` or
    ``~/.cache/pinnvs/mpc``."""
    root = os.environ.get("PINNVS_CACHE") or os.path.join(os.path.expanduser("~"), ".cache",
                                                          "pinnvs")
    return Path(root) / "mpc"


def _compile(c_source: str, name: str,
             flag_sets=(("-O2",), ("-O1",), ("-O0",)),
             headers: dict[str, str] | None = None) -> Path | None:
    """The shared library of ``c_source`` (cached by the hash of the source, the headers it
    is built with and the flags); ``headers``: ``{file name: text}`` written beside the source
    for its ``#include "..."``; the first flag set that builds wins; None without a compiler
    or if none builds."""
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    headers = dict(sorted((headers or {}).items()))
    tag = _cpu_tag() if any("-march=native" in f for fs in flag_sets for f in fs) else ""
    key = c_source + "".join(f"\0{h}\0{text}" for h, text in headers.items())
    digest = hashlib.sha256((key + repr(flag_sets) + tag).encode()).hexdigest()[:20]
    out_dir = cache_dir()
    lib = out_dir / f"{name}_{digest}.so"
    if lib.exists():
        return lib
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        return _build(cc, c_source, name, flag_sets, out_dir, lib, headers)
    except OSError:                      # a read-only cache: the caller falls back
        return None


_LOCAL_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"', re.MULTILINE)


def compile_package_source(file_name: str, name: str,
                           flag_sets=(("-O3", "-march=native"), ("-O2",))) -> Path | None:
    """The shared library of a C file of this package (beside this module, e.g.
    ``condense.c``), built by :func:`_compile` with the package headers it includes
    (``#include "blas_rm.h"``, read from beside it and part of the cache key); None where the
    source or a header is missing (an install without them) or nothing builds it."""
    here = Path(__file__).parent
    try:
        source = (here / file_name).read_text()
        headers = {h: (here / h).read_text() for h in _LOCAL_INCLUDE.findall(source)}
    except OSError:
        return None
    return _compile(source, name, flag_sets, headers)


def load_package_library(file_name: str, name: str, signatures: dict):
    """A C file of this package compiled (:func:`compile_package_source`) and loaded
    (``ctypes.CDLL``) with its functions' ``signatures``: ``{function: (restype, argtypes)}``;
    None where it is not built."""
    import ctypes

    lib = compile_package_source(file_name, name)
    if lib is None:
        return None
    dll = ctypes.CDLL(str(lib))
    for fn, (restype, argtypes) in signatures.items():
        f = getattr(dll, fn)
        f.restype, f.argtypes = restype, list(argtypes)
    return dll


def _cpu_tag() -> str:
    """The CPU's model and flags (code built with ``-march=native`` is cached per CPU, so a
    cache shared between machines never hands one CPU another's instructions)."""
    import platform

    try:
        with open("/proc/cpuinfo") as fh:
            lines = [ln for ln in fh if ln.startswith(("model name", "flags"))][:2]
    except OSError:
        lines = []
    return platform.machine() + platform.processor() + "".join(lines)


def _build(cc, c_source, name, flag_sets, out_dir: Path, lib: Path,
           headers: dict[str, str]) -> Path | None:
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        src = Path(tmp) / f"{name}.c"
        src.write_text(c_source)
        for h, text in headers.items():
            (Path(tmp) / h).write_text(text)
        tmp_lib = Path(tmp) / "lib.so"
        for flags in flag_sets:
            r = subprocess.run([cc, *flags, "-fPIC", "-shared", str(src), "-o", str(tmp_lib)],
                               capture_output=True)
            if r.returncode == 0:
                os.replace(tmp_lib, lib)     # atomic: a half-written library is never seen
                return lib
    return None


def compiled_function(fun, backend: str = "auto"):
    """A CasADi ``Function`` code-generated and compiled (:func:`_compile`, cached by the hash
    of its source) and loaded with ``casadi.external``: ``(function, "compiled")``; or
    ``(fun, "casadi")`` (CasADi's virtual machine) where no compiler builds it and ``backend``
    is ``"auto"``."""
    import casadi as ca

    if backend in ("auto", "compiled"):
        name = fun.name()
        gen = ca.CodeGenerator(name + ".c", {"with_header": False})
        gen.add(fun)
        with tempfile.TemporaryDirectory() as tmp:
            gen.generate(tmp + os.sep)
            source = (Path(tmp) / (name + ".c")).read_text()
        lib = _compile(source, name)
        if lib is not None:
            return ca.external(name, str(lib)), "compiled"
        if backend == "compiled":
            raise RuntimeError("no C compiler could build the model's derivatives; "
                               "use backend='casadi'")
    return fun, "casadi"


class _MappedFJ:
    """A CasADi ``(eta, u) -> (F, JT)`` stage function mapped over ``N`` stages and called on
    NumPy memory through ``Function.buffer()`` (no conversion)."""

    def __init__(self, stage, nx: int, nz: int):
        self.stage, self.nx, self.nz = stage, nx, nz
        self._maps: dict[int, object] = {}

    def __call__(self, eta: np.ndarray, u: np.ndarray):
        N = eta.shape[0]
        f = self._maps.get(N)
        if f is None:
            f = self._maps[N] = self.stage.map(N)
        Fo = np.empty((N, self.nx))
        Jo = np.empty((N, self.nx, self.nz))
        buf, ev = f.buffer()
        buf.set_arg(0, memoryview(eta))
        buf.set_arg(1, memoryview(u))
        buf.set_res(0, memoryview(Fo))
        buf.set_res(1, memoryview(Jo))
        ev()
        return Fo, Jo


def _fj_function(name: str, nx: int, nu: int, expr_of):
    """``casadi.Function`` ``(eta, u) -> (y, JT)`` with ``JT = (dy/d[eta; u])'`` dense (the
    NumPy-row-major ``J`` of each stage), ``y = expr_of(eta, u)`` on SX symbols."""
    import casadi as ca

    eta, u = ca.SX.sym("eta", nx), ca.SX.sym("u", nu)
    y = expr_of(eta, u)
    if isinstance(y, (list, tuple)):
        y = y[0]
    JT = ca.densify(ca.jacobian(y, ca.vertcat(eta, u)).T)    # (nx+nu, nx): NumPy J rows
    name = "".join(c if c.isalnum() else "_" for c in name)
    return ca.Function(name, [eta, u], [y, JT], ["eta", "u"], ["F", "JT"])


class StageDerivatives:
    """``F`` and ``J = [dF/deta, dF/du]`` of a model at ``N`` stages, one call (module doc).

    Args:
        model: a :class:`~pinnvs.learn.base.DiscreteModel`.
        T_s: step [s].
        backend: ``"auto"``, ``"kernel"``, ``"compiled"``, ``"casadi"`` or ``"model"``
            (module docstring).

    Attributes:
        backend: the one in use; build_s: seconds spent generating/compiling/checking (small
            when cached).
    """

    def __init__(self, model, T_s: float, backend: str = "auto"):
        import time

        from ...learn.base import DiscreteModel

        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        t0 = time.perf_counter()
        self.model, self.T_s = model, float(T_s)
        nx, nu = model.layout.size, model.n_inputs
        self.nx, self.nu = nx, nu
        self._call = None
        if backend in ("auto", "kernel"):
            k = model_kernel(model, self.T_s, strict=backend == "kernel")
            if k is not None:
                self.backend, self._call = "kernel", k
                self.build_s = time.perf_counter() - t0
                return
        own = type(model).linearize is not DiscreteModel.linearize
        if backend == "model" or (backend == "auto" and own):
            self.backend, self.build_s = "model", 0.0
            return
        name = "fj_" + "".join(c if c.isalnum() else "_" for c in model.name)
        F = model.casadi_function(self.T_s)
        fun = _fj_function(name, nx, nu, lambda e, uu: F(e, uu))
        stage, self.backend = compiled_function(fun, "auto" if backend == "kernel" else backend)
        self._call = _MappedFJ(stage, nx, nx + nu)
        self.build_s = time.perf_counter() - t0

    def __call__(self, eta: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``F (N, nx)`` and ``J (N, nx, nx+nu)`` at ``eta (N, nx)``, ``u (N, nu)``."""
        eta = np.ascontiguousarray(eta, dtype=float)
        u = np.ascontiguousarray(u, dtype=float)
        N = eta.shape[0]
        if eta.shape != (N, self.nx) or u.shape != (N, self.nu):
            raise ValueError(f"eta must be (N, {self.nx}) and u (N, {self.nu}), got "
                             f"{eta.shape} and {u.shape}")
        if self.backend == "model":
            both = getattr(self.model, "step_and_linearize", None)
            if both is not None:     # one pass for F and its Jacobians, if the model has it
                Fo, A, B = both(eta, u, self.T_s)
            else:
                Fo = np.asarray(self.model.step(eta, u, self.T_s), dtype=float)
                A, B = self.model.linearize(eta, u, self.T_s)
            return Fo, np.concatenate([A, B], axis=2)
        return self._call(eta, u)

    def fill(self, eta: np.ndarray, u: np.ndarray, F: np.ndarray, J: np.ndarray,
             ptrs: tuple | None = None) -> None:
        """:meth:`__call__` into given C-contiguous buffers ``F (N, nx)``, ``J (N, nx, nx+nu)``
        (``ptrs``: the addresses of ``eta, u, F, J`` when the caller has them; a kernel that
        takes addresses then needs no look-up). ``last_s``: the seconds it took."""
        import time

        t0 = time.perf_counter()
        fill = getattr(self._call, "fill", None)
        if fill is not None and ptrs is not None:
            fill(eta.shape[0], *ptrs)
        else:
            F[...], J[...] = self(eta, u)
        self.last_s = time.perf_counter() - t0

    last_s: float = 0.0


#: :class:`StageDerivatives` backends
BACKENDS = ("auto", "kernel", "compiled", "casadi", "model")


# --- the "kernel" backend: learned models with their weights as data ----------------------------
@lru_cache(maxsize=1)
def _kernel_lib():
    """``model_kernels.c`` beside this file, compiled once (``ctypes.CDLL``), or None."""
    import ctypes

    vp, ci = ctypes.c_void_p, ctypes.c_int
    return load_package_library("model_kernels.c", "pinnvs_model_kernels", {
        "pinnvs_mlp_work_size": (ctypes.c_long, [ci, vp, ci]),
        "pinnvs_mlp_fj": (None, [ci, vp, vp, vp, ci, vp, ci, ci, vp, ci, vp, vp, vp, vp]),
        "pinnvs_flownet_fj": (None, [ci, vp, vp, vp, vp, ci, ci, ci, ci, ctypes.c_double, vp,
                                     vp, vp, vp, vp, vp, vp])})


class _MLP:
    """A tanh MLP's weights as contiguous arrays and pointer tables for ``pinnvs_mlp_fj``."""

    def __init__(self, layers, j0: int = 0):
        import ctypes

        self.W = [np.ascontiguousarray(W, dtype=float) for W, _ in layers]
        self.b = [np.ascontiguousarray(b, dtype=float) for _, b in layers]
        self.L = len(self.W)
        sizes = [self.W[0].shape[1]] + [W.shape[0] for W in self.W]
        for l in range(self.L - 1):
            if self.W[l + 1].shape[1] != self.W[l].shape[0]:
                raise ValueError(f"layer {l + 1} takes {self.W[l + 1].shape[1]} inputs, layer "
                                 f"{l} gives {self.W[l].shape[0]}")
        if self.L > 63:
            raise ValueError(f"at most 63 layers, got {self.L}")
        self.sizes = np.array(sizes, dtype=np.intc)
        self.n_in, self.n_out = sizes[0], sizes[-1]
        self.Wp = (ctypes.c_void_p * self.L)(*[W.ctypes.data for W in self.W])
        self.bp = (ctypes.c_void_p * self.L)(*[b.ctypes.data for b in self.b])
        # the first layer's columns from j0 on, zero-padded to a multiple of 8 (the last
        # product of the Jacobian is then a whole number of SIMD tiles)
        self.j0, self.nj = int(j0), self.n_in - int(j0)
        self.njp = -(-self.nj // 8) * 8
        self.W1J = np.zeros((self.W[0].shape[0], self.njp))
        self.W1J[:, :self.nj] = self.W[0][:, self.j0:]
        self._work: dict[int, np.ndarray] = {}

    def work(self, lib, B: int, extra: int = 0) -> np.ndarray:
        w = self._work.get(B)
        if w is None:
            n = lib.pinnvs_mlp_work_size(self.L, self.sizes.ctypes.data, B) + extra
            w = self._work[B] = np.empty(n)
        return w


def _dgemm():
    from .rti import blas_pointers

    ptrs = blas_pointers()
    return None if ptrs is None else ptrs["dgemm"]


class _FlowNetKernel:
    """The PINN / data-driven flow map ``Phi = eta + T (c + s N(T / T_s, ...))`` and its
    Jacobians at all stages in one C call (``pinnvs_flownet_fj``)."""

    def __init__(self, model, T_s: float, lib, dgemm):
        nx, nu = model.layout.size, model.n_inputs
        self.mlp = _MLP(model.layers, j0=1)           # no Jacobian column for T
        if self.mlp.n_in != 1 + nx + nu or self.mlp.n_out != nx:
            raise ValueError(f"a flow net takes 1 + {nx} + {nu} inputs and gives {nx}, got "
                             f"{self.mlp.n_in} -> {self.mlp.n_out}")
        self.sc = np.concatenate([[1.0 / float(model.T_scale)], model.in_eta.offset,
                                  1.0 / model.in_eta.scale, model.in_u.offset,
                                  1.0 / model.in_u.scale, model.out.offset,
                                  model.out.scale]).astype(float)
        self.lib, self.dgemm, self.T, self.nx, self.nu = lib, dgemm, float(T_s), nx, nu
        m = self.mlp
        self._p = (m.sizes.ctypes.data, m.W1J.ctypes.data, self.sc.ctypes.data)
        self._wp: dict[int, int] = {}

    def fill(self, N: int, eta_p: int, u_p: int, F_p: int, J_p: int) -> None:
        """Write ``F (N, nx)`` and ``J (N, nx, nx+nu)`` at the given addresses from the
        states and inputs at ``eta_p``, ``u_p`` (C-contiguous float64)."""
        m = self.mlp
        w = self._wp.get(N)
        if w is None:
            w = self._wp[N] = m.work(self.lib, N, N * (1 + self.nx + self.nu)
                                     + N * self.nx * m.njp).ctypes.data
        sizes, W1J, sc = self._p
        self.lib.pinnvs_flownet_fj(m.L, sizes, m.Wp, m.bp, W1J, m.njp, N, self.nx, self.nu,
                                   self.T, sc, eta_p, u_p, F_p, J_p, w, self.dgemm)

    def __call__(self, eta, u):
        N, nx, nu = eta.shape[0], self.nx, self.nu
        F = np.empty((N, nx))
        J = np.empty((N, nx, nx + nu))
        self.fill(N, eta.ctypes.data, u.ctypes.data, F.ctypes.data, J.ctypes.data)
        return F, J


class _FeatureFlowNetKernel:
    """A flow net fed features that are not affine in ``(eta, u)`` (``features="yaw_frame"``):
    the network and its Jacobian in C (``pinnvs_mlp_fj``), the features and the chain to
    ``[A | B]`` in NumPy (the model's own :meth:`~pinnvs.learn.flow._FlowNet.features` and
    :meth:`~pinnvs.learn.flow._FlowNet.flow_jacobian`)."""

    def __init__(self, model, T_s: float, lib, dgemm):
        self.model, self.T = model, float(T_s)
        self.mlp = _MLP(model.layers, j0=1)            # no Jacobian column for T
        self.lib, self.dgemm = lib, dgemm

    def __call__(self, eta, u):
        m = self.model
        Z = np.ascontiguousarray(m.features(self.T, eta, u), dtype=float)
        Y, G = _mlp_fj(self.lib, self.dgemm, self.mlp, Z)          # (N, nx), (N, nx, nz - 1)
        F = eta + self.T * m.out.from_unit(Y)                      # Phi (Eq. 19)
        return F, m.flow_jacobian(G, eta, u, self.T)


def _mlp_fj(lib, dgemm, mlp: _MLP, Z: np.ndarray):
    """``(Y (B, n_out), G (B, n_out, n_in))``: the MLP and its full input Jacobian in C."""
    B = Z.shape[0]
    Y = np.empty((B, mlp.n_out))
    G = np.empty((B, mlp.n_out, mlp.njp))
    work = mlp.work(lib, B)
    lib.pinnvs_mlp_fj(mlp.L, mlp.sizes.ctypes.data, mlp.Wp, mlp.bp, B, Z.ctypes.data, mlp.j0,
                      mlp.nj, mlp.W1J.ctypes.data, mlp.njp, Y.ctypes.data, G.ctypes.data,
                      work.ctypes.data, dgemm)
    return Y, G[:, :, :mlp.nj]


def _nominal_key(nominal) -> tuple:
    """What a nominal model's compiled code depends on (not the learned weights beside it)."""
    return (nominal.model, nominal.layout.n_points, nominal.params, float(nominal.f_px),
            float(nominal.rk4_steps_per_s))


def _nominal_field(nominal, backend: str = "auto"):
    """The nominal ADVS vector field ``f_N(eta, u)`` and its Jacobian, compiled once per
    nominal model (its source does not depend on any learned weights): a :class:`_MappedFJ`."""
    key = (_nominal_key(nominal), backend)
    f = _NOMINAL_FIELDS.get(key)
    if f is None:
        f = _NOMINAL_FIELDS[key] = _nominal_field_build(nominal, backend)
    return f


_NOMINAL_FIELDS: dict = {}
_NOMINAL_FLOWS: dict = {}


def _nominal_flow(nominal, T_s: float) -> "StageDerivatives":
    """The nominal flow map's :class:`StageDerivatives` (compiled), once per nominal model and
    step."""
    key = (_nominal_key(nominal), float(T_s))
    d = _NOMINAL_FLOWS.get(key)
    if d is None:
        d = _NOMINAL_FLOWS[key] = StageDerivatives(nominal, T_s, "compiled")
    return d


def _nominal_field_build(nominal, backend):
    from ...augmented import advs_derivative

    nx, nu = nominal.layout.size, nominal.n_inputs
    fun = _fj_function("fN_" + nominal.name, nx, nu, lambda e, u: advs_derivative(
        e, u, model=nominal.model, n_points=nominal.layout.n_points, params=nominal.params,
        f_px=nominal.f_px))
    stage, _ = compiled_function(fun, backend)
    return _MappedFJ(stage, nx, nx + nu)


class _KNODEKernel:
    """KNODE's RK4 flow map and its Jacobians: ``f = f_N + c + s N(z)`` at each RK4 point with
    ``f_N`` and ``df_N`` compiled once (:func:`_nominal_field`), the network and ``dN/dz`` in C
    (``pinnvs_mlp_fj``, the weights as data), and the chain rule of RK4 over the stacked
    stages: ``D_{k+1} = D_k + h/6 (dk_1 + 2 dk_2 + 2 dk_3 + dk_4)`` with
    ``dk_i = df/deta (x_i) dx_i + [0, df/du (x_i)]``."""

    def __init__(self, model, T_s: float, lib, dgemm):
        nx, nu = model.layout.size, model.n_inputs
        self.mlp = _MLP(model.layers)
        if self.mlp.n_in != nx + nu or self.mlp.n_out != nx:
            raise ValueError(f"KNODE's network takes {nx} + {nu} inputs and gives {nx}, got "
                             f"{self.mlp.n_in} -> {self.mlp.n_out}")
        self.fN = _nominal_field(model.nominal)
        self.m_in = np.concatenate([model.in_eta.offset, model.in_u.offset])
        self.s_in = np.concatenate([model.in_eta.scale, model.in_u.scale])
        self.c_out, self.s_out = model.out.offset.copy(), model.out.scale.copy()
        self.steps = int(model.rk4_steps(T_s))
        self.lib, self.dgemm, self.T, self.nx, self.nu = lib, dgemm, float(T_s), nx, nu

    def field(self, x, u):
        """``f (N, nx)`` and ``df/d[x; u] (N, nx, nx+nu)``."""
        f, Jf = self.fN(np.ascontiguousarray(x), u)
        Z = np.ascontiguousarray((np.concatenate([x, u], axis=1) - self.m_in) / self.s_in)
        Y, G = _mlp_fj(self.lib, self.dgemm, self.mlp, Z)
        f += self.c_out + self.s_out * Y
        Jf += G * (self.s_out[:, None] / self.s_in[None, :])[None]
        return f, Jf

    def __call__(self, eta, u):
        nx = self.nx
        h = self.T / self.steps
        x = eta
        D = np.zeros((eta.shape[0], nx, nx + self.nu))
        D[:, :, :nx] = np.eye(nx)
        for _ in range(self.steps):
            xs, Ds = x, D
            ks, dks = [], []
            for a in (0.5 * h, 0.5 * h, h, None):
                f, Jf = self.field(xs, u)
                dk = Jf[:, :, :nx] @ Ds
                dk[:, :, nx:] += Jf[:, :, nx:]
                ks.append(f)
                dks.append(dk)
                if a is not None:
                    xs, Ds = x + a * f, D + a * dk
            x = x + (h / 6.0) * (ks[0] + 2 * ks[1] + 2 * ks[2] + ks[3])
            D = D + (h / 6.0) * (dks[0] + 2 * dks[1] + 2 * dks[2] + dks[3])
        return np.ascontiguousarray(x), np.ascontiguousarray(D)


class _GPKernel:
    """The GP model's flow map ``F_N + [T a, T^2/2 a]`` (on the velocity-like states and their
    positions) and its Jacobians: ``F_N`` and ``dF_N`` compiled once per nominal model (the
    nominal NMPC's own library), the posterior mean ``a`` and its gradient in closed form over
    the stacked stages, ``da/dz = ((alpha s_y)' diag(k) X_l - (a - m_y) z_l') / l`` with the
    scaled inducing inputs ``X_l = X / l`` and ``z_l = z / l``."""

    def __init__(self, model, T_s: float):
        nx, nu = model.layout.size, model.n_inputs
        g = model.gp
        self.nom = _nominal_flow(model.nominal, T_s)
        self.l = np.asarray(g.lengthscale, float)
        self.Xl = np.asarray(g.X, float) / self.l
        self.hX = 0.5 * (self.Xl * self.Xl).sum(1)
        self.os = float(g.outputscale)
        self.Wa = np.asarray(g.alpha, float) * np.asarray(g.y_std, float)     # (M, k)
        self.y_mean = np.asarray(g.y_mean, float)
        vel, pos = _velocity_pairs(model.layout)
        self.vel, self.pos = np.array(vel), np.array(pos)
        eta_cols = self.vel if model.config.features == "velocities+inputs" else np.arange(nx)
        self.cols = np.concatenate([eta_cols, nx + np.arange(nu)])           # z_j from column
        self.m_in = np.concatenate([model.in_eta.offset, model.in_u.offset])[self.cols]
        self.s_in = np.concatenate([model.in_eta.scale, model.in_u.scale])[self.cols]
        if self.Xl.shape[1] != self.cols.size:
            raise ValueError(f"the GP takes {self.Xl.shape[1]} inputs, its features are "
                             f"{self.cols.size}")
        self.T, self.nx, self.nu = float(T_s), nx, nu

    def __call__(self, eta, u):
        F, J = self.nom(eta, u)
        N, T = eta.shape[0], self.T
        z = (np.concatenate([eta, u], axis=1)[:, self.cols] - self.m_in) / self.s_in
        zl = z / self.l
        K = self.os * np.exp(zl @ self.Xl.T - self.hX - 0.5 * (zl * zl).sum(1)[:, None])
        a0 = K @ self.Wa                                         # (N, k), a - y_mean
        k = self.Wa.shape[1]
        KW = (K[:, None, :] * self.Wa.T[None]).reshape(N * k, -1)
        dz = ((KW @ self.Xl).reshape(N, k, -1) - a0[:, :, None] * zl[:, None, :]) / self.l
        dz *= 1.0 / self.s_in                                    # d a / d (eta, u) columns
        a = a0 + self.y_mean
        F[:, self.vel] += T * a
        F[:, self.pos] += 0.5 * T * T * a
        J[:, self.vel[:, None], self.cols[None, :]] += T * dz
        J[:, self.pos[:, None], self.cols[None, :]] += 0.5 * T * T * dz
        return F, J


def _velocity_pairs(lay):
    """The GP model's velocity-like states and the positions they move (in its order: climb
    rate, pixel rates, Euler rates; height, pixels, Euler angles)."""
    vel = [lay.h_dot] + list(range(lay.r_dot.start, lay.r_dot.stop)) + \
        list(range(lay.euler_rates.start, lay.euler_rates.stop))
    pos = [lay.h] + list(range(lay.r.start, lay.r.stop)) + \
        list(range(lay.euler.start, lay.euler.stop))
    return vel, pos


def _kernel_for(model, T_s: float):
    from ...learn.flow import DataDrivenNet, PINN
    from ...learn.gp import GPModel
    from ...learn.knode import KNODE

    if not getattr(model, "fitted", False):
        return None
    if isinstance(model, GPModel):
        return _GPKernel(model, T_s)
    lib, dgemm = _kernel_lib(), _dgemm()
    if lib is None or dgemm is None:
        return None
    if isinstance(model, (PINN, DataDrivenNet)):
        if getattr(model.config, "features", "raw") != "raw":
            return _FeatureFlowNetKernel(model, T_s, lib, dgemm)
        return _FlowNetKernel(model, T_s, lib, dgemm)
    if isinstance(model, KNODE):
        return _KNODEKernel(model, T_s, lib, dgemm)
    return None


def check_kernel(kernel, model, T_s: float, seed: int = 0, n: int = 3) -> float:
    """The largest mismatch of a kernel against the model itself at ``n`` seeded states near
    hover: ``F`` against ``model.step`` (relative to ``1 + |F|``), ``J`` against the model's
    own closed-form ``linearize`` where its class writes one (the flow nets), else against
    central differences of ``model.step`` with Richardson extrapolation (``(4 D(h/2) - D(h))
    / 3``, error ``O(h^4)``, ``h = 1e-4 (1 + |z|)``), relative to ``1 + |J|``."""
    from ...augmented import state_from_pose, square_marker_corners
    from ...learn.base import DiscreteModel
    from .problem import hover_input

    rng = np.random.default_rng(seed)
    pts = square_marker_corners()
    eta = np.stack([state_from_pose([*rng.uniform(-0.5, 0.5, 2), rng.uniform(2.0, 5.0)],
                                    [*rng.uniform(-0.5, 0.5, 2), 0.0],
                                    list(rng.uniform(-0.1, 0.1, 3)), [0.0, 0.0, 0.0], pts)
                    for _ in range(n)])
    u = hover_input() + rng.normal(0.0, 0.3, (n, model.n_inputs))
    F, J = kernel(np.ascontiguousarray(eta), np.ascontiguousarray(u))
    Fm = np.asarray(model.step(eta, u, T_s), dtype=float)
    err = float(np.max(np.abs(F - Fm) / (1.0 + np.abs(Fm))))
    if type(model).linearize is not DiscreteModel.linearize:
        A, B = model.linearize(eta, u, T_s)
        Jr = np.concatenate([A, B], axis=2)
    else:
        nx = eta.shape[1]
        z = np.concatenate([eta, u], axis=1)
        nz = z.shape[1]
        E = np.eye(nz)

        def central(h):                                      # h (n, nz)
            zp = (z[:, None, :] + h[:, :, None] * E[None]).reshape(-1, nz)
            zm = (z[:, None, :] - h[:, :, None] * E[None]).reshape(-1, nz)
            fp = np.asarray(model.step(zp[:, :nx], zp[:, nx:], T_s)).reshape(n, nz, nx)
            fm = np.asarray(model.step(zm[:, :nx], zm[:, nx:], T_s)).reshape(n, nz, nx)
            return ((fp - fm) / (2 * h[:, :, None])).transpose(0, 2, 1)

        h = 1e-4 * (1.0 + np.abs(z))
        Jr = (4.0 * central(0.5 * h) - central(h)) / 3.0
    return max(err, float(np.max(np.abs(J - Jr) / (1.0 + np.abs(Jr)))))


#: the largest :func:`check_kernel` mismatch a kernel may show (finite differences limit it)
KERNEL_CHECK_TOL = 1e-5


def model_kernel(model, T_s: float, strict: bool = False):
    """The ``"kernel"`` backend's ``(eta, u) -> (F, J)`` for a learned model (module
    docstring), checked against the model (:func:`check_kernel`); None for a model it does not
    know (or, unless ``strict``, one whose kernel does not match it: a warning says so)."""
    import warnings

    try:
        k = _kernel_for(model, float(T_s))
    except (AttributeError, ValueError, TypeError) as exc:     # a model whose form changed
        if strict:
            raise
        warnings.warn(f"no C kernel for {getattr(model, 'name', model)!r}: {exc}")
        return None
    if k is None:
        if strict:
            raise RuntimeError(f"no C kernel for {getattr(model, 'name', model)!r} (not a "
                               "fitted PINN, data-driven net, KNODE or GP model, or no "
                               "compiler / BLAS)")
        return None
    err = check_kernel(k, model, float(T_s))
    if not err <= KERNEL_CHECK_TOL:
        msg = (f"the C kernel of {getattr(model, 'name', model)!r} differs from the model by "
               f"{err:.2e} (relative): the model's form is not the one the kernel knows")
        if strict:
            raise RuntimeError(msg)
        warnings.warn(msg + "; using the next backend")
        return None
    return k
