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

**Must not worsen.** A finding that raises another channel's held-out error (by more than
10 % and by more than half that channel's noise floor, against the model with the other
effects refitted without it) is not accepted as it is: its status is ``worsens``, it is left
out of the model and the verdict counts it as evidence of something the catalog lacks. One
parameter standing in for two effects does this (a thrust scale fitted to a moment
shortfall scales the thrust too).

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

from ..effects.base import REGISTRY, Effect
from ..effects.signals import CHANNEL_UNITS
from ..logs import FlightLog
from .compare import residuals, rms
from .data import LogData, channel_floor, error_beyond_noise, heldout_floor, prepare, refine_floors
from .models import AugmentedModel, FittedEffect, Model, NominalModel
from .selection import (ALTERNATIVES, MIN_BLOCKS, PROFILE_GRID, Design, Rows, Search,  # noqa: F401
                        _bootstrap, _lstsq, _out_of_bounds_message, _power_per_sample, _split_coef,
                        _sse, _stack, _target, _undetermined_terms, _violations, design,
                        design_with_alternatives, screen_intervals, search_effects)

__all__ = ["DEFAULT_LIBRARY", "Finding", "Diagnosis", "diagnose", "design", "Thresholds",
           "Checked", "load_and_check", "Fit", "fit_selected", "excitation", "Errors",
           "heldout_errors", "make_findings"]

#: the effects diagnose tries unless told otherwise (see each class for why others are not).
DEFAULT_LIBRARY = ("linear_drag", "quadratic_drag", "wind", "motor_lag", "thrust_scale",
                   "vertical_force", "ground_effect", "torque_bias", "camera_focal",
                   "camera_tilt")


@dataclass
class Finding:
    """What diagnosis says about one effect."""

    name: str
    #: significant | ambiguous | not significant | cannot tell | unavailable | out of bounds |
    #: cancels | worsens
    status: str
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


@dataclass(frozen=True)
class Thresholds:
    """The thresholds of a diagnosis (see the module docstring): ``min_share`` (of the
    residual power an effect must explain), ``min_floor`` (its mean power per touched sample
    [noise floors^2]), ``min_t`` (its coefficient's t-statistic), ``ambiguity_ratio`` (a
    rival's gain ratio that makes it compete)."""

    min_share: float = 0.01
    min_floor: float = 0.1
    min_t: float = 3.0
    ambiguity_ratio: float = 0.9


@dataclass
class Checked:
    """What :func:`load_and_check` gives the later phases: the prepared log, the base model,
    the effects to try and those that cannot be fitted on this log (with why)."""

    ld: LogData
    base: Model
    library: list[str]
    names: list[str]
    unavailable: dict[str, str]


def load_and_check(log: FlightLog | LogData, library: Sequence[str] | None = None,
                   base: Model | None = None, smooth_s: float = 0.4) -> Checked:
    """Phase 1: the log prepared (:func:`pinnvs.diagnose.data.prepare`: interval signals,
    measured accelerations, first noise floors, and the commands mixed into rotor thrusts,
    :mod:`pinnvs.diagnose.achievable`) and the library checked: an unknown effect is a
    ``KeyError`` naming the catalog, one without regressors a ``ValueError``, one whose
    columns the log lacks (a camera effect without image columns, or a marker never in view)
    is ``unavailable``."""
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
    return Checked(ld=ld, base=base, library=names_all, names=names, unavailable=unavailable)


@dataclass
class Fit:
    """The selected effects' final fit (:func:`fit_selected`): ``selected`` (what survived),
    ``coefs`` and ``stds`` per effect, held-out ``shares`` (every candidate), the
    ``undetermined`` terms, and the refusals added to the search's ``unvalidated``."""

    selected: list[str]
    coefs: dict[str, dict[str, float]]
    stds: dict[str, dict[str, float]]
    shares: dict[str, float]
    undetermined: dict[str, list[str]]
    unvalidated: dict[str, tuple[str, str]]

    def fitted(self) -> list[FittedEffect]:
        return [FittedEffect(nm, self.coefs[nm], self.stds.get(nm, {})) for nm in self.selected]


