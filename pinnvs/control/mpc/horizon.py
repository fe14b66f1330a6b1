"""The adaptive prediction horizon of the monotonically weighted NMPC (Eqs. 22-23, Remark 2).

After each solve the controller hands the solve's optimal cost ``J*[k]`` to
:meth:`AdaptiveHorizon.update`, which returns the horizon ``T_{k+1}`` [steps] for the next solve:

* **Eq. 22**, :func:`contraction_factor`: ``kappa_f = (J*[k-1] - J*[k]) / J*[k-1]``; positive
  when the optimal cost contracted, negative when it grew.
* **Eq. 23**: keep ``T`` while ``kappa_min < kappa_f < kappa_max``; one step *shorter* when the
  cost contracts faster than ``kappa_max`` (there is horizon to spare), one step *longer* when it
  contracts slower than ``kappa_min`` or grows (the horizon is too short to pull the state in).
* **Remark 2**: ``T_1 = T_2 = n_init``; the first contraction factor is the one of ``k = 2`` and
  the first possible change is ``T_3``.

What Eq. 23 leaves undefined, decided here (the book's stability chapter gives the reasons):

* ``kappa_f`` **exactly on a bound** (``kappa_f == kappa_min`` or ``== kappa_max``): the horizon is
  kept; the unchanged band is the closed interval ``[kappa_min, kappa_max]``, so every real
  ``kappa_f`` falls in exactly one branch.
* ``kappa_f > kappa_max`` **at** ``T_k = T_min`` (and ``kappa_f < kappa_min`` at ``T_max``): no
  branch of Eq. 23 applies as printed; the horizon stays on its bound (``"held_at_min"`` /
  ``"held_at_max"`` in the history).
* **the equilibrium**, ``J*[k-1] = 0``: Eq. 22 divides by zero. ``J*[k-1] = J*[k] = 0`` (resting
  at the target) gives ``kappa_f = NaN`` and the horizon is kept (``"equilibrium"``);
  ``J*[k-1] = 0 < J*[k]`` (pushed off the target) gives ``kappa_f = -inf``, an expansion, and the
  horizon grows.
* **a failed solve** (``J*`` NaN or infinite, e.g. the controller fell back to a shifted plan): the
  horizon is kept, ``kappa_f = NaN``, and the contraction factor restarts as in Remark 2 (the next
  valid cost has no predecessor to be compared with).
* ``J* < 0`` cannot come from Eq. 20 (a weighted sum of squares); it raises ``ValueError``.

Note that ``J*[k-1]`` and ``J*[k]`` are costs over *different* horizons after a change (Eq. 22 as
printed compares them all the same); :attr:`AdaptiveHorizon.history` keeps the horizon each cost
was computed with, so that an analysis can tell the two apart.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["contraction_factor", "AdaptiveHorizon", "HorizonStep", "BRANCHES"]

#: the branch of Eq. 23 a step took (``HorizonStep.branch``)
BRANCHES = ("start", "keep", "shorten", "lengthen", "held_at_min", "held_at_max",
            "equilibrium", "failed")


def _check_cost(name: str, J: float) -> float:
    J = float(J)
    if J < 0.0:
        raise ValueError(f"{name} = {J!r} < 0: an optimal cost of Eq. 20 is a weighted sum of "
                         "squares and cannot be negative (solver or cost bug?)")
    return J


def contraction_factor(J_prev: float, J_now: float) -> float:
    """The contraction factor of Eq. 22, ``kappa_f = (J_prev - J_now) / J_prev``.

    Args:
        J_prev: optimal cost of the previous solve, ``J*[k-1] >= 0`` (dimensionless, Eq. 20).
        J_now: optimal cost of this solve, ``J*[k] >= 0``.

    Returns:
        ``kappa_f`` (``<= 1``): positive for a contraction, negative for an expansion;
        ``NaN`` when ``J_prev = J_now = 0`` (at the equilibrium) and ``-inf`` when
        ``J_prev = 0 < J_now``. NaN in, NaN out.

    Raises:
        ValueError: a negative cost.

    >>> contraction_factor(2.0, 1.5)
    0.25
    >>> contraction_factor(1.0, 1.2)   # the cost grew: negative
    -0.19999999999999996
    >>> contraction_factor(0.0, 0.0)
    nan
    """
    J_prev, J_now = _check_cost("J_prev", J_prev), _check_cost("J_now", J_now)
    if math.isnan(J_prev) or math.isnan(J_now):
        return math.nan
    if J_prev == 0.0:
        return math.nan if J_now == 0.0 else -math.inf
    if math.isinf(J_prev):
        return math.nan
    return (J_prev - J_now) / J_prev


@dataclass(frozen=True)
class HorizonStep:
    """One call of :meth:`AdaptiveHorizon.update` (one solve).

    Attributes:
        k: the solve's index, 1-based as in Remark 2.
        n_used: horizon that solve used, ``T_k`` [steps].
        J_star: its optimal cost (NaN: a failed solve).
        kappa: ``kappa_f`` at ``k`` (Eq. 22; NaN at ``k = 1`` and after a failed solve).
        n_next: horizon for the next solve, ``T_{k+1}`` [steps].
        branch: which case of Eq. 23 gave ``n_next`` (one of :data:`BRANCHES`).
    """

    k: int
    n_used: int
    J_star: float
    kappa: float
    n_next: int
    branch: str


@dataclass
class AdaptiveHorizon:
    """The horizon rule of Eq. 23 with Remark 2's start.

    Args:
        n_min, n_max: ``T_min``, ``T_max`` [steps], ``1 <= n_min <= n_max``.
        n_init: ``T_1 = T_2`` [steps], within ``[n_min, n_max]``.
        kappa_min, kappa_max: the band of Eq. 23, ``kappa_min < kappa_max`` (both finite).

    Attributes:
        n: the current horizon [steps]: the one the next solve should use.
        kappa: the last contraction factor (Eq. 22); NaN before ``k = 2``.
        k: solves seen since :meth:`reset`.
        history: one :class:`HorizonStep` per :meth:`update` (see :meth:`history_arrays`).

    >>> h = AdaptiveHorizon(n_min=5, n_max=30, n_init=10, kappa_min=0.02, kappa_max=0.2)
    >>> [h.update(J) for J in (100.0, 60.0, 59.0, 58.9)]   # 0.4 -> shorter, 0.017 -> longer
    [10, 9, 10, 11]
    """

    n_min: int
    n_max: int
    n_init: int
    kappa_min: float
    kappa_max: float
    n: int = field(init=False)
    kappa: float = field(init=False)
    k: int = field(init=False)
    history: list = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("n_min", "n_max", "n_init"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise TypeError(f"{name} must be an integer number of steps, got {v!r}")
            setattr(self, name, int(v))
        if self.n_min < 1:
            raise ValueError(f"n_min (T_min) must be >= 1 step, got {self.n_min}")
        if self.n_min > self.n_max:
            raise ValueError(f"n_min (T_min = {self.n_min}) > n_max (T_max = {self.n_max})")
        if not self.n_min <= self.n_init <= self.n_max:
            raise ValueError(f"n_init = {self.n_init} outside [n_min, n_max] = "
                             f"[{self.n_min}, {self.n_max}]")
        self.kappa_min, self.kappa_max = float(self.kappa_min), float(self.kappa_max)
        if not (math.isfinite(self.kappa_min) and math.isfinite(self.kappa_max)):
            raise ValueError(f"kappa_min, kappa_max must be finite, got "
                             f"{self.kappa_min!r}, {self.kappa_max!r}")
        if self.kappa_min >= self.kappa_max:
            raise ValueError(f"kappa_min = {self.kappa_min} must be < kappa_max = "
                             f"{self.kappa_max} (Eq. 23's band)")
        self.reset()

    def reset(self) -> None:
        """Back to ``k = 0``: ``n = n_init``, ``kappa = NaN``, history cleared."""
        self.n = self.n_init
        self.kappa = math.nan
        self.k = 0
        self.history = []
        self._J_prev = math.nan

    def branch_for(self, kappa: float) -> str:
        """Which case of Eq. 23 a contraction factor selects at the current horizon."""
        if math.isnan(kappa):
            return "equilibrium"
        if kappa > self.kappa_max:
            return "shorten" if self.n > self.n_min else "held_at_min"
        if kappa < self.kappa_min:
            return "lengthen" if self.n < self.n_max else "held_at_max"
        return "keep"

    def update(self, J_star: float) -> int:
        """Record the optimal cost of the solve just made; return the horizon for the next one.

        Args:
            J_star: that solve's optimal cost ``J*[k]`` (Eq. 20, ``>= 0``); NaN or inf for a
                failed solve.

        Returns:
            ``T_{k+1}`` [steps], also left in :attr:`n`.
        """
        J = _check_cost("J_star", J_star)
        self.k += 1
        n_used = self.n
        if not math.isfinite(J):
            branch, kappa = "failed", math.nan
            self._J_prev = math.nan          # Remark 2 again: two valid costs before a change
        elif math.isnan(self._J_prev):
            branch, kappa = "start", math.nan
            self._J_prev = J
        else:
            kappa = contraction_factor(self._J_prev, J)
            branch = self.branch_for(kappa)
            self._J_prev = J
        if branch == "shorten":
            self.n -= 1
        elif branch == "lengthen":
            self.n += 1
        self.kappa = kappa
        self.history.append(HorizonStep(self.k, n_used, J, kappa, self.n, branch))
        return self.n

    def history_arrays(self) -> dict[str, np.ndarray]:
        """The history as arrays for plotting: ``k``, ``n_used``, ``J_star``, ``kappa``,
        ``n_next`` (one entry per solve) and ``branch`` (strings)."""
        cols = ("k", "n_used", "J_star", "kappa", "n_next", "branch")
        out = {c: np.array([getattr(s, c) for s in self.history]) for c in cols}
        for c in ("k", "n_used", "n_next"):
            out[c] = out[c].astype(int)
        for c in ("J_star", "kappa"):
            out[c] = out[c].astype(float)
        return out
