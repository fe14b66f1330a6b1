"""Explain the residuals with the catalog's physical effects; add the effects; measure again.

**Regression.** Every residual component (translational acceleration, angular acceleration,
marker-centre pixel) is divided by its noise floor, so that all channels are in the same unit
("noise floors") and one effect can act in several channels with one coefficient (motor lag
delays thrust and moments alike). Each effect contributes its named physical regressors
(:meth:`~pinnvs.effects.base.Effect.regressors`), Savitzky-Golay filtered like the residual.

**Sparse selection** is group-wise forward selection (an equivalent of SINDy's sequentially
thresholded least squares in which a "term" is a whole physical effect): starting from the
nominal model, the effect whose addition most raises the *cross-validated* explained share of
the residual power (5 contiguous time blocks of the fitting part) is added, as long as its gain
clears both thresholds:

* ``min_share``: at least this share of the residual power still unexplained (default 1 %),
  and
* ``min_floor``: at least this much mean power per touched sample in noise-floor units
  (default 0.1, i.e. an effect whose RMS is >= ~0.3 noise floors): "above the noise floor",
  judged in the channel where the effect shows best (a camera effect acts on the marker
  centre and on the corner accelerations; the pose noise in the latter's prediction must
  not dilute what the former shows). The "cannot tell" excitation and the undetermined
  terms below are judged per channel alike.

**Profile parameters.** An effect whose parameter enters its regressors nonlinearly
(``Effect.profile``: motor lag's time constant ``tau``) contributes a fixed-coefficient
column (``Effect.fixed``: the lag's *produced minus commanded* thrust and moments, coefficient
1, computed by the exact discrete lag of the logged commands). Its parameter is found by a 1-D
search on the cross-validated residual power, beside the effects already selected: a
log-spaced grid of :data:`PROFILE_GRID` values on the effect's range, refined by a parabola
in ``log tau`` through the best grid point and its neighbours; the bootstrap repeats that
search on every resample for the parameter's standard deviation.

**Validated across the flight.** The chosen effect must also act in, and lower the
cross-validated error of, at least :data:`MIN_BLOCKS` (3) of the 5 blocks: an effect whose
gain comes from one or two parts of the flight (a few passes of the marker through the image,
one glitch) is not selected -- ``cannot tell`` when it acts in fewer than 3 blocks (the flight
does not show it throughout), ``not significant`` when it acts in them but helps in fewer.

Bootstrap over time blocks (1 s moving blocks, 100 resamples) gives each coefficient's
standard deviation; a selected effect must also have a coefficient >= 3 standard deviations
from zero.

**Competing effects.** When another effect explained >= 90 % as much as the one chosen at its
step and adds nothing beyond it, the two compete for the same residual on these data: both
are reported, as ``ambiguous``. **Cannot tell.** An effect not selected is ``cannot tell``
when a *typical* magnitude of it (``Effect.typical``) would change the residual by less than
the detection threshold on this flight (after what the selected effects already explain):
the flight does not excite it, and the report names a flight that would.

**Two passes.** The noise floors whiten everything above, so they are estimated twice: a
first diagnosis uses floors from the base model's residual (white noise for the image
channels); the floors are then estimated again on the residual of the model it found
(:func:`pinnvs.diagnose.data.refine_floors`, where the image channels' floors also see noise
correlated over ~0.5 s: on the base residual a camera effect's slow signal would read as
noise), and the diagnosis is made again with them: the second pass is the result.

**Outliers.** Intervals where a residual component deviates from its median by more than
10 times its median absolute deviation and by more than 10 noise floors (touch-down impacts, glitches) are left out of fit and test.

**Held out.** The fit uses the first 70 % of the intervals (less a gap of one smoothing
window before the split); the last 30 % are never used to fit, and every explained share and
error before/after is measured there.

**Error beyond noise.** Beside each raw held-out RMS error (``error_before``, ``error_after``)
the diagnosis reports the error *beyond noise* (``error_beyond_noise_before``/``_after``):
``sqrt(max(rms^2 - floor^2, 0))``, with ``floor`` the noise floor of that channel estimated on
the held-out rows alone, in the same units and after the same filter as the RMS
(:func:`pinnvs.diagnose.data.heldout_floor`, combined over the components as the error is,
:func:`~pinnvs.diagnose.data.channel_floor`; reported as ``heldout_floor``). Measurement noise
is in the raw error before and after alike, and no model removes it: when the floor is
comparable with the effect, a raw error cannot halve however right the model, while the error
beyond noise can.

**Explained share** (``explained_fraction``). For each effect, on the held-out rows of the
channels it acts on (translational, rotational, pixel): the residual power with all the other
selected effects, minus that with this one added too, divided by the residual power of the
base model there. So each effect's share is its own, whatever else was found: a second effect
beside a large one is not reduced to ~0 %, and an effect's share is not inflated by residual
power in channels it cannot touch. Findings are ranked best first by selection, then share.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.signal import savgol_coeffs

from ..effects.base import REGISTRY, Effect
from ..effects.signals import CHANNEL_UNITS, CHANNELS
from ..logs import FlightLog
from .compare import residuals, rms
from .data import (UNSMOOTHED, LogData, channel_floor, error_beyond_noise, heldout_floor,
                   prepare, refine_floors, robust_noise_sigma)
from .models import AugmentedModel, FittedEffect, Model, NominalModel

__all__ = ["DEFAULT_LIBRARY", "Finding", "Diagnosis", "diagnose", "design"]

#: the effects diagnose tries unless told otherwise (see each class for why others are not).
DEFAULT_LIBRARY = ("linear_drag", "quadratic_drag", "wind", "motor_lag", "thrust_scale",
                   "vertical_force", "ground_effect", "torque_bias", "camera_focal",
                   "camera_tilt")


@dataclass
class Finding:
    """What diagnosis says about one effect."""

    name: str
    status: str                     #: significant | ambiguous | not significant | cannot tell | unavailable
    #: held-out residual power (in the channels it acts on) that adding this effect to all
    #: the other selected ones removes, divided by that power before any effect
    explained_fraction: float
    params: dict[str, float] = field(default_factory=dict)
    std: dict[str, float] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    cv_gain: float = 0.0            #: cross-validated gain on the fitting part
    excitation: float = float("nan")  #: RMS change of a typical magnitude [noise floors]
    ambiguous_with: list[str] = field(default_factory=list)
    message: str = ""
    #: parameters the flight cannot determine (left out of the fit and of ``params``)
    undetermined: list[str] = field(default_factory=list)

    @property
    def significant(self) -> bool:
        return self.status in ("significant", "ambiguous")


@dataclass
class Diagnosis:
    """The result of :func:`diagnose`."""

    findings: list[Finding]
    error_before: dict[str, float]
    error_after: dict[str, float]
    model_before: Model
    model_after: Model
    fitted: list[FittedEffect]
    noise_floor: dict[str, list[float]]
    n_fit: int
    n_test: int
    data: LogData
    split_index: int
    #: the held-out intervals the errors before/after are measured on (outliers left out)
    test_rows: np.ndarray | None = None
    #: noise floor of each channel's held-out error (same keys and units as the errors)
    heldout_floor: dict[str, float] = field(default_factory=dict)
    #: the held-out errors beyond that floor: sqrt(max(rms^2 - floor^2, 0))
    error_beyond_noise_before: dict[str, float] = field(default_factory=dict)
    error_beyond_noise_after: dict[str, float] = field(default_factory=dict)
    #: the Savitzky-Golay window [s] the log was prepared with
    smooth_s: float = 0.4
    #: the verdict on the whole log (:mod:`pinnvs.diagnose.verdict`)
    verdict: "Verdict | None" = None

    @property
    def significant(self) -> list[Finding]:
        return [f for f in self.findings if f.significant]

    def finding(self, name: str) -> Finding:
        for f in self.findings:
            if f.name == name:
                return f
        raise KeyError(name)

    def to_json(self) -> dict:
        """The command line's ``--json`` document (effects ranked best first)."""
        return {"effects": [{"name": f.name, "significant": bool(f.significant),
                             "status": f.status,
                             "explained_fraction": float(f.explained_fraction),
                             "params": {k: float(v) for k, v in f.params.items()},
                             "std": {k: float(v) for k, v in f.std.items()},
                             "ambiguous_with": list(f.ambiguous_with),
                             "undetermined": list(f.undetermined),
                             "message": f.message} for f in self.findings],
                "error_before": _json_floats(self.error_before),
                "error_after": _json_floats(self.error_after),
                "error_beyond_noise_before": _json_floats(self.error_beyond_noise_before),
                "error_beyond_noise_after": _json_floats(self.error_beyond_noise_after),
                "heldout_floor": _json_floats(self.heldout_floor),
                "noise_floor": self.noise_floor, "n_fit": self.n_fit, "n_test": self.n_test,
                "verdict": self.verdict.to_json() if self.verdict is not None else None,
                "commands": (self.data.commands.to_json() if self.data.commands is not None
                             else None)}

    def errors_on(self, log: FlightLog) -> tuple[dict[str, float], dict[str, float]]:
        """Held-out RMS one-step errors ``(before, after)`` of this diagnosis's two models on
        another log of the same flight (same rows, same smoothing): e.g. the simulator's
        exact states (:attr:`pinnvs.experiments.hidden.HiddenFlight.truth`), to see how much of
        the model's error the effects removed, without the log's measurement noise."""
        if len(log.data) != len(self.data) + 1:
            raise ValueError(f"the log has {len(log.data)} rows; this diagnosis was made on "
                             f"{len(self.data) + 1}")
        ld = prepare(log, smooth_s=self.smooth_s, model=self.model_before)
        rows = self.test_rows
        return (_error(residuals(ld, self.model_before), rows),
                _error(residuals(ld, self.model_after), rows))

    def table(self) -> str:
        """The ranked table, as text."""
        lines = [f"{'effect':<16} {'status':<16} {'share':>7}  parameters (+- 1 sd)"]
        for f in self.findings:
            ps = ", ".join(f"{k}={v:.4g}" + (f"+-{f.std[k]:.2g}" if k in f.std else "")
                           + (f" {f.units[k]}" if f.units.get(k, "-") != "-" else "")
                           for k, v in f.params.items()) if f.significant else f.message
            lines.append(f"{f.name:<16} {f.status:<16} {100 * f.explained_fraction:6.1f}%  {ps}")
        lines.append("")
        lines.append("held-out RMS one-step error    before      after   floor   "
                     "beyond noise: before   after")
        for ch, label in _TABLE_ROWS:
            if ch not in self.error_before:
                continue
            bb = self.error_beyond_noise_before.get(ch, float("nan"))
            ba = self.error_beyond_noise_after.get(ch, float("nan"))
            lines.append(f"  {label:<26}{self.error_before[ch]:9.4f}  "
                         f"{self.error_after[ch]:9.4f} {self.heldout_floor.get(ch, np.nan):7.4f}"
                         f"   {bb:19.4f} {ba:7.4f}")
        if self.data.commands is not None and not self.data.commands.saturated.any():
            lines.append("")
            lines.append(self.data.commands.summary())
        if self.verdict is not None:
            lines.append("")
            lines.append(self.verdict.text())
        return "\n".join(lines)


