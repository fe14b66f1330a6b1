"""The selection of effects: the design matrix, cross-validated regression, forward search.

The method is described in :mod:`pinnvs.diagnose.explain` (regression in noise-floor units,
group-wise forward selection on the cross-validated explained share, profile parameters,
validation across the flight, physical bounds, cancellation). This module holds its pieces:

* :func:`design`: the whitened residual and the whitened, filtered regressors of each effect
  (:class:`Design`), with the alternative forms (:data:`ALTERNATIVES`) added;
* the regression on it (``_lstsq``, ``_cv_sse``, ``_profile``, ``_bootstrap`` ...);
* the per-step checks (``_violations``: physical bounds; ``_cancellation``);
* :func:`search_effects`: the forward search itself (:class:`Search`), one phase of
  :func:`pinnvs.diagnose.explain.diagnose`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.signal import savgol_coeffs

from ..effects.base import REGISTRY
from ..effects.signals import CHANNELS
from .compare import residuals
from .data import UNSMOOTHED, LogData, robust_noise_sigma
from .models import Model

__all__ = ["Design", "design", "ALTERNATIVES", "PROFILE_GRID", "MIN_BLOCKS", "CANCEL_SHARE",
           "Rows", "Search", "search_effects"]


@dataclass
class Design:
    """The regression of one diagnosis pass, one row per (interval, residual component):
    the whitened residual ``y`` and, per effect, its whitened, filtered regressors ``X``
    (noise-floor units)."""

    y: np.ndarray                 # (rows,) whitened residual
    X: dict[str, np.ndarray]      # effect -> (rows, free terms)
    terms: dict[str, list[str]]   # effect -> its free (fitted, linear) terms
    tidx: np.ndarray              # interval index of each row
    chan: np.ndarray              # channel name of each row
    touched: dict[str, np.ndarray]  # effect -> bool rows it acts on
    noise: dict[str, np.ndarray]    # effect -> (rows, terms) white-noise sd of each regressor
    # effects with a profile parameter (motor lag's tau): the fixed-coefficient column at
    # the current value, the value, and a grid of columns for the 1-D search
    offset: dict[str, np.ndarray] = field(default_factory=dict)
    value: dict[str, float] = field(default_factory=dict)
    grid: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)
    make: dict = field(default_factory=dict)   # effect -> value -> (column, noise column)


#: a selected effect -> its alternative form, tried in its place after the selection and
#: kept when the data prefer it (the thrust-domain motor lag's rotor-speed form)
ALTERNATIVES = {"motor_lag": "motor_speed_lag"}

#: candidate values of a profile parameter on its range (log-spaced), before refinement
PROFILE_GRID = 40
#: an effect is selected only if it acts in, and lowers the cross-validated error of, at
#: least this many of the 5 cross-validation blocks
MIN_BLOCKS = 3


def design(ld: LogData, base: Model, names: Sequence[str]) -> Design:
    """Whitened residual of ``base`` and whitened, filtered regressors of ``names``."""
    res = residuals(ld, base, whiten=True)
    n = len(ld)
    chans = [c for c in CHANNELS if c in res]
    rows_y, rows_t, rows_c = [], [], []
    for ch in chans:
        r = res[ch]
        for j in range(CHANNELS[ch]):
            rows_y.append(r[:, j])
            rows_t.append(np.arange(n))
            rows_c.append(np.full(n, ch, dtype=object))
    y = np.concatenate(rows_y)
    tidx = np.concatenate(rows_t)
    chan = np.concatenate(rows_c)
    sg_gain = float(np.sqrt(np.sum(savgol_coeffs(ld.window, 2) ** 2)))

    def column(x_by_ch):
        """One regressor over all channels: whitened, filtered like the residual, and the
        standard deviation of its own white noise (command jitter, estimator noise) after the
        same filter: what of it is not signal."""
        col, ncol = [], []
        for ch in chans:
            x = x_by_ch.get(ch)
            if x is None:
                col.append(np.zeros(n * CHANNELS[ch]))
                ncol.append(np.zeros(n * CHANNELS[ch]))
                continue
            x = np.nan_to_num(np.asarray(x, dtype=float)) / ld.floor[ch]
            sd = np.nan_to_num(robust_noise_sigma(x)) * (sg_gain if ch not in UNSMOOTHED
                                                          else 1.0)
            if ch not in UNSMOOTHED:
                x = ld.smooth(x)
            col.append(x.T.reshape(-1))
            ncol.append(np.repeat(sd, n))
        return np.concatenate(col), np.concatenate(ncol)

    D = Design(y=y, X={}, terms={}, tidx=tidx, chan=chan, touched={}, noise={})
    for name in names:
        cls = REGISTRY[name]
        regs = cls.regressors(ld.sig)
        free = [t for t in regs if t not in cls.fixed]
        cols = [column(regs[t]) for t in free]
        D.X[name] = np.column_stack([c for c, _ in cols]) if cols else np.zeros((len(y), 0))
        D.noise[name] = np.column_stack([c for _, c in cols]) if cols else np.zeros((len(y), 0))
        D.terms[name] = free
        D.touched[name] = np.any(D.X[name] != 0, axis=1)
        if cls.profile:
            (pname, (lo, hi)), = cls.profile.items()

            def make(val, cls=cls, pname=pname):
                rg = cls.regressors(ld.sig, **{pname: float(val)})
                out, nout = np.zeros(len(y)), np.zeros(len(y))
                for t, c in cls.fixed.items():
                    col, ncol = column(rg[t])
                    out, nout = out + c * col, np.hypot(nout, c * ncol)
                return out, nout

            vals = np.geomspace(lo, hi, PROFILE_GRID)
            cols = [make(v) for v in vals]
            D.grid[name] = (vals, np.column_stack([c for c, _ in cols]),
                            np.column_stack([c for _, c in cols]))
            D.make[name] = make
            D.value[name] = float(cls.typical.get(pname, np.sqrt(lo * hi)))
            D.offset[name] = make(D.value[name])[0]
            D.touched[name] = D.touched[name] | np.any(D.grid[name][1] != 0, axis=1)
    return D


def _lstsq(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    if A.shape[1] == 0:
        return np.zeros(0)
    scale = np.sqrt(np.sum(A ** 2, axis=0)) + 1e-12
    beta = np.linalg.lstsq(A / scale, b, rcond=1e-10)[0]
    return beta / scale


def _stack(D: Design, names: Sequence[str], rows: np.ndarray) -> np.ndarray:
    k = int(rows.sum()) if rows.dtype == bool else len(rows)
    if not names:
        return np.zeros((k, 0))
    return np.column_stack([np.zeros((k, 0))] + [D.X[n][rows] for n in names])


def _target(D: Design, names, rows: np.ndarray) -> np.ndarray:
    """The residual less the fixed-coefficient columns of ``names`` (profiled effects)."""
    b = D.y[rows]
    for n in names:
        if n in D.offset:
            b = b - D.offset[n][rows]
    return b


def _sse(D: Design, names, fit_rows, eval_rows) -> float:
    A = _stack(D, names, fit_rows)
    beta = _lstsq(A, _target(D, names, fit_rows))
    r = _target(D, names, eval_rows) - _stack(D, names, eval_rows) @ beta
    return float(np.sum(r ** 2))


def _per_block(x: np.ndarray, train: np.ndarray, blocks: list[np.ndarray]) -> np.ndarray:
    """The sum of ``x`` over the training rows of each block."""
    return np.array([np.sum(x[train & b]) for b in blocks])


def _cv_rows(D: Design, names, train: np.ndarray, blocks: list[np.ndarray]) -> np.ndarray:
    """Cross-validated residual of each row (fit on the other blocks); 0 outside ``train``."""
    out = np.zeros(len(D.y))
    for b in blocks:
        fit, ev = train & ~b, train & b
        beta = _lstsq(_stack(D, names, fit), _target(D, names, fit))
        out[ev] = _target(D, names, ev) - _stack(D, names, ev) @ beta
    return out


def _power_per_sample(x2: np.ndarray, rows: np.ndarray, chan: np.ndarray) -> float:
    """The largest, over the channels, mean of ``x2`` over ``rows`` of that channel: an
    effect is judged in the channel where it shows best (a camera effect in the pixel
    channel is not diluted by the corner accelerations, whose floor the pose noise sets)."""
    best = 0.0
    for c in np.unique(chan[rows]):
        m = rows & (chan == c)
        if m.any():
            best = max(best, float(np.mean(x2[m])))
    return best


def _cv_sse(D: Design, names, train: np.ndarray, blocks: list[np.ndarray]) -> float:
    return sum(_sse(D, names, train & ~b, train & b) for b in blocks)


def _parabolic_min(x: np.ndarray, f: np.ndarray) -> float:
    """The minimiser of ``f`` sampled on ``x`` (log-spaced), refined by a parabola through
    the best grid point and its neighbours in ``log x``."""
    i = int(np.argmin(f))
    if i == 0 or i == len(x) - 1:
        return float(x[i])
    lx = np.log(x[i - 1:i + 2])
    c = np.polyfit(lx, f[i - 1:i + 2], 2)
    if c[0] <= 0:
        return float(x[i])
    return float(np.exp(np.clip(-c[1] / (2 * c[0]), lx[0], lx[2])))


def _profile(D: Design, nm: str, names, train, blocks) -> float:
    """1-D search of ``nm``'s profile parameter on the cross-validated residual of
    ``names`` (which contains ``nm``): grid, then parabolic refinement; sets the column and
    the value; returns the cross-validated SSE there."""
    vals, cols, _ = D.grid[nm]
    f = np.empty(len(vals))
    for g in range(len(vals)):
        D.offset[nm] = cols[:, g]
        f[g] = _cv_sse(D, names, train, blocks)
    best = _parabolic_min(vals, f)
    D.value[nm] = best
    D.offset[nm] = D.make[nm](best)[0]
    return min(_cv_sse(D, names, train, blocks), float(f.min()))


def _split_coef(names, D: Design, beta) -> dict[str, dict[str, float]]:
    out, i = {}, 0
    for n in names:
        k = len(D.terms[n])
        out[n] = dict(zip(D.terms[n], map(float, beta[i:i + k])))
        if n in D.value:
            (pname, _), = REGISTRY[n].profile.items()
            out[n][pname] = float(D.value[n])
        i += k
    return out


def _bootstrap(D: Design, names, train, rng, n_boot=100, block_intervals=50):
    """Moving-block bootstrap over time (blocks of ``block_intervals``): the standard
    deviations of the linear coefficients, and of each profile parameter (searched again on
    every resample, on its grid with parabolic refinement)."""
    t_train = np.unique(D.tidx[train])
    if not names or len(t_train) < 2 * block_intervals:
        return {}, {}
    by_t = {}
    order = np.argsort(D.tidx, kind="stable")
    rows_sorted = order[train[order]]
    t_sorted = D.tidx[rows_sorted]
    starts = np.searchsorted(t_sorted, t_train)
    ends = np.searchsorted(t_sorted, t_train, side="right")
    for t, s, e in zip(t_train, starts, ends):
        by_t[t] = rows_sorted[s:e]
    nb = int(np.ceil(len(t_train) / block_intervals))
    prof = [n for n in names if n in D.grid]
    betas, pvals = [], {n: [] for n in prof}
    for _ in range(n_boot):
        picks = rng.integers(0, len(t_train) - block_intervals + 1, nb)
        ts = np.concatenate([t_train[p:p + block_intervals] for p in picks])
        rows = np.concatenate([by_t[t] for t in ts])
        A = _stack(D, names, rows)
        for n in prof:
            vals, cols, _ = D.grid[n]
            keep = D.offset[n]
            f = np.empty(len(vals))
            for g in range(len(vals)):
                D.offset[n] = cols[:, g]
                b = _target(D, names, rows)
                f[g] = np.sum((b - A @ _lstsq(A, b)) ** 2)
            D.offset[n] = keep
            pvals[n].append(_parabolic_min(vals, f))
        betas.append(_lstsq(A, _target(D, names, rows)))
    return np.std(np.array(betas), axis=0), {n: float(np.std(v)) for n, v in pvals.items()}


def _undetermined_terms(D: Design, selected, train, thr: float) -> dict[str, list[str]]:
    """Terms of the selected effects (with more than one term) whose magnitude -- the typical
    one (``Effect.typical``), or the fitted one where that is larger -- changes the residual
    by less than ``thr`` noise floors RMS, beyond all the other selected terms and above the
    term's regressor noise (a tilt of 0.03 rad fitted where a typical 0.01 rad would not
    show is determined; a level flight's k_z is not)."""
    cols = [(nm, j) for nm in selected for j in range(len(D.terms[nm]))]
    out: dict[str, list[str]] = {}
    beta = _lstsq(_stack(D, selected, train), _target(D, selected, train))
    fitted = dict(zip(cols, np.abs(beta)))
    for nm, j in cols:
        if len(D.terms[nm]) < 2:
            continue
        tm = D.terms[nm][j]
        typ = REGISTRY[nm].typical.get(tm, 0.0)
        if typ == 0.0:
            continue
        typ = max(abs(typ), float(fitted.get((nm, j), 0.0)))
        c = D.X[nm][train, j] * typ
        nvar = (D.noise[nm][train, j] * typ) ** 2
        A = np.column_stack([np.zeros((len(c), 0))] + [D.X[o][train, i] for o, i in cols
                                                        if (o, i) != (nm, j)])
        if A.shape[1]:
            c = c - A @ _lstsq(A, c)
        touch = D.X[nm][train, j] != 0
        exc = float(np.sqrt(max(_power_per_sample(c ** 2 - nvar, touch, D.chan[train]), 0.0)))
        if exc < thr:
            out.setdefault(nm, []).append(tm)
    return out


