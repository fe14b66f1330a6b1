"""The diagnosis is honest on logs the catalog cannot explain: achievable commands, physical
bounds, cancellation, the whole-log verdict, a floor that cannot absorb dynamics.

The failing case of the issue, reproduced in our simulator: a light (0.5 kg) quadrotor flown
with square-wave position doublets by stiff position gains, whose motors lag in *rotor speed*
(``MotorSpeedLag``, thrust ~ w^2, tau = 0.03 s) and whose logged wrench is the controller's
command; mixed into rotor thrusts it leaves [0, f_max] after each doublet edge. Without the
checks of this module the diagnosis called a ground effect of a 4.3 m rotor at 3 m, a 13 %
thrust loss and a motor lag all "significant"."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from pinnvs.control.pid import DEFAULT_POSITION_GAINS
from pinnvs.diagnose import diagnose, prepare
from pinnvs.experiments.excite import DoubletController, excitation_flight
from pinnvs.experiments.hidden import hidden_flight
from pinnvs.effects.base import REGISTRY
from pinnvs.effects.catalog import (GaussianDisturbance, GroundEffect, MotorLag, MotorSpeedLag,
                                    PropellerElasticity, ThrustScale, rotor_speed_lag_step)
from pinnvs.effects.signals import Signals
from pinnvs.params import TABLE_I

LIGHT = TABLE_I.with_(mass_kg=0.5, max_rotor_thrust_N=4.0)


def doublet_flight(amplitude_m: float = 2.0, seed: int = 0):
    gains = replace(DEFAULT_POSITION_GAINS, a_max_xy=12.0, kp_xy=10.0, kd_xy=3.0)
    ctrl = DoubletController(amplitude_m=amplitude_m, half_period_s=2.0, altitude_m=3.0,
                             gains=gains)
    return hidden_flight(seed, effects=[MotorSpeedLag(tau_s=0.03)], params=LIGHT,
                         controller=ctrl, altitude_m=3.0, start_offset_m=(3.0, 0.0))


def _in_bounds(d) -> None:
    sig = d.data.sig
    for f in d.significant:
        assert REGISTRY[f.name].violations(f.params, sig) == [], (f.name, f.params)


@pytest.fixture(scope="module")
def saturating():
    return doublet_flight()


def test_saturating_commands_are_flagged_and_left_out(saturating):
    log = saturating.log
    ld = prepare(log)
    c = ld.commands
    assert c.f_max_source == "sidecar" and c.f_max_N == 4.0
    assert 0.01 < c.saturated_share < 0.1 and c.rotor_thrust_N.min() < -1.0
    # the mixing is the allocation's inverse: mixing back gives the logged wrench
    from pinnvs.rotors import allocation_matrix
    A = allocation_matrix(log.meta["arm_length"], log.meta["yaw_moment_coeff"])
    assert np.allclose(c.rotor_thrust_N @ A.T, np.column_stack([ld.sig.thrust_N,
                                                                  ld.sig.moments_body]))
    # a settling time follows every saturated sample
    k = int(np.flatnonzero(c.saturated)[0])
    assert c.excluded[k:k + int(0.3 / 0.02)].all()
    d = diagnose(log)
    assert "left out of the fit and the test" in d.table()
    assert d.to_json()["commands"]["saturated_share"] == pytest.approx(c.saturated_share)


def test_rotor_speed_lag_and_saturation_right_finding_or_honest_unexplained(saturating):
    d = diagnose(saturating.log)
    _in_bounds(d)
    sig = [f.name for f in d.significant]
    assert "ground_effect" not in sig and "thrust_scale" not in sig, d.table()
    if d.verdict.verdict == "explained":       # the right finding: the rotor-speed lag flown
        assert sig == ["motor_speed_lag"], d.table()
        assert d.finding("motor_speed_lag").params["tau_s"] == pytest.approx(0.03, rel=0.15)
    else:
        assert d.verdict.unexplained or any(f.status in ("out of bounds", "cancels")
                                            for f in d.findings)


def test_without_the_saturation_check_no_out_of_bounds_fit_is_called_significant(saturating):
    """Same log, commands taken as achieved: the fits the issue reported (a rotor radius of
    metres) are now out of bounds or cancel, never significant, and the verdict says so."""
    ld = replace(prepare(saturating.log), commands=None)
    d = diagnose(ld)
    _in_bounds(d)
    ge = d.finding("ground_effect")
    assert not ge.significant
    flagged = [f.name for f in d.findings if f.status in ("out of bounds", "cancels")]
    assert flagged, d.table()
    assert d.verdict.verdict != "explained"


def test_declared_bounds():
    sig = Signals(t=np.zeros(3), dt=np.full(3, 0.02), p_world=np.zeros((3, 3)),
                  v_world=np.zeros((3, 3)), R_wb=np.tile(np.eye(3), (3, 1, 1)),
                  w_body=np.zeros((3, 3)), thrust_N=np.full(3, 4.9), moments_body=np.zeros((3, 3)),
                  thrust_rate=np.zeros(3), moments_rate=np.zeros((3, 3)),
                  height_m=np.array([1.0, 1.0, 0.3]), mass_kg=0.5,
                  inertia_kgm2=np.array([0.015, 0.015, 0.03]), g=9.8)
    # the ground effect: a 2.4 m rotor at 1 m, on a 0.225 m arm
    v = GroundEffect.violations({"rho2_m2": 2.4 ** 2, "rotor_radius_m": 2.4}, sig)
    assert any("rotor_radius_m = 2.4" in x for x in v)
    assert GroundEffect.violations({"rho2_m2": 0.1 ** 2, "rotor_radius_m": 0.1}, sig) == []
    far = replace(sig, height_m=np.full(3, 3.0))
    assert any("rotor radii" in x for x in GroundEffect.violations(
        {"rho2_m2": 0.1 ** 2, "rotor_radius_m": 0.1}, far))
    assert ThrustScale.violations({"delta": -0.38}, sig) and not ThrustScale.violations(
        {"delta": 0.1}, sig)
    lo, hi = MotorLag.profile["tau_s"]
    assert MotorLag.violations({"tau_s": lo}, sig) and MotorLag.violations({"tau_s": hi}, sig)
    assert REGISTRY["vertical_force"].violations({"force_z_N": 0.5 * 9.8}, sig)
    assert REGISTRY["camera_focal"].violations({"delta": -0.999}, sig)


def test_rotor_speed_lag_is_a_thrust_lag_for_small_signals_and_w2_for_large():
    dt, tau = 0.002, 0.03
    f0 = np.full(4, 3.0)
    small = rotor_speed_lag_step(f0 * 1.001, f0, dt, tau)
    thrust_lag = f0 + (f0 * 1.001 - f0) * (1 - np.exp(-dt / tau))
    assert np.allclose(small - f0, thrust_lag - f0, rtol=2e-3)
    # a negative command: the speed command is 0, the thrust decays as s^2, never below 0
    f = f0.copy()
    for _ in range(200):
        f = rotor_speed_lag_step(np.full(4, -5.0), f, dt, tau)
    assert np.all(f >= 0) and np.allclose(f, 3.0 * np.exp(-2 * 200 * dt / tau), rtol=1e-9)


def test_hidden_catalog_effects_are_explained():
    for seed in (1, 4):
        hf = hidden_flight(seed, excite=True)
        d = diagnose(hf.log)
        assert d.verdict.verdict == "explained", d.table()
        assert d.to_json()["verdict"]["verdict"] == "explained"


def test_an_effect_the_catalog_lacks_is_reported_unexplained():
    """A band-limited random force (gusts, held 0.5 s): no effect of the catalog is that; the
    translational channel stays beyond its floor and the verdict says which, where and what
    it follows."""
    hf = hidden_flight(0, effects=[GaussianDisturbance(sigma_force_N=0.5, sigma_torque_Nm=0.0,
                                                       hold_s=0.5)])
    d = diagnose(hf.log)
    assert not d.significant, d.table()
    assert d.verdict.verdict == "not explained by the catalog", d.verdict.text()
    tr = d.verdict.channels["translational"]
    assert not tr["explained"] and tr["where"] and tr["follows"]
    assert d.verdict.channels["rotational"]["explained"]


def test_random_walk_floor_is_not_taken_for_noise():
    """Random torques held 0.2 s: on the nominal residual they look like a random walk,
    which the floor would count as noise; the verdict judges against the white part."""
    hf = hidden_flight(0, effects=[GaussianDisturbance(sigma_force_N=0.0, sigma_torque_Nm=0.02,
                                                       hold_s=0.2)])
    d = diagnose(hf.log)
    rot = d.verdict.channels["rotational"]
    assert not rot["explained"] and "random walk" in rot["note"], d.verdict.text()
    assert rot["judged_floor"] < rot["floor"]
    _in_bounds(d)


def test_cancellation_is_a_sign_of_a_missing_effect():
    """Propeller elasticity (thrust ``f - e f^2``, not in the diagnosis library) on altitude
    steps: a thrust scale stands in for it at hover, and a vertical force is accepted only by
    cancelling the thrust scale's translational part: reported as such, not as a finding."""
    hf = hidden_flight(0, effects=[PropellerElasticity(e_per_N=0.03)],
                       **excitation_flight("motor_lag", 20.0, 0))
    d = diagnose(hf.log)
    _in_bounds(d)
    vf = d.finding("vertical_force")
    assert vf.status == "cancels" and "thrust_scale" in vf.message, d.table()
    assert d.verdict.verdict != "explained"
    assert any("vertical_force" in r for r in d.verdict.reasons)


