"""Full-batch L-BFGS with a strong-Wolfe line search (Section V-B), with progress and stopping.

One loop serves every network here (PINN, data-driven net, KNODE): the caller passes the
trainable tensors and a function returning the scalar training loss (and, optionally, a
held-out loss to watch). Training runs in chunks of ``chunk`` L-BFGS iterations (the optimiser
keeps its curvature history across chunks); after each chunk the held-out loss is evaluated,
the history recorded and the stopping rules checked:

* ``max_iter`` iterations done;
* the held-out loss at or below ``target_heldout`` (the benchmark's "time to a fixed held-out
  loss");
* L-BFGS stopped making progress (its own ``tolerance_grad`` / ``tolerance_change``);
* with ``patience``: the monitored loss (the held-out loss where there is one, else the
  training loss) has not fallen below ``(1 - min_delta)`` times its best for ``patience``
  chunks in a row ("converged").

With ``restore_best`` (and a held-out loss) the weights of the best held-out check are put back
at the end: early stopping on a validation set.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
import time
from typing import Callable

import numpy as np

__all__ = ["ConfigIO", "TrainingSettings", "TrainHistory", "lbfgs_fit"]


class ConfigIO:
    """``to_dict`` / ``from_dict`` of a frozen config dataclass (unknown keys refused)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict):
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown settings {sorted(unknown)}")
        kw = dict(d)
        if "hidden" in kw:
            kw["hidden"] = tuple(kw["hidden"])
        return cls(**kw)


@dataclass(frozen=True)
class TrainingSettings(ConfigIO):
    """The training settings every network model shares (PINN, data-driven net, KNODE): one
    definition, inherited by :class:`~pinnvs.learn.flow.PINNConfig` and
    :class:`~pinnvs.learn.knode.KNODEConfig`, read by :func:`lbfgs_fit`.

    Attributes:
        max_iter: L-BFGS iterations; chunk: iterations between held-out checks;
        history_size: L-BFGS curvature pairs; tolerance_grad, tolerance_change: its stops.
        dtype: ``"float64"`` or ``"float32"`` for training (saved weights are float64).
        seed: initial weights (same seed, same data -> same weights).
        threads: torch CPU threads during training.
        final_scale: the last layer's initial weights are scaled by it (a small start).
        rate_floor: floor of the per-component rate scale [state/s].
        patience, min_delta: stop once the held-out loss (when ``fit`` watches one; else the
            training loss) has not improved by ``min_delta`` (relative) for ``patience``
            chunks (None: never).
        restore_best: end with the weights of the best held-out check (early stopping).
    """

    max_iter: int = 2000
    chunk: int = 25
    history_size: int = 50
    tolerance_grad: float = 1e-10
    tolerance_change: float = 1e-14
    dtype: str = "float64"
    seed: int = 0
    threads: int = 1
    final_scale: float = 0.1
    rate_floor: float = 1e-3
    patience: int | None = None
    min_delta: float = 0.01
    restore_best: bool = False

    def __post_init__(self):
        if self.max_iter < 1 or self.chunk < 1:
            raise ValueError(f"max_iter and chunk must be >= 1, got {self.max_iter}, "
                             f"{self.chunk}")
        if self.dtype not in ("float64", "float32"):
            raise ValueError(f"dtype must be 'float64' or 'float32', got {self.dtype!r}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"patience must be None or >= 1, got {self.patience}")


@dataclass
class TrainHistory:
    """What training did, one entry a chunk.

    Attributes:
        iteration: L-BFGS iterations done; seconds: wall-clock time since the start [s];
        loss: the training loss; heldout: the held-out loss (or NaN);
        parts: the loss's named parts (e.g. ``{"physics": ..., "data": ...}``) per chunk;
        stopped: why training stopped; seconds_total [s].
    """

    iteration: list[int] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    loss: list[float] = field(default_factory=list)
    heldout: list[float] = field(default_factory=list)
    parts: list[dict] = field(default_factory=list)
    stopped: str = ""
    seconds_total: float = 0.0

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("iteration", "seconds", "loss", "heldout", "parts",
                                               "stopped", "seconds_total")}

    @classmethod
    def from_dict(cls, d: dict) -> "TrainHistory":
        return cls(**d)