def _physical(D: Design, selected, nm, train) -> bool:
    """False when every coefficient that physics keeps >= 0 fits negative (no such effect)."""
    nn = REGISTRY[nm].nonnegative
    if not nn:
        return True
    if not D.terms[nm]:
        return True
    beta = _lstsq(_stack(D, selected + [nm], train), _target(D, selected + [nm], train))
    c = dict(zip(D.terms[nm], beta[-len(D.terms[nm]):]))
    return any(c[k] > 0 for k in nn if k in c)


def _effect_params(nm: str, coefs: dict[str, dict[str, float]]) -> dict[str, float]:
    """An effect's fitted coefficients and the parameters derived from them (``from_fit``);
    where both name a parameter, the derived one (``from_fit`` keeps a drag coefficient that
    fits slightly negative, within its noise, at 0: that is no violation of a bound)."""
    params = dict(coefs.get(nm, {}))
    try:
        params.update(REGISTRY[nm].from_fit(coefs.get(nm, {}), coefs).params())
    except (ValueError, NotImplementedError, TypeError):
        pass
    return params


def _violations(D: Design, ld: LogData, names, nm: str, train, coefs=None,
                skip: dict | None = None) -> list[str]:
    """Why ``nm``'s fit beside ``names`` is outside its physical bounds
    (:meth:`~pinnvs.effects.base.Effect.violations` on the fitted intervals); ``coefs``: the
    fit already made (else fitted here on ``train``); ``skip``: undetermined terms."""
    if coefs is None:
        beta = _lstsq(_stack(D, names, train), _target(D, names, train))
        coefs = _split_coef(names, D, beta)
    params = _effect_params(nm, coefs)
    for tm in (skip or {}).get(nm, []):
        params.pop(tm, None)
    rows = np.unique(D.tidx[train])
    return REGISTRY[nm].violations(params, ld.sig.subset(rows) if len(rows) else ld.sig)