def _json_floats(d: dict[str, float]) -> dict[str, float | None]:
    """Floats for JSON: ``null`` where a channel has no value (no visible marker), not NaN."""
    return {k: (float(v) if np.isfinite(v) else None) for k, v in d.items()}


#: the error table's rows: channel key and its label with unit
_TABLE_ROWS = (("translational", "translational [m/s^2]"), ("rotational", "rotational [rad/s^2]"),
               ("pixel", "pixel [px]"), ("pixel_accel", "corner accel [px/s^2]"))

#: error key -> the residual channel of :mod:`pinnvs.diagnose.data` it is measured on
_ERROR_CHANNEL = {"translational": "accel_world", "rotational": "alpha_body",
                  "pixel": "pixel", "pixel_accel": "pixel_accel"}


# -------------------------------------------------------------------------------------------
def _available(cls: type[Effect], ld: LogData) -> str | None:
    if "image" in cls.requires or "target" in cls.requires:
        if "pixel" not in ld.meas and "pixel_accel" not in ld.meas:
            return "the log has no image and target columns"
        if not (ld.sig.has_pixels or ld.sig.has_corners):
            return "the marker is never visible in the log"
    return None


@dataclass
class _Design:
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


def design(ld: LogData, base: Model, names: Sequence[str]) -> _Design:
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

    D = _Design(y=y, X={}, terms={}, tidx=tidx, chan=chan, touched={}, noise={})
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


