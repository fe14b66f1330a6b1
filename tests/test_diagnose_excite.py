"""'Cannot tell' where the flight does not excite an effect; found on a flight that does."""
import numpy as np
import pytest

from pinnvs.diagnose import diagnose
from pinnvs.experiments.excite import StepHoldController, altitude_steps, excitation_flight
from pinnvs.experiments.hidden import EXACT, error_fall, hidden_flight


def assert_error_halves(d, hf, ch):
    """As in test_diagnose (:attr:`pinnvs.experiments.hidden.ErrorFall.halved`)."""
    fall = error_fall(d, hf, ch)
    assert fall.halved, f"{fall}\n{d.table()}"


def test_altitude_schedule_is_seeded_and_steps_in_the_held_out_part():
    a, b = altitude_steps(20, (1, 2, 3), 1.5, seed=4), altitude_steps(20, (1, 2, 3), 1.5, seed=4)
    np.testing.assert_array_equal(a, b)
    assert np.all(np.diff(a[:, 1]) != 0) and a[-1, 0] > 0.7 * 20
    with pytest.raises(ValueError, match="schedule"):
        StepHoldController([[1.0, 2.0]])


def test_motor_lag_cannot_tell_on_a_steady_hover_then_found_on_altitude_steps():
    hover = {"controller": StepHoldController([[0.0, 4.0]]), "start_offset_m": (3.0, 0.0)}
    hf = hidden_flight(100, names=["motor_lag"], noise=EXACT, **hover)
    f = diagnose(hf.log).finding("motor_lag")
    assert f.status == "cannot tell" and "thrust" in f.message, f.message
    # with the estimator's noise in the loop the controller's thrust jitters at 50 Hz: that
    # excites the lag even on a steady hover (real closed-loop noise is an excitation too)
    hover["controller"] = StepHoldController([[0.0, 4.0]])
    hf = hidden_flight(100, names=["motor_lag"], **hover)
    top = diagnose(hf.log).findings[0]
    assert top.name == "motor_lag" and top.status == "significant"
    assert top.params["tau_s"] == pytest.approx(hf.effects[0].tau_s, rel=0.05)
    for seed in (100, 101):
        hf = hidden_flight(seed, names=["motor_lag"], **excitation_flight("motor_lag", 20, seed))
        d = diagnose(hf.log)
        top = d.findings[0]
        assert top.name == "motor_lag" and top.significant, d.table()
        # the exact lag on the logged (50 Hz, held) commands: tau within 10 % of the drawn one
        # (5 % on exact states; closed-loop noise biases it low: 0.0729 for 0.0777, seed 101)
        assert top.params["tau_s"] == pytest.approx(hf.effects[0].tau_s, rel=0.1), d.table()
        assert 0 < top.std["tau_s"] < 0.2 * top.params["tau_s"]
        assert d.error_after["translational"] < 0.7 * d.error_before["translational"]


@pytest.mark.parametrize("seed", [100, 101])
def test_motor_lag_halves_the_held_out_error(seed):
    hf = hidden_flight(seed, names=["motor_lag"], **excitation_flight("motor_lag", 20, seed))
    d = diagnose(hf.log)
    assert_error_halves(d, hf, "translational")


def test_lagged_command_is_the_exact_first_order_step_response():
    from pinnvs.effects.catalog import MotorLag, lagged_mean_command
    tau, dt = 0.05, 0.02
    t = np.arange(11) * dt
    cmd = np.r_[0.0, np.ones(9)]                      # a unit step held from t = dt
    mean = lagged_mean_command(t, cmd, tau)
    k = np.arange(1, 10)
    # closed form: mean of 1 - exp(-(s - dt)/tau) over [t_k, t_k + dt]
    ref = 1 - tau / dt * (np.exp(-(t[k] - dt) / tau) - np.exp(-(t[k + 1] - dt) / tau))
    np.testing.assert_allclose(mean[1:], ref, rtol=1e-12)
    # and the injection side, stepped at 1 ms, agrees at the interval ends
    f, lag = 0.0, MotorLag(tau_s=tau)
    for _ in range(20 * 5):
        f = lag.actuate(1.0, f, 1e-3, None)
    assert f == pytest.approx(1 - np.exp(-0.1 / tau), rel=1e-9)


def test_ground_effect_found_on_a_low_hover_with_altitude_steps():
    hf = hidden_flight(101, names=["ground_effect"],
                       **excitation_flight("ground_effect", 20, seed=101))
    z = hf.log.p_world[:, 2]
    n = len(z)
    assert (z[: int(0.7 * n)] < 0.5).mean() > 0.3 and (z[int(0.7 * n):] < 0.5).mean() > 0.3
    d = diagnose(hf.log)
    top = d.findings[0]
    assert top.name == "ground_effect" and top.significant, d.table()
    assert top.params["rotor_radius_m"] == pytest.approx(hf.effects[0].rotor_radius_m, rel=0.05)
    assert d.error_after["translational"] < d.error_before["translational"], d.table()


@pytest.mark.parametrize("seed", [101, 12])
def test_ground_effect_halves_the_held_out_error(seed):
    """Under typical closed-loop estimator noise (2 cm/s white) the held-out translational
    floor (~0.2 m/s^2) is larger than the ground effect of a 0.25-0.6 m hover (0.11-0.16
    m/s^2 RMS): the log's raw error falls only 10-20 % and its error beyond noise cannot
    show the fall reliably (the realised noise power of 6 s scatters by ~25 %), so the
    criterion is judged against the simulator's truth: 0.14 -> 0.00 m/s^2 (seed 101)."""
    hf = hidden_flight(seed, names=["ground_effect"],
                       **excitation_flight("ground_effect", 20, seed=seed))
    d = diagnose(hf.log)
    assert_error_halves(d, hf, "translational")


def test_clean_excitation_flight_flags_nothing():
    hf = hidden_flight(102, names=[], **excitation_flight("ground_effect", 20, seed=102))
    assert not diagnose(hf.log).significant


def test_speed_sweep_tells_linear_from_quadratic_drag_where_constant_speed_cannot():
    from pinnvs.experiments.excite import SpeedSweepController
    for name, seed in (("linear_drag", 100), ("quadratic_drag", 101)):
        hf = hidden_flight(seed, names=[name], **excitation_flight("drag", 20, seed))
        sp = np.linalg.norm(hf.log.v_world[:, :2], axis=1)
        assert sp.max() - sp.min() > 1.0 and sp.max() > 1.6 * sp.min()   # the speed sweeps
        d = diagnose(hf.log)
        top = d.findings[0]
        assert top.name == name and top.status == "significant", d.table()
        assert not top.ambiguous_with
        assert d.error_after["translational"] <= 0.5 * d.error_before["translational"]
    c = hf.effects[0].c
    assert top.params["c"] == pytest.approx(c, rel=0.05)
    # the same drag on the constant-speed lemniscate: found, but told apart it is not
    d = diagnose(hidden_flight(101, names=["quadratic_drag"]).log)
    top = d.findings[0]
    assert top.name in ("linear_drag", "quadratic_drag") and top.status == "ambiguous", d.table()
    with pytest.raises(ValueError, match="amplitude_m"):
        SpeedSweepController(amplitude_m=0.0)
