"""The phases of ``diagnose`` one at a time (:mod:`pinnvs.diagnose.explain`,
:mod:`pinnvs.diagnose.selection`), and the two rules that judge a whole fit: a finding must
not worsen another channel, and a declared correlated estimator accounts for a random-walk
floor (but not for a missing force)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pinnvs.diagnose import diagnose
from pinnvs.diagnose.explain import (Thresholds, fit_selected, load_and_check, make_findings,
                                     excitation, worsening, WORSEN_FLOORS)
from pinnvs.diagnose.selection import (MIN_BLOCKS, design_with_alternatives, screen_intervals,
                                       search_effects)
from pinnvs.effects.catalog import GaussianDisturbance
from pinnvs.experiments.hidden import EKF_LIKE, hidden_flight
from pinnvs.logs import FlightLog, LogError, validate_meta

EKF_KEY = {"kind": "ekf", "correlation_time_s": 0.5}


@pytest.fixture(scope="module")
def clean():
    """A clean 12 s tracking flight (no hidden effect), white estimator noise."""
    return hidden_flight(2, names=[], duration_s=12.0)


@pytest.fixture(scope="module")
def phases(clean):
    chk = load_and_check(clean.log, ["linear_drag", "thrust_scale", "torque_bias"])
    D = design_with_alternatives(chk.ld, chk.base, chk.names, chk.library)
    rows = screen_intervals(chk.ld, D, chk.names, 0.7)
    return chk, D, rows


def test_load_and_check_names_what_cannot_be_fitted(clean):
    with pytest.raises(KeyError, match="unknown effect 'no_such'.*the catalog has"):
        load_and_check(clean.log, ["no_such"])
    image_cols = [c for c in clean.log.data.columns
                  if c[0] in "uv" and c[1:].isdigit() or c in ("visible", "depth")]
    blind = FlightLog(clean.log.data.drop(columns=image_cols), dict(clean.log.meta))
    chk = load_and_check(blind, ["linear_drag", "camera_focal"])
    assert chk.names == ["linear_drag"]
    assert "no image and target columns" in chk.unavailable["camera_focal"]


def test_screen_intervals_leaves_out_outliers_and_unachievable_commands(clean, phases):
    chk, D, rows = phases
    n = len(chk.ld)
    assert rows.n == n and rows.split == round(0.7 * n) and rows.gap == chk.ld.window
    t_train, t_test = np.unique(D.tidx[rows.train]), np.unique(D.tidx[rows.test])
    assert t_train.max() < rows.split - rows.gap and t_test.min() >= rows.split
    # the 5 blocks cut the fitting part into disjoint, contiguous pieces that cover it
    cover = np.sum([b & rows.train for b in rows.blocks], axis=0)
    assert len(rows.blocks) == 5 and np.all(cover[rows.train] == 1)
    # a glitch (one interval's residual 50 floors off) and a saturated stretch are left out
    y = D.y.copy()
    k = int(0.3 * n)
    y[D.tidx == k] += 50.0
    cmd = chk.ld.commands
    excl = np.zeros(n, dtype=bool)
    excl[int(0.5 * n):int(0.5 * n) + 20] = True
    ld2 = replace(chk.ld, commands=replace(cmd, excluded=excl))
    rows2 = screen_intervals(ld2, replace(D, y=y), chk.names, 0.7)
    assert not rows2.keep_t[k] and not rows2.keep_t[excl].any()
    assert not np.isin(D.tidx[rows2.train | rows2.test], np.append(np.flatnonzero(excl), k)).any()
    assert rows.keep_t[k] and rows.keep_t[excl].all()
    assert rows2.keep_t.sum() == rows.keep_t.sum() - 21      # those and nothing else


def test_search_and_fit_recover_an_effect_written_into_the_residual(phases):
    """The search and the fit on their own: the residual replaced by linear drag's regressors
    times known coefficients plus white noise of one floor: linear drag alone is selected,
    its k_xy comes back; k_z, which a level flight cannot show, is undetermined (left out,
    not fitted as 0.25); nothing else is taken."""
    chk, D, rows = phases
    rng = np.random.default_rng(0)
    X = D.X["linear_drag"]
    k_true = np.array([0.4, 0.25])[:X.shape[1]]
    D2 = replace(D, y=X @ k_true + rng.standard_normal(len(D.y)))
    th = Thresholds()
    search = search_effects(D2, chk.ld, chk.names, rows, min_share=th.min_share,
                            min_floor=th.min_floor, ambiguity_ratio=th.ambiguity_ratio)
    assert search.selected == ["linear_drag"], search
    fit = fit_selected(D2, chk.ld, search, rows, th, seed=0)
    assert D2.terms["linear_drag"] == ["k_xy", "k_z"]
    assert fit.undetermined == {"linear_drag": ["k_z"]}
    got, sd = fit.coefs["linear_drag"]["k_xy"], fit.stds["linear_drag"]["k_xy"]
    assert got == pytest.approx(0.4, rel=0.05) and abs(got - 0.4) < 4 * sd
    exc = excitation(D2, search.names, rows.train)
    findings = make_findings(search, fit, exc, chk.unavailable, th, rows.sst_cv)
    assert findings[0].name == "linear_drag" and findings[0].status == "significant"
    assert {f.name for f in findings} == set(chk.names)
    assert MIN_BLOCKS == 3


def test_worsening_flags_a_fit_that_raises_another_channel(phases):
    """The rule on its own: a thrust scale of -30 % forced on a clean flight raises the
    translational error far above its floor (a finding that worsens it); a scale of 0 does not."""
    chk, D, rows = phases
    floors = {"translational": 0.2, "rotational": 0.05}
    worse = worsening(chk.ld, chk.base, ["thrust_scale"],
                      lambda sel: {nm: {"delta": -0.3} for nm in sel}, rows.t_rows, floors)
    ch, without, with_ = worse["thrust_scale"]
    assert ch == "translational" and with_ > without + WORSEN_FLOORS * floors[ch]
    assert worsening(chk.ld, chk.base, ["thrust_scale"],
                     lambda sel: {nm: {"delta": 0.0} for nm in sel}, rows.t_rows, floors) == {}


def test_a_finding_that_worsens_another_channel_is_not_accepted():
    """Random torques held 0.2 s: a thrust scale fitted to the moment shortfall scales the
    thrust as well and raised the translational error (0.209 -> 0.293 m/s^2 before this
    rule, reported "significant"). Now it is "worsens", out of the model, no channel's
    error rises, and the verdict names it."""
    hf = hidden_flight(0, effects=[GaussianDisturbance(sigma_force_N=0.0, sigma_torque_Nm=0.02,
                                                       hold_s=0.2)])
    d = diagnose(hf.log)
    ts = d.finding("thrust_scale")
    assert ts.status == "worsens" and "translational error" in ts.message, d.table()
    assert "thrust_scale" not in [f.name for f in d.significant]
    for ch, before in d.error_before.items():
        if np.isfinite(before):
            assert d.error_after[ch] <= 1.1 * before, (ch, d.table())
    assert d.verdict.verdict != "explained"
    assert any(r.startswith("thrust_scale:") for r in d.verdict.reasons)
    assert d.to_json()["effects"][[f.name for f in d.findings].index("thrust_scale")][
        "status"] == "worsens"


def _with_key(log, key):
    return FlightLog(log.data, {**log.meta, "estimator": dict(key)})


@pytest.mark.parametrize("seed", [1, 7])
def test_declared_ekf_estimator_lets_an_explained_log_be_explained(seed):
    """EKF-like estimator errors (Gauss-Markov, 0.5 s): without the key the translational
    floor is ~99 % random walk and the log "partly unexplained" (a log alone cannot tell an
    estimator's wander from a missing force); with the sidecar declaring the estimator, the
    drawn effect is found as before and the log is "explained"."""
    hf = hidden_flight(seed, excite=True, noise=EKF_LIKE)
    without = diagnose(hf.log)
    assert without.verdict.verdict == "partly unexplained", without.verdict.text()
    d = diagnose(_with_key(hf.log, EKF_KEY))
    assert [f.name for f in d.significant] == hf.names, d.table()
    assert d.verdict.verdict == "explained", d.verdict.text()
    tr = d.verdict.channels["translational"]
    assert tr["declared_estimator"] and tr["judged_floor"] == tr["floor"]
    assert any("accounts for" in r for r in d.verdict.reasons)
    # the key changes the verdict, not the fit
    assert [f.name for f in without.significant] == [f.name for f in d.significant]
    assert d.error_after == without.error_after


def test_declared_estimator_does_not_explain_a_missing_force():
    """Gusts (a random force held 0.5 s, not in the catalog) on an EKF-like flight: with the
    estimator declared the translational channel is judged against its whole floor, and the
    gusts still stand 3x above it: not explained."""
    hf = hidden_flight(0, effects=[GaussianDisturbance(sigma_force_N=0.5, sigma_torque_Nm=0.0,
                                                       hold_s=0.5)], noise=EKF_LIKE)
    d = diagnose(_with_key(hf.log, EKF_KEY))
    tr = d.verdict.channels["translational"]
    assert tr["declared_estimator"] and not tr["explained"], d.verdict.text()
    assert d.verdict.verdict != "explained"


def test_a_correlation_too_short_for_a_random_walk_is_refused():
    hf = hidden_flight(1, excite=True, noise=EKF_LIKE)
    d = diagnose(_with_key(hf.log, {"kind": "ekf", "correlation_time_s": 0.05}))
    tr = d.verdict.channels["translational"]
    assert not tr["declared_estimator"] and "would look white" in tr["note"]
    assert d.verdict.verdict == "partly unexplained"


@pytest.mark.parametrize("key,match", [
    ("ekf", "must be an object"),
    ({"kind": "kalman"}, "'kind' must be one of"),
    ({"kind": "ekf"}, "needs 'correlation_time_s'"),
    ({"kind": "ekf", "correlation_time_s": -1}, r"outside the plausible range"),
    ({"kind": "ekf", "correlation_time_s": float("nan")}, "must be finite"),
    ({"kind": "ekf", "correlation_time_s": True}, "must be a number"),
    ({"kind": "ekf", "correlation_time_s": 0.5, "tau": 1}, "unknown key"),
    ({"kind": "white", "correlation_time_s": 0.5}, "takes no"),
])
def test_estimator_key_is_validated(clean, key, match):
    with pytest.raises(LogError, match=match):
        validate_meta({**clean.log.meta, "estimator": key}, has_image=True)
    validate_meta({**clean.log.meta, "estimator": EKF_KEY}, has_image=True)
    validate_meta({**clean.log.meta, "estimator": {"kind": "white"}}, has_image=True)