def _stack(D: _Design, names: Sequence[str], rows: np.ndarray) -> np.ndarray:
    k = int(rows.sum()) if rows.dtype == bool else len(rows)
    if not names:
        return np.zeros((k, 0))
    return np.column_stack([np.zeros((k, 0))] + [D.X[n][rows] for n in names])


def _target(D: _Design, names, rows: np.ndarray) -> np.ndarray:
    """The residual less the fixed-coefficient columns of ``names`` (profiled effects)."""
    b = D.y[rows]
    for n in names:
        if n in D.offset:
            b = b - D.offset[n][rows]
    return b


def _sse(D: _Design, names, fit_rows, eval_rows) -> float:
    A = _stack(D, names, fit_rows)
    beta = _lstsq(A, _target(D, names, fit_rows))
    r = _target(D, names, eval_rows) - _stack(D, names, eval_rows) @ beta
    return float(np.sum(r ** 2))


def _per_block(x: np.ndarray, train: np.ndarray, blocks: list[np.ndarray]) -> np.ndarray:
    """The sum of ``x`` over the training rows of each block."""
    return np.array([np.sum(x[train & b]) for b in blocks])


def _cv_rows(D: _Design, names, train: np.ndarray, blocks: list[np.ndarray]) -> np.ndarray:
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