def test_json_has_the_verdict(tmp_path, saturating):
    from pinnvs.cli import main
    path = saturating.log.save(tmp_path / "dbl.parquet")
    out = tmp_path / "out.json"
    assert main(["diagnose", str(path), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["verdict"]["verdict"] in ("explained", "partly unexplained",
                                         "not explained by the catalog")
    assert set(res["verdict"]["channels"]) <= set(res["error_before"])
    assert res["input"]["log_sha256"] and res["commands"]["treatment"]


def test_rotor_speed_lag_chosen_by_the_data_on_large_swings():
    """Rotor-speed swings of ~+-35 %: the rotor-speed form (thrust ~ w^2) explains clearly
    more than the thrust-domain lag and is kept in its place, with the flown time constant;
    the rotational error reaches its floor."""
    hf = doublet_flight(amplitude_m=1.0)
    d = diagnose(hf.log)
    _in_bounds(d)
    assert [f.name for f in d.significant] == ["motor_speed_lag"], d.table()
    assert d.finding("motor_speed_lag").params["tau_s"] == pytest.approx(0.03, rel=0.15)
    assert "kept in its place" in d.finding("motor_lag").message
    rot = d.verdict.channels["rotational"]
    assert rot["explained"], d.verdict.text()


def test_rotor_speed_lag_regressor_is_the_thrust_lag_for_small_signals():
    """Tiny swings about hover: the two lags' regressors agree (a second implementation: the
    thrust-domain recursion, ``lagged_mean_command``), so the diagnosis keeps the simpler
    thrust lag and says the data cannot tell them apart."""
    n = 400
    rng = np.random.default_rng(0)
    T = 14.7 * (1 + 0.01 * np.sin(np.arange(n) * 0.3)) + 0.01 * rng.normal(size=n)
    M = 0.002 * rng.normal(size=(n, 3))
    sig = Signals(t=np.arange(n) * 0.02, dt=np.full(n, 0.02), p_world=np.zeros((n, 3)),
                  v_world=np.zeros((n, 3)), R_wb=np.tile(np.eye(3), (n, 1, 1)),
                  w_body=np.zeros((n, 3)), thrust_N=T, moments_body=M,
                  thrust_rate=np.zeros(n), moments_rate=np.zeros((n, 3)),
                  height_m=np.full(n, 3.0), mass_kg=1.5,
                  inertia_kgm2=np.array([0.015, 0.015, 0.03]), g=9.8)
    a = MotorLag.regressors(sig, tau_s=0.04)["produced_minus_commanded"]
    b = MotorSpeedLag.regressors(sig, tau_s=0.04)["produced_minus_commanded"]
    for ch in ("accel_world", "alpha_body"):
        scale = np.abs(a[ch]).max()
        assert np.max(np.abs(a[ch] - b[ch])) < 0.02 * scale, ch