def _out_of_bounds_message(viol: list[str]) -> str:
    return (f"fits outside its physical bounds ({'; '.join(viol)}): not a finding, but "
            f"evidence of something the catalog lacks")


#: an effect is "accepted mainly because it cancels an earlier one" when, in one channel, the
#: earlier effects' refit takes back at least this share of its own contribution's power
CANCEL_SHARE = 0.5


def _cancellation(D: Design, selected, best: str, train) -> str | None:
    """A message when adding ``best`` to ``selected`` is mainly a cancellation: the change of
    the earlier effects' fit (``Delta``) undoes, in one channel, at least
    :data:`CANCEL_SHARE` of the power of ``best``'s own contribution ``c`` (``|c|^2 -
    |c + Delta|^2`` over ``|c|^2`` summed over the channels; whitened units); ``None`` else.
    Two effects whose regressors are nearly the same signal there (a ground effect at 1 m
    and a thrust scale's translational part: cosine 0.998) then stand in for each other with
    large, opposite coefficients: that is not two findings but a sign of a missing effect."""
    if not selected:
        return None
    k = len(D.terms[best])
    A_old, A_new = _stack(D, selected, train), _stack(D, selected + [best], train)
    b_old, b_new = _target(D, selected, train), _target(D, selected + [best], train)
    beta_old, beta_new = _lstsq(A_old, b_old), _lstsq(A_new, b_new)
    own = A_new[:, A_old.shape[1]:] @ beta_new[A_old.shape[1]:] if k else np.zeros(len(b_new))
    if best in D.offset:
        own = own + D.offset[best][train]
    delta = A_old @ (beta_new[:A_old.shape[1]] - beta_old) if A_old.shape[1] else 0.0 * own
    total = float(np.sum(own ** 2))
    if total <= 0:
        return None
    chan = D.chan[train]
    worst, worst_ch = 0.0, None
    for c in np.unique(chan):
        m = chan == c
        undone = (float(np.sum(own[m] ** 2)) - float(np.sum((own[m] + delta[m]) ** 2))) / total
        if undone > worst:
            worst, worst_ch = undone, c
    if worst < CANCEL_SHARE:
        return None
    # the earlier effect whose change undoes most of it
    m = chan == worst_ch
    i, by = 0, {}
    for nm in selected:
        kk = len(D.terms[nm])
        d_nm = A_old[:, i:i + kk] @ (beta_new[i:i + kk] - beta_old[i:i + kk])
        by[nm] = -float(np.sum(own[m] * d_nm[m]))
        i += kk
    other = max(by, key=by.get)
    return (f"accepted mainly by cancelling {other} in the {worst_ch} channel ({100 * worst:.0f} % "
            f"of its contribution undone there by {other}'s refit): their regressors are "
            f"nearly the same signal on this flight; not two findings but a sign of an effect "
            f"the catalog lacks")




