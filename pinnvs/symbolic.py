"""Array backends and exact symbolic algebra for the models.

Two tools live here:

* **One definition, three backends.** The model equations (:mod:`pinnvs.nominal`,
  :mod:`pinnvs.camera`, :mod:`pinnvs.augmented`) are written once, as plain arithmetic on
  *components* (``x[..., 0]``, ``x[..., 1]``, ...). :func:`backend_of` picks the functions that
  arithmetic needs (``sin``, ``cos``, ``stack``, ...) for NumPy arrays, CasADi ``SX``/``MX``/``DM``
  or torch tensors, so the same code builds a NumPy result, a CasADi expression graph (the
  NMPC's model) and a differentiable torch batch (the PINN's physics loss).

  Shape convention: NumPy and torch states are ``(..., n)`` (a leading batch is allowed);
  CasADi states are column vectors ``(n, 1)``.

* **Exact comparison of rational expressions.** :class:`Laurent` is a Laurent polynomial with
  exact rational coefficients (``Fraction``) in named variables; :func:`laurent_from_casadi`
  expands a CasADi ``SX`` expression into one. Two expressions are equal exactly when their
  difference expands to the empty polynomial, which is how the printed entries of the paper's
  Eq. 7 are compared with the derived ones (:mod:`pinnvs.camera`).

>>> import casadi as ca
>>> u, f = ca.SX.sym("u"), ca.SX.sym("f")
>>> str(laurent_from_casadi((u + f) ** 2 / f - f, ("u", "f")))
'u**2/f + 2*u'
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
import math
from typing import Any, Callable, Sequence

import numpy as np

__all__ = ["Backend", "backend_of", "NUMPY", "Laurent", "laurent_from_casadi"]


# --- array backends ------------------------------------------------------------------------
@dataclass(frozen=True)
class Backend:
    """The handful of array functions the model equations need, for one array library.

    Attributes:
        name: ``"numpy"``, ``"casadi"`` or ``"torch"``.
        sin, cos, tan, sqrt, atan2: elementwise functions.
        stack: list of components -> array, components along the last axis (a CasADi column).
        split: array -> list of its components along the last axis (CasADi: its elements).
        tanh, exp: elementwise functions (the learned models' networks and kernels).
        linear: ``linear(x, W, b)`` is ``W x + b`` on the last axis: ``x (..., n)`` with a
            NumPy ``W (m, n)`` gives ``(..., m)`` (CasADi: a column ``(m, 1)``); a 1-D ``W (n,)``
            is a diagonal, ``W * x + b`` elementwise; ``b`` ``(m,)`` or ``None``. ``W`` and ``b``
            are NumPy arrays (or, in torch, tensors: the trainable weights).
        concat: list of arrays -> one array, joined along the last axis (CasADi: ``vertcat``).
    """

    name: str
    sin: Callable
    cos: Callable
    tan: Callable
    sqrt: Callable
    atan2: Callable
    stack: Callable[[Sequence[Any]], Any]
    split: Callable[[Any], list]
    tanh: Callable | None = None
    exp: Callable | None = None
    linear: Callable | None = None
    concat: Callable[[Sequence[Any]], Any] | None = None


def _np_split(x):
    x = np.asarray(x, dtype=float)
    return [x[..., i] for i in range(x.shape[-1])]


def _np_stack(parts):
    arrays = np.broadcast_arrays(*[np.asarray(p, dtype=float) for p in parts])
    return np.stack(arrays, axis=-1)


def _np_linear(x, W, b=None):
    x = np.asarray(x, dtype=float)
    W = np.asarray(W, dtype=float)
    y = x * W if W.ndim == 1 else x @ W.T
    return y if b is None else y + np.asarray(b, dtype=float)


def _np_concat(parts):
    arrays = [np.asarray(p, dtype=float) for p in parts]
    lead = np.broadcast_shapes(*[a.shape[:-1] for a in arrays])
    return np.concatenate([np.broadcast_to(a, lead + a.shape[-1:]) for a in arrays], axis=-1)


NUMPY = Backend("numpy", np.sin, np.cos, np.tan, np.sqrt, np.arctan2, _np_stack, _np_split,
                tanh=np.tanh, exp=np.exp, linear=_np_linear, concat=_np_concat)


def _casadi_backend():
    import casadi as ca

    def split(x):
        x = ca.vec(x) if not isinstance(x, (list, tuple)) else ca.vertcat(*x)
        return [x[i] for i in range(x.shape[0])]

    def linear(x, W, b=None):
        W = np.asarray(W, dtype=float)
        y = x * ca.DM(W) if W.ndim == 1 else ca.mtimes(ca.DM(W), x)
        return y if b is None else y + ca.DM(np.asarray(b, dtype=float))

    return Backend("casadi", ca.sin, ca.cos, ca.tan, ca.sqrt, ca.atan2,
                   lambda parts: ca.vertcat(*parts), split,
                   tanh=ca.tanh, exp=ca.exp, linear=linear,
                   concat=lambda parts: ca.vertcat(*parts))


def _torch_backend():
    import torch

    def stack(parts):
        ref = next((p for p in parts if isinstance(p, torch.Tensor)), None)
        if ref is None:
            return torch.tensor([float(p) for p in parts])
        tensors = [p if isinstance(p, torch.Tensor) else torch.full_like(ref, float(p))
                   for p in parts]
        tensors = torch.broadcast_tensors(*tensors)
        return torch.stack(tensors, dim=-1)

    def atan2(y, x):
        return torch.atan2(torch.as_tensor(y), torch.as_tensor(x))

    def as_like(a, x):
        return a.to(x.dtype) if isinstance(a, torch.Tensor) else torch.as_tensor(
            np.asarray(a, dtype=float), dtype=x.dtype, device=x.device)

    def linear(x, W, b=None):
        W = as_like(W, x)
        y = x * W if W.ndim == 1 else x @ W.T
        return y if b is None else y + as_like(b, x)

    def concat(parts):
        ref = next(p for p in parts if isinstance(p, torch.Tensor))
        tensors = [p if isinstance(p, torch.Tensor) else as_like(p, ref) for p in parts]
        lead = torch.broadcast_shapes(*[t.shape[:-1] for t in tensors])
        return torch.cat([t.expand(*lead, t.shape[-1]) for t in tensors], dim=-1)

    return Backend("torch", torch.sin, torch.cos, torch.tan, torch.sqrt, atan2, stack,
                   lambda x: list(torch.unbind(x, dim=-1)),
                   tanh=torch.tanh, exp=torch.exp, linear=linear, concat=concat)


_BACKENDS: dict[str, Backend] = {"numpy": NUMPY}


def backend_of(*arrays) -> Backend:
    """The :class:`Backend` for the given arrays: CasADi if any is a CasADi type, torch if any
    is a ``torch.Tensor``, NumPy otherwise. Mixing CasADi and torch is an error."""
    kinds = set()
    for a in arrays:
        mod = type(a).__module__.split(".")[0]
        if mod == "casadi":
            kinds.add("casadi")
        elif mod == "torch":
            kinds.add("torch")
    if len(kinds) > 1:
        raise TypeError(f"cannot mix CasADi and torch inputs (got {sorted(kinds)})")
    kind = kinds.pop() if kinds else "numpy"
    if kind not in _BACKENDS:
        _BACKENDS[kind] = _casadi_backend() if kind == "casadi" else _torch_backend()
    return _BACKENDS[kind]


# --- exact Laurent polynomials -------------------------------------------------------------
class Laurent:
    """A Laurent polynomial ``sum_k c_k prod_j x_j**e_kj`` with exact rational ``c_k``.

    ``terms`` maps an exponent tuple (one integer per variable, negative allowed) to a
    ``Fraction``; zero coefficients are never stored, so the zero polynomial has no terms.
    Supports ``+ - *``, integer powers, and division by a *monomial* (or a number).
    """

    __slots__ = ("variables", "terms")

    def __init__(self, variables: Sequence[str], terms: dict | None = None):
        self.variables = tuple(variables)
        self.terms = {k: Fraction(c) for k, c in (terms or {}).items() if c != 0}

    # constructors
    @classmethod
    def constant(cls, variables, c) -> "Laurent":
        return cls(variables, {(0,) * len(variables): Fraction(c)})

    @classmethod
    def variable(cls, variables, name: str) -> "Laurent":
        e = [0] * len(variables)
        e[list(variables).index(name)] = 1
        return cls(variables, {tuple(e): Fraction(1)})

    def _coerce(self, other) -> "Laurent":
        if isinstance(other, Laurent):
            if other.variables != self.variables:
                raise ValueError(f"variables differ: {self.variables} vs {other.variables}")
            return other
        return Laurent.constant(self.variables, Fraction(other))

    # arithmetic
    def __add__(self, other):
        other = self._coerce(other)
        t = dict(self.terms)
        for k, c in other.terms.items():
            t[k] = t.get(k, Fraction(0)) + c
        return Laurent(self.variables, t)

    __radd__ = __add__

    def __neg__(self):
        return Laurent(self.variables, {k: -c for k, c in self.terms.items()})

    def __sub__(self, other):
        return self + (-self._coerce(other))

    def __rsub__(self, other):
        return self._coerce(other) - self

    def __mul__(self, other):
        other = self._coerce(other)
        t: dict = {}
        for k1, c1 in self.terms.items():
            for k2, c2 in other.terms.items():
                k = tuple(a + b for a, b in zip(k1, k2))
                t[k] = t.get(k, Fraction(0)) + c1 * c2
        return Laurent(self.variables, t)

    __rmul__ = __mul__

    def __pow__(self, n: int):
        if int(n) != n:
            raise ValueError(f"only integer powers of a Laurent polynomial, got {n}")
        n = int(n)
        if n < 0:
            return Laurent.constant(self.variables, 1) / (self ** -n)
        out = Laurent.constant(self.variables, 1)
        for _ in range(n):
            out = out * self
        return out

    def __truediv__(self, other):
        other = self._coerce(other)
        if len(other.terms) != 1:
            raise ValueError(f"division by a non-monomial ({other}) leaves Laurent polynomials")
        (k2, c2), = other.terms.items()
        return Laurent(self.variables, {tuple(a - b for a, b in zip(k1, k2)): c1 / c2
                                        for k1, c1 in self.terms.items()})

    def __rtruediv__(self, other):
        return self._coerce(other) / self

    # comparison and display
    def is_zero(self) -> bool:
        return not self.terms

    def __eq__(self, other):
        try:
            return (self - other).is_zero()
        except (TypeError, ValueError):
            return NotImplemented

    def __hash__(self):
        return hash((self.variables, frozenset(self.terms.items())))

    def _sort_key(self, k):
        return (-sum(abs(e) for e in k), tuple(-e for e in k))

    def _monomial_str(self, k, c: Fraction) -> str:
        num = [f"{n}**{e}" if e > 1 else n for n, e in zip(self.variables, k) if e > 0]
        den = [f"{n}**{-e}" if e < -1 else n for n, e in zip(self.variables, k) if e < 0]
        p, q = abs(c.numerator), c.denominator
        if p != 1 or not num:
            num.insert(0, str(p))
        if q != 1:
            den.insert(0, str(q))
        s = "*".join(num)
        if den:
            s += "/" + (den[0] if len(den) == 1 else "(" + "*".join(den) + ")")
        return s

    def __str__(self) -> str:
        if not self.terms:
            return "0"
        parts = []
        for i, k in enumerate(sorted(self.terms, key=self._sort_key)):
            c = self.terms[k]
            m = self._monomial_str(k, c)
            if i == 0:
                parts.append(("-" if c < 0 else "") + m)
            else:
                parts.append(("- " if c < 0 else "+ ") + m)
        return " ".join(parts)

    def __repr__(self) -> str:
        return f"Laurent({self})"

    def evaluate(self, **values) -> float:
        """Numerical value at the given variable values."""
        return float(sum(float(c) * math.prod(values[n] ** e for n, e in zip(self.variables, k))
                         for k, c in self.terms.items()))


def laurent_from_casadi(expr, variables: Sequence[str]) -> Laurent:
    """Expand a scalar CasADi ``SX`` expression into an exact :class:`Laurent` polynomial.

    Works for expressions built from the named symbols, constants, ``+ - * /`` (division by
    monomials only), ``sq`` and integer powers; anything else (``sin``, division by a sum, ...)
    raises ``ValueError`` naming the operation. Constants are converted exactly (binary
    floats such as 0.5 or 3 are exact rationals).
    """
    import casadi as ca

    variables = tuple(variables)
    cache: dict = {}

    def conv(e) -> Laurent:
        key = e.element_hash() if hasattr(e, "element_hash") else None
        if key is not None and key in cache:
            return cache[key]
        op = e.op()
        if e.is_constant():
            out = Laurent.constant(variables, Fraction(float(e)))
        elif e.is_symbolic():
            if e.name() not in variables:
                raise ValueError(f"symbol {e.name()!r} is not one of {variables}")
            out = Laurent.variable(variables, e.name())
        elif op == ca.OP_ADD:
            out = conv(e.dep(0)) + conv(e.dep(1))
        elif op == ca.OP_SUB:
            out = conv(e.dep(0)) - conv(e.dep(1))
        elif op == ca.OP_MUL:
            out = conv(e.dep(0)) * conv(e.dep(1))
        elif op == ca.OP_DIV:
            out = conv(e.dep(0)) / conv(e.dep(1))
        elif op == ca.OP_NEG:
            out = -conv(e.dep(0))
        elif op == ca.OP_SQ:
            a = conv(e.dep(0))
            out = a * a
        elif op == ca.OP_TWICE:
            out = conv(e.dep(0)) * 2
        elif op == ca.OP_INV:
            out = Laurent.constant(variables, 1) / conv(e.dep(0))
        elif op in (ca.OP_CONSTPOW, ca.OP_POW) and e.dep(1).is_constant():
            out = conv(e.dep(0)) ** float(e.dep(1))
        else:
            raise ValueError(f"cannot expand CasADi operation {op} in {e} into a Laurent "
                             "polynomial")
        if key is not None:
            cache[key] = out
        return out

    if hasattr(expr, "shape") and expr.shape != (1, 1):
        raise ValueError(f"expected a scalar expression, got shape {expr.shape}")
    return conv(ca.SX(expr))


# --- integration ---------------------------------------------------------------------------
def rk4(rhs: Callable, x, u, T: float, steps: int = 1):
    """Classical 4th-order Runge-Kutta over ``T`` [s] in ``steps`` equal steps, ``u`` held.

    ``rhs(x, u) -> x_dot`` may be any backend's function (NumPy, CasADi, torch); so is the
    result. The local error per step is O(h^5), the global error O(h^4), ``h = T / steps``.
    """
    if steps < 1 or int(steps) != steps:
        raise ValueError(f"steps must be a positive integer, got {steps}")
    h = T / steps
    for _ in range(int(steps)):
        k1 = rhs(x, u)
        k2 = rhs(x + 0.5 * h * k1, u)
        k3 = rhs(x + 0.5 * h * k2, u)
        k4 = rhs(x + h * k3, u)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


__all__.append("rk4")


# --- nested-list linear algebra, any backend (components may be floats, SX, tensors, arrays) --
def matvec(M, x):
    """``M x`` for a nested-list matrix and a list of components."""
    return [sum(M[i][k] * x[k] for k in range(len(x))) for i in range(len(M))]


def matmul(A, B):
    """``A B`` for nested-list matrices."""
    return [[sum(A[i][k] * B[k][j] for k in range(len(B))) for j in range(len(B[0]))]
            for i in range(len(A))]


def transpose(M):
    """``M^T`` of a nested-list matrix."""
    return [list(r) for r in zip(*M)]


def cross(a, b):
    """``a x b`` of two 3-component lists."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


__all__ += ["matvec", "matmul", "transpose", "cross"]
