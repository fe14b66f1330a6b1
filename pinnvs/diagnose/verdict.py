"""A verdict on the whole log: explained, partly unexplained, or not explained by the catalog.

Per held-out error channel (translational, rotational, pixel, corner accelerations) the
error left after the fit is judged against that channel's noise floor:

* **explained** when the error after the fit is within :data:`EXPLAINED_RATIO` (2) times the
  floor (the error beyond noise within sqrt(3) floors);
* not judged when usable in less than half of the held-out part (the image channels of a
  flight that sees the marker in a few passes: their floor is not reliable there);
* otherwise **unexplained**, with where (the flight phase and the 1 s of the held-out part
  where the leftover is largest) and what it follows (the regime variable,
  :func:`pinnvs.diagnose.compare.regime_variables`, its size correlates with best).

**A floor that cannot absorb dynamics.** The translational and rotational floors are
estimated on the model's integrated residual, with a white part and a random-walk part
(:func:`pinnvs.diagnose.data.rate_noise`). An EKF's wandering error is a random walk over a few
samples -- and so is an unexplained force or torque the model lacks: the log alone cannot tell
the two apart. So a floor of the fitted model that is mostly random walk (more than
:data:`WALK_SHARE_MAX` of its power) is not taken as noise: the channel is judged against the
floor's white part alone, bounded above by a model-free white-noise estimate (second
differences of the logged ``v`` or ``w`` themselves), and the verdict says why, adding when
the floor moves with the model (the base model's floor more than :data:`FLOOR_MOVE_MAX` times
the fitted one's: it held dynamics the effects explain). **Declared estimator errors.** A sidecar whose
``estimator`` key declares correlated errors (``{"kind": "ekf", "correlation_time_s": tau}``,
:data:`pinnvs.logs.ESTIMATOR_KINDS`) says where the random walk comes from: the channel is
then judged against its whole floor, unless the floor moves with the model (dynamics, not the
estimator) or ``tau`` is too short to look like a random walk at the floor's lags
(:func:`declared_correlated`). The declaration does not let the floor grow: a missing force
larger than the floor (gusts) stays unexplained. Samples of unachievable commands
(:mod:`pinnvs.diagnose.achievable`) are left out of these estimates too.

The whole log is

* **explained**: every channel explained and no fit outside its bounds, cancelling another
  or worsening another channel (:data:`FLAGGED_STATUSES`);
* **not explained by the catalog**: some channel unexplained beyond its whole floor and, in
  every such channel, the effects found removed less than half of the error beyond the
  (judged) floor -- or the commands were unachievable in most of the log;
* **partly unexplained** otherwise (which channels, where, what the leftover follows; which
  fits were out of bounds, cancelled another or worsened a channel), a channel within 2x its whole floor but not
  of its white part included: its floor's random walk may be an estimator's wandering error
  (then the log is explained) or dynamics the catalog lacks, which this log cannot tell.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.signal import savgol_coeffs
from scipy.stats import spearmanr

from .compare import flight_phases, regime_variables, residuals
from .data import (RESOLUTION, WALK_LAGS, LogData, channel_floor, error_beyond_noise,
                   integrated_residual, mask_unachievable, rate_noise, robust_noise_sigma)

__all__ = ["EXPLAINED_RATIO", "WALK_SHARE_MAX", "FLOOR_MOVE_MAX", "FLAGGED_STATUSES", "Verdict",
           "judge", "floor_character", "declared_correlated"]

#: a channel is explained when its error after the fit is within this many noise floors
EXPLAINED_RATIO = 2.0
#: a floor with more than this share of its power in the random-walk term is not noise
WALK_SHARE_MAX = 0.5
#: a floor that falls by more than this factor from the base model to the fitted one holds
#: dynamics (the model explains part of what the floor counted)
FLOOR_MOVE_MAX = 1.5
#: above this share of unachievable (left-out) commands the log is not explained
MAX_EXCLUDED_SHARE = 0.5

#: finding statuses that are evidence of something the catalog lacks: a fit outside its
#: physical bounds, one accepted mainly by cancelling another, one that worsens a channel
FLAGGED_STATUSES = ("out of bounds", "cancels", "worsens")

_RATE_CHANNEL = {"translational": "accel_world", "rotational": "alpha_body"}
_ERROR_KEY = {"translational": "accel_world", "rotational": "alpha_body", "pixel": "pixel",
              "pixel_accel": "pixel_accel"}
#: a channel usable in less than this share of the held-out part (the image channels when the
#: marker is mostly out of view) is not judged: its floor is not reliable there
MIN_USABLE = 0.5
_LOG_STATE = {"accel_world": "v_world", "alpha_body": "w_body"}


@dataclass
class Verdict:
    """See the module docstring. ``channels``: per error channel, ``error_after``,
    ``floor``, ``judged_floor`` (the floor it is judged against), ``ratio``, ``explained``,
    ``declared_estimator`` (the floor's random walk counted as the sidecar's estimator's),
    ``note`` (why the floor was or was not taken as noise), ``where`` and ``follows``."""

    verdict: str
    channels: dict[str, dict] = field(default_factory=dict)
    reasons: list[str] = field(default_factory=list)

    @property
    def unexplained(self) -> list[str]:
        return [c for c, v in self.channels.items() if not v["explained"]]

    def text(self) -> str:
        lines = [f"verdict: {self.verdict}"]
        lines += [f"  - {r}" for r in self.reasons]
        return "\n".join(lines)

    def to_json(self) -> dict:
        def clean(v):
            if isinstance(v, float):
                return v if np.isfinite(v) else None
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, (np.floating, np.bool_)):
                return clean(v.item())
            return v
        return {"verdict": self.verdict, "reasons": list(self.reasons),
                "channels": {c: clean(dict(v)) for c, v in self.channels.items()}}


def _gains(window: int, dt_s: float) -> tuple[float, float]:
    """Noise gains of the filtered one-step difference: white ``x`` and the walk's steps."""
    h = savgol_coeffs(window, 2)
    g_white = np.sqrt(np.sum(np.diff(np.concatenate([[0.0], h, [0.0]])) ** 2)) / dt_s
    return float(g_white), float(np.sqrt(np.sum(h ** 2)) / dt_s)


def floor_character(ld: LogData, base, after, split: int) -> dict[str, dict]:
    """For the translational and rotational channels, on the held-out rows: the floor's
    white and random-walk parts on the fitted model's integrated residual, its walk share,
    the floor on the base model's residual, and a model-free white floor from the logged
    ``v`` / ``w`` themselves (all combined over the components as the error is)."""
    dt_s = float(np.median(ld.sig.dt))
    g_w, g_q = _gains(ld.window, dt_s)
    out = {}
    pa, pb = after.predict(ld.sig), base.predict(ld.sig)
    for key, ch in _RATE_CHANNEL.items():
        if ch not in pa:
            continue
        y_a = mask_unachievable({ch: integrated_residual(ld.meas[ch], pa[ch], ld.sig.dt)},
                                ld.commands)[ch][split:]
        y_b = mask_unachievable({ch: integrated_residual(ld.meas[ch], pb[ch], ld.sig.dt)},
                                ld.commands)[ch][split:]
        s_w, q = rate_noise(y_a, dt_s)
        sb_w, qb = rate_noise(y_b, dt_s)
        white = np.maximum(g_w * s_w, RESOLUTION[ch])
        total = np.maximum(np.sqrt((g_w * s_w) ** 2 + g_q ** 2 * q), RESOLUTION[ch])
        total_b = np.maximum(np.sqrt((g_w * sb_w) ** 2 + g_q ** 2 * qb), RESOLUTION[ch])
        x = getattr(ld.sig, _LOG_STATE[ch])[split:]
        model_free = np.maximum(g_w * robust_noise_sigma(x), RESOLUTION[ch])
        f_tot = channel_floor(total, ch)
        out[key] = {"white": channel_floor(white, ch), "total": f_tot,
                    "walk_share": float(1.0 - channel_floor(white, ch) ** 2 / f_tot ** 2)
                    if f_tot > 0 else 0.0,
                    "base_total": channel_floor(total_b, ch),
                    "model_free_white": channel_floor(model_free, ch)}
    return out


def declared_correlated(ld: LogData) -> tuple[bool, str]:
    """Does the sidecar declare estimator errors correlated over a time that a floor's
    random-walk part can come from? ``(yes, why not)``.

    The floor's walk is estimated at lags up to ``WALK_LAGS[-1]`` samples
    (:func:`pinnvs.diagnose.data.rate_noise`). A Gauss-Markov error of correlation time
    ``tau`` looks like a random walk at lags well below ``tau``; one correlated over less
    than those lags decorrelates within them and looks white, so it cannot be what the walk
    is: a declared ``correlation_time_s`` below ``WALK_LAGS[-1] dt`` is refused."""
    est = ld.estimator
    if not est or est.get("kind") != "ekf":
        return False, ""
    tau = float(est["correlation_time_s"])
    dt_s = float(np.median(ld.sig.dt))
    lag_s = float(WALK_LAGS[-1]) * dt_s
    if tau < lag_s:
        return False, (f"the sidecar's estimator errors, correlated over {tau:g} s, would look "
                       f"white at the lags the floor is estimated on (up to {lag_s:.2g} s): "
                       f"they cannot be its random walk")
    return True, ""


def _where_and_follows(ld: LogData, after, test_rows: np.ndarray, ch_key: str) -> tuple[str, str]:
    ch = _ERROR_KEY[ch_key]
    res = residuals(ld, after).get(ch)
    if res is None:
        return "", ""
    mag = np.linalg.norm(res, axis=1)
    rows = test_rows & np.isfinite(mag)
    if rows.sum() < 10:
        return "", ""
    phases = flight_phases(ld.sig)
    per = {ph: float(np.sqrt(np.mean(mag[rows & (phases == ph)] ** 2)))
           for ph in np.unique(phases[rows])}
    worst_ph = max(per, key=per.get)
    t = ld.sig.t
    idx = np.flatnonzero(rows)
    width = max(int(round(1.0 / float(np.median(ld.sig.dt)))), 1)
    p2 = np.where(rows, mag, 0.0) ** 2
    c = np.convolve(p2, np.ones(width), mode="same")
    k = int(idx[np.argmax(c[idx])])
    where = (f"largest in the {worst_ph} phase (RMS {per[worst_ph]:.3g}), and around t = "
             f"{t[k]:.1f} s")
    best, best_r = "", 0.0
    for name, x in regime_variables(ld.sig).items():
        ok = rows & np.isfinite(x)
        if ok.sum() < 10 or np.nanstd(x[ok]) < 1e-12:
            continue
        r = spearmanr(np.abs(x[ok]), mag[ok]).statistic
        if np.isfinite(r) and abs(r) > abs(best_r):
            best, best_r = name, float(r)
    follows = (f"its size follows |{best}| (Spearman {best_r:+.2f})" if best and abs(best_r) >= 0.3
               else "it follows none of the regime variables (|Spearman| < 0.3)")
    return where, follows


def judge(ld: LogData, base, after, split: int, test_rows: np.ndarray,
          error_before: dict[str, float], error_after: dict[str, float],
          heldout_floor: dict[str, float], findings) -> Verdict:
    """The verdict on a diagnosis (see the module docstring)."""
    char = floor_character(ld, base, after, split)
    channels, reasons = {}, []
    res_after = residuals(ld, after)
    for ch, e_after in error_after.items():
        fl = heldout_floor.get(ch, np.nan)
        if not (np.isfinite(e_after) and np.isfinite(fl)):
            continue
        r = res_after.get(_ERROR_KEY[ch])
        if r is not None and test_rows.any():
            usable = float(np.mean(np.all(np.isfinite(r[test_rows]), axis=1)))
            if usable < MIN_USABLE:
                reasons.append(f"{ch}: not judged: usable in {100 * usable:.0f} % of the "
                               f"held-out part (the marker out of view), too few for its floor")
                continue
        judged, note, accounted = fl, "", False
        c = char.get(ch)
        if c is not None:
            moved = c["base_total"] / max(c["total"], 1e-300)
            walk = c["walk_share"] >= WALK_SHARE_MAX
            declared_ok, why_not = declared_correlated(ld)
            if walk and declared_ok and moved <= FLOOR_MOVE_MAX:
                accounted, est = True, ld.estimator
                note = (f"its noise floor {fl:.3g} is {100 * c['walk_share']:.0f} % random walk, "
                        f"which the sidecar's estimator ({est['kind']}, errors correlated over "
                        f"{float(est['correlation_time_s']):g} s) accounts for: judged against "
                        f"the whole floor")
            elif walk:
                judged = min(fl, c["white"], c["model_free_white"])
                note = (f"its noise floor {fl:.3g} is {100 * c['walk_share']:.0f} % random walk"
                        + (f" (on the model without the effects {c['base_total']:.3g}: the "
                           f"floor moves with the model)" if moved > FLOOR_MOVE_MAX else "")
                        + f": that is dynamics or a wandering estimator error, which this log "
                          f"cannot tell apart, not white noise; judged against the white part "
                          f"{judged:.3g}"
                        + (f" ({why_not})" if why_not else
                           " (the sidecar's estimator key can declare correlated estimator "
                           "errors)" if ld.estimator is None else
                           " (the sidecar's estimator cannot account for a floor that moves "
                           "with the model)"))
        ratio = e_after / judged if judged > 0 else np.inf
        ok = ratio <= EXPLAINED_RATIO
        # unexplained only because the floor's random walk is not taken as noise: within
        # 2x of the whole floor (an EKF's wandering error would make it so)
        floor_only = bool(not ok and judged < fl and e_after <= EXPLAINED_RATIO * fl)
        bb = error_beyond_noise(error_before.get(ch, np.nan), judged)
        ba = error_beyond_noise(e_after, judged)
        fall = 1.0 - ba / bb if bb > 0 else 0.0
        entry = {"error_before": float(error_before.get(ch, np.nan)), "error_after": float(e_after),
                 "floor": float(fl), "judged_floor": float(judged), "ratio": float(ratio),
                 "explained": bool(ok), "floor_only": floor_only,
                 "declared_estimator": accounted,
                 "beyond_noise_fall": float(fall), "note": note,
                 "where": "", "follows": ""}
        if not ok:
            entry["where"], entry["follows"] = _where_and_follows(ld, after, test_rows, ch)
        channels[ch] = entry
    flagged = [f for f in findings if f.status in FLAGGED_STATUSES]
    unexplained = [c for c, v in channels.items() if not v["explained"]]
    cmd = ld.commands
    too_saturated = cmd is not None and cmd.excluded_share > MAX_EXCLUDED_SHARE
    if cmd is not None and cmd.saturated.any():
        reasons.append(cmd.summary())
    for ch in unexplained:
        v = channels[ch]
        reasons.append(f"{ch}: error after the fit {v['error_after']:.3g} is "
                       f"{v['ratio']:.1f}x its floor {v['judged_floor']:.3g} (explained: within "
                       f"{EXPLAINED_RATIO:g}x); " + "; ".join(x for x in (v["note"], v["where"],
                                                                          v["follows"]) if x))
    for ch, v in channels.items():
        if v["declared_estimator"] and v["explained"]:
            reasons.append(f"{ch}: {v['note']}")
    for f in flagged:
        reasons.append(f"{f.name}: {f.message}")
    if too_saturated:
        verdict = "not explained by the catalog"
        reasons.insert(0, f"the commands were unachievable in {100 * cmd.excluded_share:.0f} % "
                          f"of the log (with their settling time): too little is left to fit")
    elif not unexplained and not flagged:
        verdict = "explained"
        reasons.append("every channel's error after the fit is within "
                       f"{EXPLAINED_RATIO:g}x its noise floor")
    elif any(not channels[c]["floor_only"] for c in unexplained) and all(
            channels[c]["beyond_noise_fall"] < 0.5 for c in unexplained
            if not channels[c]["floor_only"]):
        verdict = "not explained by the catalog"
    else:
        verdict = "partly unexplained"
    return Verdict(verdict=verdict, channels=channels, reasons=reasons)