def design_with_alternatives(ld: LogData, base: Model, names: Sequence[str],
                             library: Sequence[str]) -> Design:
    """:func:`design` of ``names``, with the alternative form of each (:data:`ALTERNATIVES`:
    the rotor-speed lag, thrust ~ w^2) added: not a forward candidate, but tried in place of a
    thrust-domain motor lag once that is found, unless ``library`` names it itself."""
    D = design(ld, base, names)
    for first_nm, alt in ALTERNATIVES.items():
        if first_nm in names and alt not in library:
            Da = design(ld, base, [alt])
            for attr in ("X", "terms", "touched", "noise", "grid", "make", "value", "offset"):
                if alt in getattr(Da, attr):
                    getattr(D, attr)[alt] = getattr(Da, attr)[alt]
    return D


@dataclass
class Rows:
    """Which rows of a :class:`Design` are fitted and which are held out (the result of
    :func:`screen_intervals`).

    Attributes:
        n: log intervals; ``split``: the first held-out interval; ``gap``: intervals left
            out before the split (one smoothing window).
        keep_t: (n,) bool, intervals kept: not an outlier and commands achievable.
        train, test: bool over the design's rows: finite, kept, before ``split - gap`` /
            from ``split`` on.
        blocks: the 5 contiguous cross-validation blocks of the fitting part (bool rows).
        sst_cv: residual power on the training rows (noise-floor units).
    """

    n: int
    split: int
    gap: int
    keep_t: np.ndarray
    train: np.ndarray
    test: np.ndarray
    blocks: list
    sst_cv: float

    @property
    def t_rows(self) -> np.ndarray:
        """(n,) bool: the held-out intervals the errors are measured on."""
        return (np.arange(self.n) >= self.split) & self.keep_t

    @property
    def n_fit(self) -> int:
        return int(np.sum(np.arange(self.n) < self.split - self.gap))


