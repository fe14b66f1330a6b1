"""'Cannot tell' where the flight does not excite an effect; found on a flight that does."""
import numpy as np
import pytest

from pinnvs.diagnose import diagnose
from pinnvs.diagnose.excite import StepHoldController, altitude_steps, excitation_flight
from pinnvs.diagnose.hidden import hidden_flight


def test_altitude_schedule_is_seeded_and_steps_in_the_held_out_part():
    a, b = altitude_steps(20, (1, 2, 3), 1.5, seed=4), altitude_steps(20, (1, 2, 3), 1.5, seed=4)
    np.testing.assert_array_equal(a, b)
    assert np.all(np.diff(a[:, 1]) != 0) and a[-1, 0] > 0.7 * 20
    with pytest.raises(ValueError, match="schedule"):
        StepHoldController([[1.0, 2.0]])


def test_motor_lag_cannot_tell_on_a_steady_hover_then_found_on_altitude_steps():
    hf = hidden_flight(100, names=["motor_lag"], controller=StepHoldController([[0.0, 4.0]]),
                       start_offset_m=(3.0, 0.0))
    f = diagnose(hf.log).finding("motor_lag")
    assert f.status == "cannot tell" and "thrust" in f.message, f.message
    hf = hidden_flight(100, names=["motor_lag"], **excitation_flight("motor_lag", 20, seed=100))
    d = diagnose(hf.log)
    top = d.findings[0]
    assert top.name == "motor_lag" and top.significant, d.table()
    # first-order regressor on 50 Hz commands: tau comes out low (see the report), not wrong
    assert 0.5 * hf.effects[0].tau_s < top.params["tau_s"] < 1.1 * hf.effects[0].tau_s
    assert d.error_after["translational"] < 0.6 * d.error_before["translational"], d.table()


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
    assert d.error_after["translational"] <= 0.5 * d.error_before["translational"], d.table()


def test_clean_excitation_flight_flags_nothing():
    hf = hidden_flight(102, names=[], **excitation_flight("ground_effect", 20, seed=102))
    assert not diagnose(hf.log).significant
