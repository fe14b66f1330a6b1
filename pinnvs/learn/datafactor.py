"""The open-loop data factor: how much more data the data-driven net needs to predict held-out
flights as well as the PINN (the open-loop counterpart of the paper's Fig. 7).

Section VI-F keeps the PINN at ``N_p + N_r = 4000`` points and retrains the data-driven network
of [24] on more data until its closed-loop %DTW is the PINN's; ``K = 100 (N* / 4000 - 1)`` [%].
Here the yardstick is the held-out open-loop pixel RMS error [px] at one horizon
(:func:`~pinnvs.learn.scoring.open_loop_errors`) instead of a flight's %DTW: the PINN is trained
once at ``epsilon = 1`` (``N_p = N_r = total / 2``); the data-driven net (the PINN's architecture
and settings, no physics loss) is trained on ``N`` rows of D for the sizes that the bisection of
:func:`pinnvs.experiments.datafactor.data_factor` proposes (``N = total, 2 total, ...`` up to a
cap, then bisected on a log scale), each with the same seed; the first size whose held-out error
is at most the PINN's is ``N*``. If none up to the cap is, the factor is "not reached".
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from ..experiments.datafactor import data_factor
from .data import skewed_sizes
from .flow import PINN, DataDrivenNet, PINNConfig
from .scoring import heldout_metric

__all__ = ["OpenLoopFactor", "open_loop_data_factor"]


@dataclass(frozen=True)
class OpenLoopFactor:
    """The result of :func:`open_loop_data_factor`.

    Attributes:
        horizon_s: the horizon the errors are measured at [s].
        total: the PINN's ``N_p + N_r`` (the paper's 4000); n_p, n_r: its split at epsilon = 1.
        pinn_px: the PINN's held-out pixel RMS error at ``horizon_s`` [px] (the target).
        n_cap: the largest data-driven size tried (the cap).
        n_star: the smallest size found whose error is at most ``pinn_px`` (None: not reached).
        K_percent: ``100 (n_star / total - 1)`` [%], the paper's K; ``inf`` if not reached.
        evaluations: ``[(N, error [px]), ...]`` in the order tried.
    """

    horizon_s: float
    total: int
    n_p: int
    n_r: int
    pinn_px: float
    n_cap: int
    n_star: int | None
    K_percent: float
    evaluations: list[tuple[int, float]] = field(default_factory=list)

    @property
    def reached(self) -> bool:
        return self.n_star is not None

    @property
    def factor_over_total(self) -> float:
        """``N* / total`` [-] (``inf`` if not reached)."""
        return math.inf if self.n_star is None else self.n_star / self.total

    @property
    def factor_over_n_r(self) -> float:
        """``N* / N_r``: the data-driven net's data over the PINN's measured data [-]."""
        return math.inf if self.n_star is None else self.n_star / self.n_r

    def summary(self) -> str:
        if not self.reached:
            return (f"not reached within the cap: the data-driven net's {self.horizon_s:g} s "
                    f"error stays above the PINN's {self.pinn_px:.1f} px up to N = {self.n_cap}")
        return (f"N* = {self.n_star} (K = {self.K_percent:.0f} %, {self.factor_over_n_r:.2f} x "
                f"the PINN's N_r = {self.n_r}) to match the PINN's {self.pinn_px:.1f} px at "
                f"{self.horizon_s:g} s")


def open_loop_data_factor(P, D, H, config: PINNConfig | None = None, total: int = 4000,
                          horizon_s: float = 0.5, n_max: int | None = None,
                          rel_tol: float = 0.1, V=None, patience: int | None = None,
                          seed: int = 0, gazebo_fraction="pool", pinn=None,
                          error_at=None, progress: bool = False) -> OpenLoopFactor:
    """The open-loop data factor (module docstring).

    Args:
        P: the physics pool (its first ``N_p`` rows are the PINN's collocation points).
        D: the transition pool the data-driven net's sizes are drawn from
            (:meth:`~pinnvs.learn.data.TransitionSet.subset`, ``seed``, ``gazebo_fraction``);
            never containing the held-out flights.
        H: the held-out flights the errors are measured on.
        config: the PINN's settings (the data-driven net gets the same, without physics).
        total: the PINN's ``N_p + N_r``, also the data-driven net's first size.
        horizon_s: the open-loop horizon [s].
        n_max: the cap on the data-driven size (default and at most ``len(D)``).
        rel_tol: the bisection stops once its bracket is within this (``hi / lo - 1``).
        V, patience: validation flights and patience for early stopping of both networks
            (with the weights of the best check kept), as in
            :func:`~pinnvs.learn.compare.fit_all`; None: train to the config's ``max_iter``.
        pinn: an already trained PINN on the same sizes to use as the target (else one is
            trained here); any model of the :class:`~pinnvs.learn.base.DiscreteModel`
            contract serves as the yardstick.
        error_at: ``N -> error [px]`` in place of training the data-driven net on ``N`` rows
            (a stand-in error curve, for testing the search; None: train).
    """
    from .compare import _take_physics

    cfg = config or PINNConfig()
    n_p, n_r = skewed_sizes(total, 1.0)
    cap = len(D) if n_max is None else min(int(n_max), len(D))
    if cap < total:
        raise ValueError(f"the transition pool D has {len(D)} rows (cap {cap}); the data-driven "
                         f"net's first size is total = {total}")
    if not horizon_s > 0:
        raise ValueError(f"horizon_s must be > 0 s, got {horizon_s!r}")
    metric = heldout_metric(H, "open_loop", horizon_s)
    watch = None
    if V is not None and patience is not None:
        cfg = replace(cfg, patience=patience, restore_best=True)
        watch = heldout_metric(V, "open_loop", min(horizon_s, 0.2))
    if pinn is None:
        pinn = PINN(cfg).fit(D.subset(n_r, seed=seed, gazebo_fraction=gazebo_fraction),
                             physics=_take_physics(P, n_p, seed), heldout=watch,
                             progress=progress)
    target = float(metric(pinn))

    def train_and_score(n: int) -> float:
        net = DataDrivenNet(cfg).fit(D.subset(int(n), seed=seed, gazebo_fraction=gazebo_fraction),
                                     heldout=watch, progress=progress)
        return float(metric(net))

    r = data_factor(error_at or train_and_score, target, n0=total, n_max=cap, rel_tol=rel_tol)
    return OpenLoopFactor(horizon_s=float(horizon_s), total=int(total), n_p=n_p, n_r=n_r,
                          pinn_px=target, n_cap=cap, n_star=r.n_star, K_percent=r.K_percent,
                          evaluations=r.evaluations)