#: an interval is an outlier when a residual component deviates from its median by more than
#: this many times its median absolute deviation and by more than this many noise floors
OUTLIER_MAD = 10.0


def screen_intervals(ld: LogData, D: Design, names: Sequence[str],
                     fit_fraction: float) -> Rows:
    """Phase 2 of a diagnosis: which intervals are fitted, which are held out, which neither.

    Left out of fit and test alike: intervals whose logged commands no rotor could produce
    (:attr:`LogData.commands`, with their settling time: :mod:`pinnvs.diagnose.achievable`),
    outliers (a residual beyond :data:`OUTLIER_MAD` times its channel's median absolute
    residual and beyond as many noise floors: touch-down impacts, glitches) and rows with a
    non-finite residual or regressor. The fit uses the first ``fit_fraction`` of the
    intervals less one smoothing window before the split; the rest is held out; the fitting
    part is cut into 5 contiguous cross-validation blocks."""
    n = len(ld)
    split = int(round(fit_fraction * n))
    gap = ld.window
    finite = np.isfinite(D.y)
    for nm in names:
        finite &= np.all(np.isfinite(D.X[nm]), axis=1)
        if nm in D.grid:
            finite &= np.all(np.isfinite(D.grid[nm][1]), axis=1)
    out_t = np.zeros(n, dtype=bool)
    comp = np.arange(len(D.y)) // n                      # one residual component per block
    for c in np.unique(comp):
        m = (comp == c) & np.isfinite(D.y)
        if not m.any():
            continue
        dev = np.abs(D.y[m] - np.median(D.y[m]))
        bad = (dev > OUTLIER_MAD * np.median(dev)) & (dev > OUTLIER_MAD)
        out_t[D.tidx[m][bad]] = True
    keep_t = ~out_t
    if ld.commands is not None:     # commands no rotor could produce: out of fit and test
        keep_t &= ~ld.commands.excluded
    finite &= keep_t[D.tidx]
    train = finite & (D.tidx < split - gap)
    test = finite & (D.tidx >= split)
    t_train = D.tidx[train]
    edges = np.quantile(t_train, np.linspace(0, 1, 6)) if train.any() else np.zeros(6)
    blocks = [(D.tidx >= a) & (D.tidx < b + (i == 4)) for i, (a, b) in
              enumerate(zip(edges[:-1], edges[1:]))]
    sst_cv = float(np.sum(D.y[train] ** 2)) or 1.0
    return Rows(n=n, split=split, gap=gap, keep_t=keep_t, train=train, test=test,
                blocks=blocks, sst_cv=sst_cv)