class _NoBar:
    """The progress bar's methods, doing nothing (``progress=False``)."""

    def update(self, *a, **k):
        pass

    set_postfix = close = update


def lbfgs_fit(params: list, loss_fn: Callable[[], tuple], *, max_iter: int, chunk: int = 25,
              history_size: int = 50, tolerance_grad: float = 1e-10,
              tolerance_change: float = 1e-14, heldout_fn: Callable[[], float] | None = None,
              target_heldout: float | None = None, patience: int | None = None,
              min_delta: float = 0.01, restore_best: bool = False, progress: bool = True,
              desc: str = "L-BFGS") -> TrainHistory:
    """Minimise ``loss_fn()`` over ``params`` by full-batch L-BFGS (strong Wolfe).

    Args:
        params: trainable torch tensors (``requires_grad``).
        loss_fn: ``() -> (loss, parts)``, ``loss`` a scalar tensor, ``parts`` a dict of floats.
        max_iter: L-BFGS iterations in all (each may evaluate the loss several times).
        chunk: iterations between held-out checks and progress updates.
        heldout_fn: ``() -> float``, the held-out loss (no gradient), or None.
        target_heldout: stop once the held-out loss is at or below it.
        patience, min_delta: stop after ``patience`` chunks without a relative improvement of
            ``min_delta`` of the best monitored loss (held-out if given, else training).
        restore_best: end with the weights of the best held-out check.
    """
    import torch

    if max_iter < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter}")
    opt = torch.optim.LBFGS(params, lr=1.0, max_iter=chunk, history_size=history_size,
                            tolerance_grad=tolerance_grad, tolerance_change=tolerance_change,
                            line_search_fn="strong_wolfe")
    hist = TrainHistory()
    last = {}

    def closure():
        opt.zero_grad()
        loss, parts = loss_fn()
        loss.backward()
        last["loss"], last["parts"] = float(loss.detach()), parts
        return loss

    t0 = time.perf_counter()
    done = 0
    best, stale = float("inf"), 0
    best_ho, best_params = float("inf"), None
    if progress:        # tqdm imported only when a bar is shown: nothing on stderr otherwise
        from ..progress import tqdm
        bar = tqdm(total=max_iter, desc=desc, leave=False)
    else:
        bar = _NoBar()
    try:
        while True:
            want = min(chunk, max_iter - done)
            opt.param_groups[0]["max_iter"] = want
            opt.param_groups[0]["max_eval"] = 10 * want
            state = opt.state[opt._params[0]]
            evals0 = state.get("func_evals", 0)
            opt.step(closure)
            state = opt.state[opt._params[0]]
            n_iter = state.get("n_iter", 0)
            step, used = n_iter - done, state.get("func_evals", 0) - evals0
            done = n_iter
            ho = float(heldout_fn()) if heldout_fn is not None else float("nan")
            hist.iteration.append(done)
            hist.seconds.append(time.perf_counter() - t0)
            hist.loss.append(last["loss"])
            hist.heldout.append(ho)
            hist.parts.append(dict(last["parts"]))
            bar.update(step)
            bar.set_postfix(loss=f"{last['loss']:.3g}", heldout=f"{ho:.3g}")
            if target_heldout is not None and ho <= target_heldout:
                hist.stopped = "target held-out loss reached"
                break
            if restore_best and np.isfinite(ho) and ho < best_ho:
                best_ho = ho
                best_params = [p.detach().clone() for p in params]
            watched = ho if heldout_fn is not None else last["loss"]
            if patience is not None and np.isfinite(watched):
                if watched < (1.0 - min_delta) * best:
                    best, stale = watched, 0
                else:
                    best, stale = min(best, watched), stale + 1
                if stale >= patience:
                    which = "held-out" if heldout_fn is not None else "training"
                    hist.stopped = f"{which} loss flat for {patience} chunks"
                    break
            if done >= max_iter:
                hist.stopped = "max_iter"
                break
            if step < want and used < 10 * want:
                hist.stopped = "converged (L-BFGS tolerances)"
                break
    finally:
        bar.close()
    hist.seconds_total = time.perf_counter() - t0
    if best_params is not None:
        with torch.no_grad():
            for p, b in zip(params, best_params):
                p.copy_(b)
        hist.stopped += f"; weights of the best held-out check ({best_ho:.4g}) restored"
    return hist