def _cv_sse(D: _Design, names, train: np.ndarray, blocks: list[np.ndarray]) -> float:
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


def _profile(D: _Design, nm: str, names, train, blocks) -> float:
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


def _split_coef(names, D: _Design, beta) -> dict[str, dict[str, float]]:
    out, i = {}, 0
    for n in names:
        k = len(D.terms[n])
        out[n] = dict(zip(D.terms[n], map(float, beta[i:i + k])))
        if n in D.value:
            (pname, _), = REGISTRY[n].profile.items()
            out[n][pname] = float(D.value[n])
        i += k
    return out


def _bootstrap(D: _Design, names, train, rng, n_boot=100, block_intervals=50):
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


def _undetermined_terms(D: _Design, selected, train, thr: float) -> dict[str, list[str]]:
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


def _physical(D: _Design, selected, nm, train) -> bool:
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


def _violations(D: _Design, ld: LogData, names, nm: str, train, coefs=None,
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


def _cancellation(D: _Design, selected, best: str, train) -> str | None:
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


def _error(res: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, float]:
    out = {"translational": float(rms(np.linalg.norm(res["accel_world"][rows], axis=1))),
           "rotational": float(rms(np.linalg.norm(res["alpha_body"][rows], axis=1)))}
    if "pixel" in res:
        px = res["pixel"][rows]
        out["pixel"] = float(rms(np.linalg.norm(px[np.all(np.isfinite(px), axis=1)], axis=1)))
    if "pixel_accel" in res:      # RMS over the corners' components [px/s^2]
        pa = res["pixel_accel"][rows]
        out["pixel_accel"] = float(rms(pa[np.all(np.isfinite(pa), axis=1)]))
    return out


def diagnose(log: FlightLog | LogData, library: Sequence[str] | None = None,
             base: Model | None = None, *, fit_fraction: float = 0.7, smooth_s: float = 0.4,
             min_share: float = 0.01, min_floor: float = 0.1, min_t: float = 3.0,
             ambiguity_ratio: float = 0.9, seed: int = 0, refine: bool = True) -> Diagnosis:
    """Compare ``base`` (default: the nominal model) with ``log``, explain the residual with the
    effects of ``library`` (default :data:`DEFAULT_LIBRARY`; user-registered effects too), add
    the significant ones and measure the held-out error before and after.

    See the module docstring for the method and the thresholds. ``refine``: estimate the
    noise floors again on the residual of the model found and diagnose once more with them
    (:func:`pinnvs.diagnose.data.refine_floors`; the second pass is the result).
    """
    if refine:
        kw = dict(library=library, base=base, fit_fraction=fit_fraction, smooth_s=smooth_s,
                  min_share=min_share, min_floor=min_floor, min_t=min_t,
                  ambiguity_ratio=ambiguity_ratio, seed=seed)
        first = diagnose(log, refine=False, **kw)
        return diagnose(refine_floors(first.data, first.model_after), refine=False, **kw)
    base = base or NominalModel()
    ld = log if isinstance(log, LogData) else prepare(log, smooth_s=smooth_s, model=base)
    names_all = list(library or DEFAULT_LIBRARY)
    for n in names_all:
        if n not in REGISTRY:
            raise KeyError(f"unknown effect '{n}'; the catalog has: {', '.join(sorted(REGISTRY))}")
        if not REGISTRY[n].fittable():
            raise ValueError(f"effect '{n}' has no regressors and cannot be fitted")
    unavailable = {n: why for n in names_all if (why := _available(REGISTRY[n], ld))}
    names = [n for n in names_all if n not in unavailable]
    D = design(ld, base, names)
    # the rotor-speed lag (thrust ~ w^2): not a forward candidate, but the alternative tried
    # in place of a thrust-domain motor lag once that is found (see ALTERNATIVES)
    for first_nm, alt in ALTERNATIVES.items():
        if first_nm in names and alt not in names_all:
            Da = design(ld, base, [alt])
            for attr in ("X", "terms", "touched", "noise", "grid", "make", "value", "offset"):
                if alt in getattr(Da, attr):
                    getattr(D, attr)[alt] = getattr(Da, attr)[alt]
    n = len(ld)
    split = int(round(fit_fraction * n))
    gap = ld.window
    finite = np.isfinite(D.y)
    for nm in names:
        finite &= np.all(np.isfinite(D.X[nm]), axis=1)
        if nm in D.grid:
            finite &= np.all(np.isfinite(D.grid[nm][1]), axis=1)
    # outlier intervals (touch-down impacts, glitches): a residual beyond 10x the channel's
    # median absolute residual and beyond 10 noise floors is left out of fit and test alike
    out_t = np.zeros(n, dtype=bool)
    comp = np.arange(len(D.y)) // n                      # one residual component per block
    for c in np.unique(comp):
        m = (comp == c) & np.isfinite(D.y)
        if not m.any():
            continue
        dev = np.abs(D.y[m] - np.median(D.y[m]))
        bad = (dev > 10 * np.median(dev)) & (dev > 10)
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

    # ---- forward selection over effects ------------------------------------------------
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

    # ---- undetermined terms -----------------------------------------------------------------
    # a term of a selected effect (linear drag's k_z in level flight) that a typical magnitude
    # of it would move by less than the detection threshold, beyond what every other selected
    # term explains and above its regressor's own noise, is undetermined on this flight: it
    # is left out of the fit (coefficient 0 in the model) and reported without a value
    undetermined = _undetermined_terms(D, selected, train, np.sqrt(min_floor))
    for nm, terms in undetermined.items():
        for tm in terms:
            j = D.terms[nm].index(tm)
            D.X[nm][:, j] = 0.0
            D.noise[nm][:, j] = 0.0

    # ---- coefficients, bootstrap, t-test -------------------------------------------------
    rng = np.random.default_rng(seed)

    def fit(sel):
        beta = _lstsq(_stack(D, sel, train), _target(D, sel, train))
        return beta, _split_coef(sel, D, beta)

    beta, coefs = fit(selected)
    std_all, std_prof = _bootstrap(D, selected, train, rng)
    weak = []
    i = 0
    for nm in selected:
        k = len(D.terms[nm])
        tstat = np.abs(beta[i:i + k]) / np.maximum(std_all[i:i + k], 1e-300) \
            if len(std_all) else np.full(k, np.inf)
        if nm in std_prof:
            tstat = np.append(tstat, D.value[nm] / max(std_prof[nm], 1e-300))
        if tstat.size == 0 or not np.max(tstat) >= min_t:   # no term left, or NaN: weak
            weak.append(nm)
        i += k
    if weak:
        selected = [s for s in selected if s not in weak]
        beta, coefs = fit(selected)
        std_all, std_prof = _bootstrap(D, selected, train, rng)
    # the final fit within every selected effect's physical bounds (an effect whose fit left
    # them once the others were fitted beside it is dropped and the rest fitted again)
    while True:
        bad = {nm: v for nm in selected
               if (v := _violations(D, ld, selected, nm, train, coefs=coefs, skip=undetermined))}
        if not bad:
            break
        for nm, v in bad.items():
            unvalidated[nm] = ("out of bounds", _out_of_bounds_message(v))
        selected = [s for s in selected if s not in bad]
        beta, coefs = fit(selected)
        std_all, std_prof = _bootstrap(D, selected, train, rng)

    def std_of(selected, std_all, std_prof):
        stds = _split_coef(selected, D, std_all) if len(std_all) else {}
        for nm, sd in std_prof.items():
            (pname, _), = REGISTRY[nm].profile.items()
            stds.setdefault(nm, {})
            stds[nm] = {k: v for k, v in stds[nm].items() if k != pname}
            stds[nm][pname] = sd
        return stds

    stds = std_of(selected, std_all, std_prof)

    # ---- held-out shares -------------------------------------------------------------------
    # explained_fraction of an effect: the drop of the held-out residual power, in the
    # channels the effect acts on, when it is added to all the other selected effects,
    # divided by that power before any effect (see the module docstring)
    def share(nm):
        others = [o for o in selected if o != nm]
        chans = [c for c in np.unique(D.chan) if np.any(D.touched[nm] & (D.chan == c))]
        rows = test & np.isin(D.chan, chans)
        if not rows.any():
            return 0.0
        sst = float(np.sum(D.y[rows] ** 2)) or 1.0
        drop = _sse(D, others, train, rows) - _sse(D, others + [nm], train, rows)
        # clipped to [0, 1]: without a competing effect (wind beside linear drag) the others'
        # fit can extrapolate to more than the base model's residual power
        return float(np.clip(drop / sst, 0.0, 1.0))

    shares = {nm: share(nm) for nm in names}
    # a finding must carry over to the held-out part: an effect whose addition removes less
    # than min_share of the held-out residual power in its channels is not significant
    while True:
        held = [nm for nm in selected if shares[nm] < min_share]
        if not held:
            break
        for nm in held:
            unvalidated[nm] = ("not significant", (
                f"explains {100 * shares[nm]:.1f} % of the held-out residual in its channels "
                f"(needs {100 * min_share:g} %): what it fitted does not carry over to the "
                f"held-out part of the flight"))
        selected = [s_ for s_ in selected if s_ not in held]
        beta, coefs = fit(selected)
        std_all, std_prof = _bootstrap(D, selected, train, rng)
        stds = std_of(selected, std_all, std_prof)
        shares = {nm: share(nm) for nm in names}

    # ---- excitation of what was not selected -----------------------------------------------
    # what a typical magnitude would add beyond anything the other effects could explain
    excitation = {}
    for nm in names:
        typ = np.array([REGISTRY[nm].typical.get(tm, 0.0) for tm in D.terms[nm]])
        c = D.X[nm][train] @ typ
        nvar = (D.noise[nm][train] ** 2) @ (typ ** 2)
        if nm in D.make:        # the fixed-coefficient column at a typical value
            (pname, _), = REGISTRY[nm].profile.items()
            col, ncol = D.make[nm](REGISTRY[nm].typical[pname])
            c, nvar = c + col[train], nvar + ncol[train] ** 2
        A_oth = _stack(D, [o for o in names if o != nm and o not in REGISTRY[nm].implies
                           and nm not in REGISTRY[o].implies], train)
        if A_oth.shape[1]:
            c = c - A_oth @ _lstsq(A_oth, c)
        touch = D.touched[nm][train]
        # only what stands above the regressor's own noise excites the effect (a smooth path
        # has command jitter, not thrust-rate content, in its motor-lag regressor); judged in
        # the channel where it shows best
        excitation[nm] = float(np.sqrt(max(_power_per_sample(c ** 2 - nvar, touch,
                                                             D.chan[train]), 0.0)))

    # ---- the model with the effects added, and the errors -------------------------------
    fitted = [FittedEffect(nm, coefs[nm], stds.get(nm, {})) for nm in selected]
    # fitted coefficients are in whitened units already unwhitened: regressors were divided by
    # the same floor as the residual, so the coefficients are physical.
    after = AugmentedModel(base, fitted)
    t_rows = (np.arange(n) >= split) & keep_t
    err_before = _error(residuals(ld, base), t_rows)
    err_after = _error(residuals(ld, after), t_rows)
    fl_comp = heldout_floor(ld, split, models=(base, after))
    fl_held = {k: channel_floor(fl_comp[_ERROR_CHANNEL[k]], _ERROR_CHANNEL[k])
               if np.isfinite(err_before[k]) else float("nan")
               for k in err_before if _ERROR_CHANNEL[k] in fl_comp}
    beyond_before = {k: error_beyond_noise(err_before[k], fl_held[k]) for k in fl_held}
    beyond_after = {k: error_beyond_noise(err_after[k], fl_held[k]) for k in fl_held}

    # ---- findings ---------------------------------------------------------------------------
    findings: list[Finding] = []
    fitted_coefs = {fe.name: fe.coef for fe in fitted}
    thr = np.sqrt(min_floor)
    for nm in selected:
        cls = REGISTRY[nm]
        params = dict(coefs[nm])
        try:
            eff = cls.from_fit(coefs[nm], fitted_coefs)
            for k, v in eff.params().items():
                params.setdefault(k, v)
        except (ValueError, NotImplementedError):
            pass
        # undetermined terms (of this effect, or of one it implies): no value is reported
        und = list(undetermined.get(nm, [])) + [t for o in cls.implies
                                                 for t in undetermined.get(o, [])] \
            + list(getattr(cls, "unfitted", ()))
        for tm in und:
            params.pop(tm, None)
        amb = [r for r, _ in rivals.get(nm, []) if r not in selected]
        status = "ambiguous" if amb else "significant"
        msg = (f"competes with {', '.join(amb)} for the same residual: these data cannot tell "
               f"them apart ({'; '.join(REGISTRY[a].excited_by for a in amb)})") if amb else ""
        if und:
            msg = (msg + "; " if msg else "") + (
                f"undetermined on this flight: {', '.join(und)} (a typical value would change "
                f"the residual by less than {thr:.2f} noise floors; "
                f"{cls.undetermined_hint or cls.excited_by})")
        if nm in notes:
            msg = (msg + "; " if msg else "") + notes[nm]
        sd_nm = {k: v for k, v in stds.get(nm, {}).items() if k not in und}
        findings.append(Finding(nm, status, float(shares[nm]), params, sd_nm,
                                {**cls.coef_units, **cls().units()} if _default_ok(cls)
                                else dict(cls.coef_units), float(gains.get(nm, 0.0) / sst_cv),
                                excitation[nm], amb, msg, und))
    findings.sort(key=lambda f: -f.explained_fraction)     # best first (stable for ties)
    rest = []
    for nm in names:
        if nm in selected:
            continue
        cls = REGISTRY[nm]
        if nm in unvalidated:
            status, msg = unvalidated[nm]
        elif excitation[nm] < thr:
            status = "cannot tell"
            msg = (f"the data cannot tell: a typical {nm} "
                   f"({', '.join(f'{k}={v:g}' for k, v in cls.typical.items())}) would change "
                   f"the residual by {excitation[nm]:.2f} noise floors, below the {thr:.2f} "
                   f"needed; a flight that would excite it: {cls.excited_by}")
        else:
            status = "not significant"
            msg = (f"excited ({excitation[nm]:.1f} noise floors at a typical magnitude) but not "
                   f"found")
        rest.append(Finding(nm, status, float(shares[nm]), {}, {}, dict(cls.coef_units),
                            0.0, excitation[nm], [], msg))
    rest.sort(key=lambda f: (-f.explained_fraction, f.name))
    for nm, why in unavailable.items():
        rest.append(Finding(nm, "unavailable", 0.0, message=f"cannot be fitted: {why}"))
    findings.extend(rest)
    floor = {f"{ch} [{CHANNEL_UNITS[ch]}]": [float(x) for x in ld.floor[ch]] for ch in ld.floor}
    from .verdict import judge
    verdict = judge(ld, base, after, split, t_rows, err_before, err_after, fl_held, findings)
    return Diagnosis(verdict=verdict, findings=findings, error_before=err_before, error_after=err_after,
                     model_before=base, model_after=after, fitted=fitted, noise_floor=floor,
                     n_fit=int(np.sum(np.arange(n) < split - gap)), n_test=int(t_rows.sum()),
                     data=ld, split_index=split, test_rows=t_rows, heldout_floor=fl_held,
                     error_beyond_noise_before=beyond_before,
                     error_beyond_noise_after=beyond_after, smooth_s=smooth_s)


def _default_ok(cls) -> bool:
    try:
        cls()
        return True
    except Exception:  # noqa: BLE001 - an effect without defaults simply has no field units
        return False
