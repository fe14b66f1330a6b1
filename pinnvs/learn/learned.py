"""What every learned model shares: checks of its data, ``predict`` / ``score``, ``save`` / ``load``
with code and data hashes, and the one-step loss that compares models.

The data a model learns from are the two sets of :mod:`pinnvs.learn.data` (or any objects with
the same fields, such as :mod:`pinnvs.learn.synthetic`'s):

* a *physics set* P (Eq. 16): ``T_s (Np,)`` [s], ``eta (Np, 4n+8)``, ``u (Np, 6)``,
  ``group (Np,)`` int, ``physics`` (one :class:`~pinnvs.learn.base.NominalADVSModel` a group),
  ``f_p (Np, 4n+8)`` or ``None`` (the paper's additive ``f_p`` sample);
* a *transition set* D (Eq. 18): ``T_s (Nr,)``, ``eta (Nr, 4n+8)``, ``u (Nr, 6)``,
  ``eta_next (Nr, 4n+8)``, ``source (Nr,)``, ``flight (Nr,)`` int.

A saved model is one ``.npz`` file: its arrays (weights, scalings) and a JSON header (class,
config, the SHA-256 of the code that defines it, :data:`CODE_FILES`, and of the data it was
fitted on). :meth:`LearnedModel.load` refuses a file whose code hash differs from the code
loaded now, or whose data hash differs from the data passed to it (:class:`StaleModelError`).
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from ..atomic import write_atomic
from .base import DiscreteModel
from .scoring import one_step_loss, open_loop_errors, rate_scale_of  # noqa: F401 (re-exported)

__all__ = ["LearnedModel", "StaleModelError", "CODE_FILES", "code_hash", "data_hash",
           "check_transition_set", "check_physics_set", "one_step_loss", "open_loop_errors",
           "rate_scale_of"]

_PKG = Path(__file__).resolve().parents[1]

#: the source files (relative to the ``pinnvs`` package) whose text a saved model's code hash
#: covers: the learned models, their training, and the physics they build on.
CODE_FILES = ("learn/base.py", "learn/learned.py", "learn/mlp.py", "learn/train.py",
              "learn/flow.py", "learn/knode.py", "learn/gp.py", "augmented.py", "nominal.py",
              "camera.py", "symbolic.py", "params.py", "frames.py")


class StaleModelError(ValueError):
    """A saved model was made by other code or on other data than the ones given now."""


def code_hash(files=None) -> str:
    """SHA-256 over the text of :data:`CODE_FILES` (paths relative to the package)."""
    h = hashlib.sha256()
    for rel in (CODE_FILES if files is None else files):
        p = Path(rel) if Path(rel).is_absolute() else _PKG / rel
        h.update(str(rel).encode())
        h.update(p.read_bytes() if p.exists() else b"<missing>")
    return h.hexdigest()


def _hash_array(h, a) -> None:
    a = np.ascontiguousarray(np.asarray(a))
    h.update(str(a.dtype).encode() + str(a.shape).encode())
    h.update(a.tobytes() if a.dtype != object else repr(a.tolist()).encode())


def data_hash(*sets) -> str:
    """SHA-256 over the arrays of the given physics / transition sets (``None`` skipped)."""
    h = hashlib.sha256()
    for s in sets:
        if s is None:
            h.update(b"<none>")
            continue
        for name in ("T_s", "eta", "u", "eta_next", "group", "f_p", "source", "flight"):
            if hasattr(s, name) and getattr(s, name) is not None:
                h.update(name.encode())
                _hash_array(h, getattr(s, name))
        if getattr(s, "physics", None) is not None:
            h.update(repr(tuple(s.physics)).encode())
            for m in s.physics:
                h.update(repr(getattr(m, "params", None)).encode())
    return h.hexdigest()


def _check_rows(name, T, eta, u, nx, extra=()):
    T = np.asarray(T, dtype=float)
    eta, u = np.asarray(eta, dtype=float), np.asarray(u, dtype=float)
    n = T.shape[0] if T.ndim else 0
    if T.ndim != 1 or n == 0:
        raise ValueError(f"{name}: T_s must be a non-empty 1-D array of steps [s], got shape "
                         f"{T.shape}")
    bad = np.flatnonzero(~(T > 0))
    if bad.size:
        raise ValueError(f"{name}: T_s must be > 0 s; row {bad[0]} has T_s = {T[bad[0]]!r}")
    for col, a, w in (("eta", eta, nx), ("u", u, 6)) + tuple(extra):
        a = np.asarray(a, dtype=float)
        if a.shape != (n, w):
            raise ValueError(f"{name}: {col} must have shape ({n}, {w}), got {a.shape}")
        rows = np.flatnonzero(~np.isfinite(a).all(axis=1))
        if rows.size:
            c = int(np.flatnonzero(~np.isfinite(a[rows[0]]))[0])
            raise ValueError(f"{name}: {col} is not finite at row {rows[0]}, column {c}")


def check_transition_set(D, nx: int) -> None:
    """Raise ``ValueError`` naming the field, row and unit when ``D`` is not a usable D."""
    if D is None:
        raise ValueError("no transition set D given (N_r = 0)")
    _check_rows("transition set D", D.T_s, D.eta, D.u, nx, (("eta_next", D.eta_next, nx),))


def check_physics_set(P, nx: int) -> None:
    """Raise ``ValueError`` when ``P`` is not a usable physics set."""
    if P is None:
        raise ValueError("no physics set P given (N_p = 0)")
    extra = () if getattr(P, "f_p", None) is None else (("f_p", P.f_p, nx),)
    _check_rows("physics set P", P.T_s, P.eta, P.u, nx, extra)
    g = np.asarray(P.group)
    if g.shape != np.asarray(P.T_s).shape or g.min() < 0 or g.max() >= len(P.physics):
        raise ValueError(f"physics set P: group must index its {len(P.physics)} physics "
                         f"models, one per row")


_REGISTRY: dict[str, type] = {}


class LearnedModel(DiscreteModel):
    """A :class:`~pinnvs.learn.base.DiscreteModel` that learns: ``fit``, ``predict``, ``score``,
    ``save`` / ``load``, and the diagnosis adapter.

    Subclasses implement ``fit``, ``step``, and ``_arrays() -> dict`` / ``_meta() -> dict`` and
    ``_restore(arrays, meta)`` for persistence; they set ``config`` (a dataclass with
    ``to_dict`` / ``from_dict``) and, after ``fit``, ``history`` and ``data_hash``.
    """

    config = None
    fitted: bool = False
    data_hash: str | None = None
    history = None

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        _REGISTRY[cls.__name__] = cls

    # --- CasADi, cached per instance (a refit or a load starts afresh) ---------------------
    def _cache(self) -> dict:
        return self.__dict__.setdefault("_casadi_cache", {})

    def _fitted_now(self) -> None:
        """Mark the model fitted and drop every cached CasADi function of the old weights."""
        self.fitted = True
        self.__dict__.pop("_casadi_cache", None)

    def casadi_function(self, T: float):
        self._require_fitted()
        key = ("F", float(T))
        if key not in self._cache():
            self._cache()[key] = self._build_casadi_function(float(T))
        return self._cache()[key]

    def _jacobian_function(self, T: float):
        from .base import jacobian_function_of

        key = ("J", float(T))
        if key not in self._cache():
            self._cache()[key] = jacobian_function_of(self.casadi_function(T), self)
        return self._cache()[key]

    # --- prediction ------------------------------------------------------------------------
    def _require_fitted(self):
        if not self.fitted:
            raise RuntimeError(f"{self.name}: call fit(...) (or load a saved model) first")

    # --- persistence ----------------------------------------------------------------------
    def save(self, path) -> Path:
        """Write weights, config, code and data hashes to ``path`` (``.npz``), atomically."""
        self._require_fitted()
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        meta = {"class": type(self).__name__, "config": self.config.to_dict(),
                "code_hash": code_hash(), "data_hash": self.data_hash,
                "history": None if self.history is None else self.history.to_dict(),
                "model": self._meta()}
        arrays = {k: np.asarray(v) for k, v in self._arrays().items()}
        path.parent.mkdir(parents=True, exist_ok=True)
        return write_atomic(path, lambda tmp: np.savez(
            tmp, __meta__=np.asarray(json.dumps(meta)), **arrays), suffix=".tmp.npz")

    @classmethod
    def load(cls, path, data=(), check_code: bool = True) -> "LearnedModel":
        """Read a model written by :meth:`save`.

        Args:
            path: the ``.npz`` file.
            data: the sets it must have been fitted on (a tuple, in the order of the model's
                ``fit``: ``(D,)`` or ``(P, D)``); ``()`` skips the data check.
            check_code: refuse a model made by other code (default).
        Raises:
            StaleModelError: the code (or data) hash differs from the saved one.
        """
        path = Path(path)
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["__meta__"]))
            arrays = {k: z[k] for k in z.files if k != "__meta__"}
        klass = _REGISTRY.get(meta["class"])
        if klass is None or not issubclass(klass, cls):
            raise ValueError(f"{path}: holds a {meta['class']}, not a {cls.__name__}")
        if check_code and meta["code_hash"] != code_hash():
            raise StaleModelError(
                f"{path}: saved by other code (code hash {meta['code_hash'][:12]} != current "
                f"{code_hash()[:12]}; files {', '.join(CODE_FILES)}): refit it")
        if data != () and data is not None:
            sets = data if isinstance(data, tuple) else (data,)
            now = data_hash(*sets)
            if meta["data_hash"] != now:
                raise StaleModelError(
                    f"{path}: fitted on other data (data hash {str(meta['data_hash'])[:12]} != "
                    f"{now[:12]} of the sets given): refit it")
        from .train import TrainHistory

        model = klass(klass.config_class.from_dict(meta["config"]))
        model._restore(arrays, meta["model"])
        model.data_hash = meta["data_hash"]
        model.history = None if meta["history"] is None else TrainHistory.from_dict(meta["history"])
        model._fitted_now()
        return model

    def _arrays(self) -> dict:
        raise NotImplementedError

    def _meta(self) -> dict:
        return {}

    def _restore(self, arrays: dict, meta: dict) -> None:
        raise NotImplementedError

    # --- diagnosis -------------------------------------------------------------------------
    def as_diagnosis_model(self, **kw):
        """This model as a :class:`pinnvs.diagnose.models.Model` (see
        :class:`pinnvs.learn.diagnosis.DiagnosisAdapter`)."""
        from .diagnosis import DiagnosisAdapter

        return DiagnosisAdapter(self, **kw)

    # models are cached per (model, T): identity hashing, as in the base class
    __hash__ = object.__hash__