@dataclass
class Search:
    """What the forward search (:func:`search_effects`) found.

    Attributes:
        selected: the effects selected, in order.
        gains: effect -> its cross-validated gain when selected (noise-floor units^2).
        rivals: effect -> ``[(rival, gain ratio)]``: effects that explained nearly as much
            and nothing beyond it (reported as ``ambiguous``).
        unvalidated: effect -> ``(status, message)`` for those refused at a step (cannot
            tell, not significant, out of bounds, cancels).
        notes: effect -> a sentence for its finding (the alternative form's comparison).
        names: every candidate, the alternative kept in place of its first form included.
    """

    selected: list[str]
    gains: dict[str, float]
    rivals: dict[str, list[tuple[str, float]]]
    unvalidated: dict[str, tuple[str, str]]
    notes: dict[str, str]
    names: list[str]


def search_effects(D: Design, ld: LogData, names: Sequence[str], rows: Rows, *,
                   min_share: float, min_floor: float, ambiguity_ratio: float) -> Search:
    """Phase 4 of a diagnosis: group-wise forward selection of effects on the
    cross-validated explained share (see :mod:`pinnvs.diagnose.explain`).

    At each step the effect that most lowers the cross-validated residual is taken if its
    gain clears ``min_share`` and ``min_floor``, acts in and helps in :data:`MIN_BLOCKS` of
    the blocks, fits within its physical bounds and is not mainly a cancellation of an
    earlier effect; profile parameters are searched beside what is selected; then each
    selected effect's alternative form (:data:`ALTERNATIVES`) is tried in its place and kept
    when it explains ``min_share`` more."""
    names = list(names)
    train, blocks, sst_cv = rows.train, rows.blocks, rows.sst_cv
    selected: list[str] = []
    gains: dict[str, float] = {}
    rivals: dict[str, list[tuple[str, float]]] = {}
    cur = _cv_sse(D, [], train, blocks)
    r_cur = _cv_rows(D, [], train, blocks)        # cross-validated residual of ``selected``
    unvalidated: dict[str, tuple[str, str]] = {}   # effect -> (status, message)
    while True:
        cand = {}
        for nm in names:
            if nm in selected or nm in unvalidated or not _physical(D, selected, nm, train):
                continue
            if nm in D.grid:        # a profile parameter: 1-D search, then its gain
                cand[nm] = cur - _profile(D, nm, selected + [nm], train, blocks)
            else:
                cand[nm] = cur - _cv_sse(D, selected + [nm], train, blocks)
        if not cand:
            break
        best = max(cand, key=cand.get)
        g = cand[best]
        if best in D.grid:
            _profile(D, best, selected + [best], train, blocks)
        r_new = _cv_rows(D, selected + [best], train, blocks)
        gain_rows = r_cur ** 2 - r_new ** 2          # what adding it removes, row by row
        touch_rows = train & D.touched[best]
        gain_ps = _power_per_sample(gain_rows, touch_rows, D.chan)
        if g / max(cur, 1e-300) < min_share or gain_ps < min_floor:
            break
        # validated across the flight: the effect must act in, and lower the error of, at
        # least MIN_BLOCKS of the cross-validation blocks (a gain from one pass of the marker
        # through the image, or from one glitch, is not an effect of the vehicle)
        acts = np.array([bool(np.any(train & b & D.touched[best])) for b in blocks])
        better = _per_block(gain_rows, train, blocks) > 0
        if acts.sum() < MIN_BLOCKS:
            unvalidated[best] = ("cannot tell", (
                f"the data cannot tell: it acts in only {int(acts.sum())} of the "
                f"{len(blocks)} parts of the fit (cross-validation needs {MIN_BLOCKS}); a "
                f"flight that would excite it: {REGISTRY[best].excited_by}, throughout"))
            continue
        if np.sum(better & acts) < MIN_BLOCKS:
            unvalidated[best] = ("not significant", (
                f"lowers the error in only {int(np.sum(better & acts))} of the "
                f"{int(acts.sum())} parts of the fit it acts in (needs {MIN_BLOCKS}): not "
                f"an effect that holds across the flight"))
            continue
        # physical bounds (declared by the effect): a fit outside them is not this effect
        viol = _violations(D, ld, selected + [best], best, train)
        if viol:
            unvalidated[best] = ("out of bounds", _out_of_bounds_message(viol))
            continue
        # accepted mainly because it cancels what an earlier effect put in one channel?
        canc = _cancellation(D, selected, best, train)
        if canc is not None:
            unvalidated[best] = ("cancels", canc)
            continue
        # a rival explaining nearly as much competes for the same residual, unless the chosen
        # effect still explains a significant part beyond the rival (its physics tells it apart)
        rv = []
        for r, gr in cand.items():
            if r == best or gr < ambiguity_ratio * g:
                continue
            r_riv = _cv_rows(D, selected + [r], train, blocks)
            r_both = _cv_rows(D, selected + [r, best], train, blocks)
            beyond = (cur - gr) - float(np.sum(r_both[train] ** 2))
            beyond_ps = _power_per_sample(r_riv ** 2 - r_both ** 2, touch_rows, D.chan)
            if beyond / max(cur - gr, 1e-300) < min_share or beyond_ps < min_floor:
                rv.append((r, gr / g))
        selected.append(best)
        gains[best] = g
        rivals[best] = rv
        cur -= g
        if best in D.grid:      # keep the value found beside what is selected
            _profile(D, best, selected, train, blocks)
            r_new = _cv_rows(D, selected, train, blocks)
        r_cur = r_new
    # profile parameters searched once more beside everything selected
    for nm in selected:
        if nm in D.grid:
            _profile(D, nm, selected, train, blocks)
    # the alternative form of a selected effect (a rotor-speed lag for a thrust lag): kept in
    # its place when it explains clearly more (min_share of the residual) across the flight
    notes: dict[str, str] = {}
    for first_nm, alt in ALTERNATIVES.items():
        if first_nm not in selected or alt not in D.X:
            continue
        here = _cv_sse(D, selected, train, blocks)
        swapped = [alt if x == first_nm else x for x in selected]
        there = _profile(D, alt, swapped, train, blocks)
        better = (here - there) / sst_cv
        label = "a rotor-speed lag (thrust ~ w^2)"
        if better > min_share:
            selected = swapped
            gains[alt] = gains.pop(first_nm) + (here - there)
            rivals[alt] = rivals.pop(first_nm, [])
            names.append(alt)
            unvalidated[first_nm] = ("not significant", (
                f"{label} explains {100 * better:.1f} % more of the residual (cross-validated) "
                f"and is kept in its place"))
            notes[alt] = (f"chosen over the thrust-domain motor_lag, which explains "
                          f"{100 * better:.1f} % less of the residual (cross-validated)")
        else:
            notes[first_nm] = (
                f"{label} with tau_s = {D.value[alt]:.3g} s explains "
                + (f"{100 * -better:.1f} % less" if better < -min_share else "as much")
                + " of the residual (cross-validated): "
                + ("the thrust-domain lag is kept" if better < -min_share else
                   "at these amplitudes the data do not tell the two apart"))
    return Search(selected=selected, gains=gains, rivals=rivals, unvalidated=unvalidated,
                  notes=notes, names=names)