def fit_selected(D: Design, ld: LogData, search: Search, rows: Rows, th: Thresholds,
                 seed: int = 0, base: Model | None = None) -> Fit:
    """Phase 5: the selected effects fitted and judged.

    In order: terms a typical magnitude would not show on this flight are undetermined (left
    out of the fit, reported without a value; their columns of ``D`` are zeroed in place); the coefficients are fitted on the training
    rows and bootstrapped (:func:`~pinnvs.diagnose.selection._bootstrap`, seeded); an effect
    with no term ``min_t`` standard deviations from zero is dropped; an effect whose final
    fit beside the others leaves its physical bounds is "out of bounds"; an effect whose
    addition removes less than ``min_share`` of the held-out residual in its channels is
    "not significant" (what it fitted does not carry over); with ``base`` given, an effect
    that raises another channel's held-out error (:func:`worsening`) "worsens". Each drop
    refits the rest."""
    selected = list(search.selected)
    unvalidated = dict(search.unvalidated)
    train, test = rows.train, rows.test
    undetermined = _undetermined_terms(D, selected, train, np.sqrt(th.min_floor))
    for nm, terms in undetermined.items():
        for tm in terms:
            j = D.terms[nm].index(tm)
            D.X[nm][:, j] = 0.0
            D.noise[nm][:, j] = 0.0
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
        if tstat.size == 0 or not np.max(tstat) >= th.min_t:   # no term left, or NaN: weak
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

    # explained_fraction of an effect: the drop of the held-out residual power, in the
    # channels the effect acts on, when it is added to all the other selected effects,
    # divided by that power before any effect (see the module docstring)
    def share(nm):
        others = [o for o in selected if o != nm]
        chans = [c for c in np.unique(D.chan) if np.any(D.touched[nm] & (D.chan == c))]
        rows_ = test & np.isin(D.chan, chans)
        if not rows_.any():
            return 0.0
        sst = float(np.sum(D.y[rows_] ** 2)) or 1.0
        drop = _sse(D, others, train, rows_) - _sse(D, others + [nm], train, rows_)
        # clipped to [0, 1]: without a competing effect (wind beside linear drag) the others'
        # fit can extrapolate to more than the base model's residual power
        return float(np.clip(drop / sst, 0.0, 1.0))

    shares = {nm: share(nm) for nm in search.names}
    # a finding must carry over to the held-out part: an effect whose addition removes less
    # than min_share of the held-out residual power in its channels is not significant
    while True:
        held = [nm for nm in selected if shares[nm] < th.min_share]
        if not held:
            break
        for nm in held:
            unvalidated[nm] = ("not significant", (
                f"explains {100 * shares[nm]:.1f} % of the held-out residual in its channels "
                f"(needs {100 * th.min_share:g} %): what it fitted does not carry over to the "
                f"held-out part of the flight"))
        selected = [s_ for s_ in selected if s_ not in held]
        beta, coefs = fit(selected)
        std_all, std_prof = _bootstrap(D, selected, train, rng)
        stds = std_of(selected, std_all, std_prof)
        shares = {nm: share(nm) for nm in search.names}
    # must not worsen: a finding that raises another channel's held-out error is not
    # accepted as it is (see worsening); it is dropped, the rest fitted again
    if base is not None:
        floors = None
        while selected:
            if floors is None:
                fl_comp = heldout_floor(ld, rows.split, models=(base,))
                floors = {k: channel_floor(fl_comp[c], c) for k, c in _ERROR_CHANNEL.items()
                          if c in fl_comp}
            worse = worsening(ld, base, selected, lambda sel: fit(sel)[1], rows.t_rows, floors)
            if not worse:
                break
            nm, (ch, e_without, e_with) = max(worse.items(),
                                                key=lambda kv: kv[1][2] / kv[1][1])
            unvalidated[nm] = ("worsens", _worsens_message(nm, shares[nm], ch, e_without,
                                                           e_with, floors.get(ch)))
            selected = [s_ for s_ in selected if s_ != nm]
            beta, coefs = fit(selected)
            std_all, std_prof = _bootstrap(D, selected, train, rng)
            stds = std_of(selected, std_all, std_prof)
            shares = {nm: share(nm) for nm in search.names}
    return Fit(selected=selected, coefs=coefs, stds=stds, shares=shares,
               undetermined=undetermined, unvalidated=unvalidated)


