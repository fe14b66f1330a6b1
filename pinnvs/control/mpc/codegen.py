"""The model's flow map and Jacobians for all stages in one call: compiled C, cached on disk.

:class:`StageDerivatives` turns a :class:`~pinnvs.learn.base.DiscreteModel` into one function
``(eta (N, nx), u (N, nu)) -> (F (N, nx), J (N, nx, nx+nu))`` with ``J = [dF/deta, dF/du]``:

* ``"compiled"``: the CasADi ``SX`` graph of ``F`` and its Jacobian is code-generated, built by
  the system C compiler (``cc -O2``, then ``-O1`` and ``-O0`` should the compiler fail on a
  large graph) into a shared library named by the SHA-256 of the generated source (so a
  changed model is a new library and the same model is compiled once), cached in
  ``$PINNVS_CACHE/mpc`` (default ``~/.cache/pinnvs/mpc``), written atomically, and loaded with
  ``casadi.external``;
* ``"casadi"``: the same graph run by CasADi's SX virtual machine (no compiler needed);
* ``"model"``: the model's own batched NumPy ``step`` and ``linearize`` (a learned model that
  writes its Jacobians in closed form from its weights, e.g. an MLP through BLAS, is faster
  this way than through any expression graph; an optional
  ``step_and_linearize(eta, u, T) -> (F, A, B)`` gives both in one pass); ``"auto"`` picks it when the model's class
  overrides :meth:`~pinnvs.learn.base.DiscreteModel.linearize`, else ``"compiled"`` when a
  C compiler builds the graph, else ``"casadi"``.

Either is mapped over the ``N`` stages inside CasADi (one call from Python per control step)
and called through ``Function.buffer()`` on NumPy memory (no array conversion: the notes
measured ~50 ns an element for a conversion).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["StageDerivatives", "cache_dir"]


def cache_dir() -> Path:
    """Where compiled model derivatives are kept: ``$PINNVS_CACHE/mpc`` or
    ``~/.cache/pinnvs/mpc``."""
    root = os.environ.get("PINNVS_CACHE") or os.path.join(os.path.expanduser("~"), ".cache",
                                                          "pinnvs")
    return Path(root) / "mpc"


def _compile(c_source: str, name: str,
             flag_sets=(("-O2",), ("-O1",), ("-O0",))) -> Path | None:
    """The shared library of ``c_source`` (cached by the hash of the source and the flags);
    the first flag set that builds wins; None without a compiler or if none builds."""
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    digest = hashlib.sha256((c_source + repr(flag_sets)).encode()).hexdigest()[:20]
    out_dir = cache_dir()
    lib = out_dir / f"{name}_{digest}.so"
    if lib.exists():
        return lib
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        return _build(cc, c_source, name, flag_sets, out_dir, lib)
    except OSError:                      # a read-only cache: the caller falls back
        return None


def _build(cc, c_source, name, flag_sets, out_dir: Path, lib: Path) -> Path | None:
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        src = Path(tmp) / f"{name}.c"
        src.write_text(c_source)
        tmp_lib = Path(tmp) / "lib.so"
        for flags in flag_sets:
            r = subprocess.run([cc, *flags, "-fPIC", "-shared", str(src), "-o", str(tmp_lib)],
                               capture_output=True)
            if r.returncode == 0:
                os.replace(tmp_lib, lib)     # atomic: a half-written library is never seen
                return lib
    return None


class StageDerivatives:
    """``F`` and ``J = [dF/deta, dF/du]`` of a model at ``N`` stages, one call (module doc).

    Args:
        model: a :class:`~pinnvs.learn.base.DiscreteModel`.
        T_s: step [s].
        backend: ``"compiled"``, ``"casadi"`` or ``"auto"`` (compiled when a C compiler is
            there and builds the graph, else casadi).

    Attributes:
        backend: the one in use; build_s: seconds spent generating/compiling (0 if cached).
    """

    def __init__(self, model, T_s: float, backend: str = "auto"):
        import casadi as ca
        import time

        from ...learn.base import DiscreteModel

        if backend not in ("auto", "compiled", "casadi", "model"):
            raise ValueError(f"backend must be 'auto', 'compiled', 'casadi' or 'model', got "
                             f"{backend!r}")
        self.model, self.T_s = model, float(T_s)
        nx, nu = model.layout.size, model.n_inputs
        self.nx, self.nu = nx, nu
        self._maps: dict[int, object] = {}
        own = type(model).linearize is not DiscreteModel.linearize
        if backend == "model" or (backend == "auto" and own):
            self.backend, self.build_s, self._stage = "model", 0.0, None
            return
        F = model.casadi_function(self.T_s)
        eta, u = ca.SX.sym("eta", nx), ca.SX.sym("u", nu)
        y = F(eta, u)
        if isinstance(y, (list, tuple)):
            y = y[0]
        JT = ca.densify(ca.jacobian(y, ca.vertcat(eta, u)).T)    # (nx+nu, nx): NumPy J rows
        name = "fj_" + "".join(c if c.isalnum() else "_" for c in model.name)
        fun = ca.Function(name, [eta, u], [y, JT], ["eta", "u"], ["F", "JT"])
        t0 = time.perf_counter()
        self.backend = "casadi"
        self._stage = fun
        if backend in ("auto", "compiled"):
            gen = ca.CodeGenerator(name + ".c", {"with_header": False})
            gen.add(fun)
            with tempfile.TemporaryDirectory() as tmp:
                gen.generate(tmp + os.sep)
                source = (Path(tmp) / (name + ".c")).read_text()
            lib = _compile(source, name)
            if lib is not None:
                self._stage = ca.external(name, str(lib))
                self.backend = "compiled"
            elif backend == "compiled":
                raise RuntimeError("no C compiler could build the model's derivatives; "
                                   "use backend='casadi'")
        self.build_s = time.perf_counter() - t0

    def _mapped(self, N: int):
        f = self._maps.get(N)
        if f is None:
            f = self._maps[N] = self._stage.map(N)
        return f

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
        Fo = np.empty((N, self.nx))
        Jo = np.empty((N, self.nx, self.nx + self.nu))
        buf, ev = self._mapped(N).buffer()
        buf.set_arg(0, memoryview(eta))
        buf.set_arg(1, memoryview(u))
        buf.set_res(0, memoryview(Fo))
        buf.set_res(1, memoryview(Jo))
        ev()
        return Fo, Jo
