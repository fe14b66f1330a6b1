"""Fig. 7's data factor K: how much more data the data-driven net needs to match the PINN.

Section VI-F: the PINN is trained on ``N_p + N_r = 4000`` points and "assumed to remain
unchanged"; the data-driven network of [24] is retrained on more data until its %DTW is that of
the PINN; ``K`` is the percentage increase of its data, ``K = 100 (N* / 4000 - 1)``.

:func:`data_factor` finds ``N*`` for one cell (trajectory, speed, radius) by doubling ``N`` from
``n0`` until the target is met, then bisecting between the last failing and the first meeting
size on a logarithmic scale until they are within ``rel_tol`` of each other. It assumes that the
%DTW falls with ``N``; measured %DTW is noisy (a flight per size and seed), so a size is judged
by the mean over the seeds the caller averages inside ``percent_at``, and the result is the
first size found to meet the target (an upper end of the bracket).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

__all__ = ["DataFactor", "DataFactorSearch", "data_factor"]


@dataclass(frozen=True)
class DataFactor:
    """The result of :func:`data_factor`.

    Attributes:
        K_percent: ``100 (n_star / n0 - 1)`` [%]; ``inf`` if not reached by ``n_max``.
        n_star: the smallest size found to meet the target (``None``: not reached).
        evaluations: ``[(N, %DTW), ...]`` in the order tried.
    """

    K_percent: float
    n_star: int | None
    evaluations: list[tuple[int, float]] = field(default_factory=list)


class DataFactorSearch:
    """:func:`data_factor`'s search as a stepper, so that many cells can advance together
    (one sweep of flights per round): ``next_n()`` is the size to evaluate next (``None``:
    done), ``tell(n, percent)`` its %DTW, ``result()`` the :class:`DataFactor`."""

    def __init__(self, target_percent: float, n0: int = 4000, n_max: int = 64000,
                 rel_tol: float = 0.05):
        if not (n0 >= 1 and n_max >= n0):
            raise ValueError(f"need 1 <= n0 <= n_max, got n0={n0}, n_max={n_max}")
        if not (rel_tol > 0):
            raise ValueError(f"rel_tol must be > 0, got {rel_tol}")
        if not math.isfinite(target_percent):
            raise ValueError(f"target_percent must be finite, got {target_percent}")
        self.target, self.n0, self.n_max, self.rel_tol = target_percent, n0, n_max, rel_tol
        self.evaluations: list[tuple[int, float]] = []
        self.lo: int | None = None          # largest size known to fail
        self.hi: int | None = None          # smallest size known to meet the target
        self._next: int | None = n0
        self._done = False

    def next_n(self) -> int | None:
        return None if self._done else self._next

    def tell(self, n: int, percent: float) -> None:
        if self._done or n != self._next:
            raise ValueError(f"expected a result for N = {self._next}, got N = {n}")
        self.evaluations.append((n, float(percent)))
        if percent <= self.target:
            self.hi = n
        else:
            self.lo = n
        if self.hi == self.n0 or (self.hi is None and self.lo >= self.n_max):
            self._done = True
        elif self.hi is None:                       # still growing
            self._next = min(2 * self.lo, self.n_max)
        elif self.hi / self.lo - 1.0 <= self.rel_tol:
            self._done = True
        else:
            mid = int(round(math.sqrt(self.lo * self.hi)))
            if mid in (self.lo, self.hi):
                self._done = True
            else:
                self._next = mid

    def result(self) -> DataFactor:
        if not self._done:
            raise RuntimeError("the search is not finished")
        if self.hi is None:
            return DataFactor(math.inf, None, list(self.evaluations))
        return DataFactor(100.0 * (self.hi / self.n0 - 1.0), self.hi, list(self.evaluations))


def data_factor(percent_at: Callable[[int], float], target_percent: float, n0: int = 4000,
                n_max: int = 64000, rel_tol: float = 0.05) -> DataFactor:
    """Smallest ``N`` (within ``rel_tol``) with ``percent_at(N) <= target_percent``.

    Args:
        percent_at: ``N -> %DTW`` of the data-driven net trained on ``N`` points.
        target_percent: the PINN's %DTW at ``n0`` in the same cell.
        n0: the PINN's data size (the paper's 4000).
        n_max: the largest size tried.
        rel_tol: bracket width at which the bisection stops (``hi / lo - 1``).
    """
    search = DataFactorSearch(target_percent, n0, n_max, rel_tol)
    while (n := search.next_n()) is not None:
        search.tell(n, float(percent_at(n)))
    return search.result()