#: a finding worsens a channel when that channel's held-out RMS error with it is above the
#: error without it (the others refitted) by more than this share ...
WORSEN_SHARE = 0.1
#: ... and by more than this many of the channel's held-out noise floors
#: (``sqrt(with^2 - without^2)``): a rise the noise of a 6 s held-out part cannot make
WORSEN_FLOORS = 0.5

#: error channel -> its unit, for the messages
_ERROR_UNIT = {"translational": "m/s^2", "rotational": "rad/s^2", "pixel": "px",
               "pixel_accel": "px/s^2"}


def worsening(ld: LogData, base: Model, selected: Sequence[str], coefs_of,
              t_rows: np.ndarray, floors: dict[str, float]
              ) -> dict[str, tuple[str, float, float]]:
    """The per-channel "must not worsen" rule: for each selected effect, the error channel
    whose held-out RMS error it raises most, as ``{effect: (channel, without, with)}``, for
    the effects that raise one by more than :data:`WORSEN_SHARE` and :data:`WORSEN_FLOORS`
    floors. "With" is the model with every selected effect, "without" the model with the
    others refitted without it (``coefs_of(names)`` -> coefficients per effect).

    One parameter that stands in for two effects does this: a thrust scale fitted to a
    moment shortfall (random torques) scales the thrust too, and the translational error
    rises (0.209 -> 0.293 m/s^2 on such a flight) while the rotational one falls. That is
    not a finding as it is, but evidence of an effect the catalog lacks."""
    def errors(sel):
        co = coefs_of(list(sel))
        model = AugmentedModel(base, [FittedEffect(nm, co[nm], {}) for nm in sel])
        return _error(residuals(ld, model), t_rows)

    e_all = errors(selected)
    out = {}
    for nm in selected:
        e_wo = errors([o for o in selected if o != nm])
        worst = None
        for ch, e in e_all.items():
            e0, fl = e_wo.get(ch, np.nan), floors.get(ch, np.nan)
            if not (np.isfinite(e) and np.isfinite(e0) and np.isfinite(fl)):
                continue
            if e > (1.0 + WORSEN_SHARE) * e0 and np.sqrt(e ** 2 - e0 ** 2) > WORSEN_FLOORS * fl:
                if worst is None or e / e0 > worst[2] / worst[1]:
                    worst = (ch, float(e0), float(e))
        if worst is not None:
            out[nm] = worst
    return out


def _worsens_message(nm: str, share: float, ch: str, without: float, with_: float,
                     floor: float | None) -> str:
    unit = _ERROR_UNIT.get(ch, "")
    fl = f", floor {floor:.3g}" if floor is not None and np.isfinite(floor) else ""
    return (f"explains {100 * share:.1f} % of the held-out residual in its channels but raises "
            f"the held-out {ch} error from {without:.3g} to {with_:.3g} {unit}{fl}: one "
            f"parameter standing in for more than one effect; not a finding as it is, but "
            f"evidence of something the catalog lacks (left out of the model)")


def excitation(D: Design, names: Sequence[str], train: np.ndarray) -> dict[str, float]:
    """What a typical magnitude of each effect (``Effect.typical``) would add to the residual
    [noise floors RMS], beyond anything the other effects could explain and above its
    regressor's own noise (a smooth path has command jitter, not thrust-rate content, in its
    motor-lag regressor), judged in the channel where it shows best: below the detection
    threshold the flight does not excite the effect ("cannot tell")."""
    out = {}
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
        out[nm] = float(np.sqrt(max(_power_per_sample(c ** 2 - nvar, touch,
                                                      D.chan[train]), 0.0)))
    return out


@dataclass
class Errors:
    """Held-out RMS one-step errors of the two models (:func:`heldout_errors`), per error
    channel: raw ``before``/``after``, the held-out ``floor`` and the errors beyond it."""

    before: dict[str, float]
    after: dict[str, float]
    floor: dict[str, float]
    beyond_before: dict[str, float]
    beyond_after: dict[str, float]


def heldout_errors(ld: LogData, base: Model, after: Model, rows: Rows) -> Errors:
    """The held-out RMS one-step error of each channel before and after the effects, its noise
    floor on the held-out rows alone (:func:`pinnvs.diagnose.data.heldout_floor`, the smaller
    of the two models' estimates) and the errors beyond that floor."""
    t_rows = rows.t_rows
    err_before = _error(residuals(ld, base), t_rows)
    err_after = _error(residuals(ld, after), t_rows)
    fl_comp = heldout_floor(ld, rows.split, models=(base, after))
    fl_held = {k: channel_floor(fl_comp[_ERROR_CHANNEL[k]], _ERROR_CHANNEL[k])
               if np.isfinite(err_before[k]) else float("nan")
               for k in err_before if _ERROR_CHANNEL[k] in fl_comp}
    return Errors(before=err_before, after=err_after, floor=fl_held,
                  beyond_before={k: error_beyond_noise(err_before[k], fl_held[k]) for k in fl_held},
                  beyond_after={k: error_beyond_noise(err_after[k], fl_held[k]) for k in fl_held})


def make_findings(search: Search, fit: Fit, exc: dict[str, float],
                  unavailable: dict[str, str], th: Thresholds, sst_cv: float) -> list[Finding]:
    """Phase 6: one :class:`Finding` per effect tried, the selected ones first (best share
    first), then the rest with their status and why (refused at a step, "cannot tell" below
    the detection threshold, "not significant" otherwise), then the unavailable ones.
    ``sst_cv``: the training rows' residual power (:attr:`Rows.sst_cv`), which each
    finding's ``cv_gain`` is a share of."""
    findings: list[Finding] = []
    fitted_coefs = {nm: fit.coefs[nm] for nm in fit.selected}
    thr = np.sqrt(th.min_floor)
    for nm in fit.selected:
        cls = REGISTRY[nm]
        params = dict(fit.coefs[nm])
        try:
            eff = cls.from_fit(fit.coefs[nm], fitted_coefs)
            for k, v in eff.params().items():
                params.setdefault(k, v)
        except (ValueError, NotImplementedError):
            pass
        # undetermined terms (of this effect, or of one it implies): no value is reported
        und = list(fit.undetermined.get(nm, [])) + [t for o in cls.implies
                                                     for t in fit.undetermined.get(o, [])] \
            + list(getattr(cls, "unfitted", ()))
        for tm in und:
            params.pop(tm, None)
        amb = [r for r, _ in search.rivals.get(nm, []) if r not in fit.selected]
        status = "ambiguous" if amb else "significant"
        msg = (f"competes with {', '.join(amb)} for the same residual: these data cannot tell "
               f"them apart ({'; '.join(REGISTRY[a].excited_by for a in amb)})") if amb else ""
        if und:
            msg = (msg + "; " if msg else "") + (
                f"undetermined on this flight: {', '.join(und)} (a typical value would change "
                f"the residual by less than {thr:.2f} noise floors; "
                f"{cls.undetermined_hint or cls.excited_by})")
        if nm in search.notes:
            msg = (msg + "; " if msg else "") + search.notes[nm]
        sd_nm = {k: v for k, v in fit.stds.get(nm, {}).items() if k not in und}
        findings.append(Finding(nm, status, float(fit.shares[nm]), params, sd_nm,
                                {**cls.coef_units, **cls().units()} if _default_ok(cls)
                                else dict(cls.coef_units),
                                float(search.gains.get(nm, 0.0) / sst_cv),
                                exc[nm], amb, msg, und))
    findings.sort(key=lambda f: -f.explained_fraction)     # best first (stable for ties)
    rest = []
    for nm in search.names:
        if nm in fit.selected:
            continue
        cls = REGISTRY[nm]
        if nm in fit.unvalidated:
            status, msg = fit.unvalidated[nm]
        elif exc[nm] < thr:
            status = "cannot tell"
            msg = (f"the data cannot tell: a typical {nm} "
                   f"({', '.join(f'{k}={v:g}' for k, v in cls.typical.items())}) would change "
                   f"the residual by {exc[nm]:.2f} noise floors, below the {thr:.2f} "
                   f"needed; a flight that would excite it: {cls.excited_by}")
        else:
            status = "not significant"
            msg = (f"excited ({exc[nm]:.1f} noise floors at a typical magnitude) but not "
                   f"found")
        rest.append(Finding(nm, status, float(fit.shares[nm]), {}, {}, dict(cls.coef_units),
                            0.0, exc[nm], [], msg))
    rest.sort(key=lambda f: (-f.explained_fraction, f.name))
    for nm, why in unavailable.items():
        rest.append(Finding(nm, "unavailable", 0.0, message=f"cannot be fitted: {why}"))
    return findings + rest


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

    The phases, each a function of this module or of :mod:`.selection`:

    1. :func:`load_and_check` -- the log prepared, the library checked;
    2. :func:`~pinnvs.diagnose.selection.screen_intervals` -- unachievable commands and
       outliers left out, the fit/held-out split, the cross-validation blocks;
    3. the floors -- a first pass on the base model's floors, then
       :func:`~pinnvs.diagnose.data.refine_floors` on the residual of the model it found;
    4. :func:`~pinnvs.diagnose.selection.search_effects` -- the forward search (with the
       bounds and cancellation checks of each step);
    5. :func:`fit_selected` -- undetermined terms, coefficients, bootstrap, final bounds,
       held-out shares; then :func:`excitation` of what was not selected;
    6. :func:`heldout_errors` and :func:`make_findings`;
    7. :func:`pinnvs.diagnose.verdict.judge` -- the verdict on the whole log.
    """
    th = Thresholds(min_share=min_share, min_floor=min_floor, min_t=min_t,
                    ambiguity_ratio=ambiguity_ratio)
    if refine:                                   # phase 3: the floors, in two passes
        kw = dict(library=library, base=base, fit_fraction=fit_fraction, smooth_s=smooth_s,
                  min_share=min_share, min_floor=min_floor, min_t=min_t,
                  ambiguity_ratio=ambiguity_ratio, seed=seed)
        first = diagnose(log, refine=False, **kw)
        return diagnose(refine_floors(first.data, first.model_after), refine=False, **kw)
    chk = load_and_check(log, library, base, smooth_s)
    ld, base = chk.ld, chk.base
    D = design_with_alternatives(ld, base, chk.names, chk.library)
    rows = screen_intervals(ld, D, chk.names, fit_fraction)
    search = search_effects(D, ld, chk.names, rows, min_share=th.min_share,
                            min_floor=th.min_floor, ambiguity_ratio=th.ambiguity_ratio)
    fit = fit_selected(D, ld, search, rows, th, seed, base=base)
    exc = excitation(D, search.names, rows.train)
    fitted = fit.fitted()
    # fitted coefficients are in whitened units already unwhitened: regressors were divided by
    # the same floor as the residual, so the coefficients are physical.
    after = AugmentedModel(base, fitted)
    err = heldout_errors(ld, base, after, rows)
    findings = make_findings(search, fit, exc, chk.unavailable, th, rows.sst_cv)
    floor = {f"{ch} [{CHANNEL_UNITS[ch]}]": [float(x) for x in ld.floor[ch]] for ch in ld.floor}
    from .verdict import judge
    verdict = judge(ld, base, after, rows.split, rows.t_rows, err.before, err.after, err.floor,
                    findings)
    return Diagnosis(verdict=verdict, findings=findings, error_before=err.before,
                     error_after=err.after, model_before=base, model_after=after, fitted=fitted,
                     noise_floor=floor, n_fit=rows.n_fit, n_test=int(rows.t_rows.sum()),
                     data=ld, split_index=rows.split, test_rows=rows.t_rows,
                     heldout_floor=err.floor, error_beyond_noise_before=err.beyond_before,
                     error_beyond_noise_after=err.beyond_after, smooth_s=smooth_s)

def _default_ok(cls) -> bool:
    try:
        cls()
        return True
    except Exception:  # noqa: BLE001 - an effect without defaults simply has no field units
        return False
