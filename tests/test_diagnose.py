"""Diagnosis on logs with hidden effects, on a clean log, on a hand-written CSV log."""
import json

import numpy as np
import pandas as pd
import pytest

from pinnvs.diagnose import diagnose
from pinnvs.experiments.hidden import AFFECTED_CHANNEL, error_fall, hidden_flight
from pinnvs.effects.base import REGISTRY
from pinnvs.logs import FlightLog, LogError, load_log


def assert_error_halves(d, hf, ch):
    """Issue 5's criterion (:attr:`pinnvs.experiments.hidden.ErrorFall.halved`): the held-out
    error of channel ``ch`` against the simulator's truth at least halves, the log's raw error
    falls, and where the effect stands above the noise floor its error beyond noise halves."""
    fall = error_fall(d, hf, ch)
    assert fall.halved, f"{fall}\n{d.table()}"


@pytest.mark.parametrize("seed", range(16))
def test_drawn_effect_is_ranked_first_flagged_and_halves_the_error(seed):
    """Issue 5: the effect *and* its size drawn (seeded) from the excitable catalog, flown on
    the flight that excites it, with closed-loop estimator and pixel noise and noisy target
    odometry; diagnosis ranks it first, flags it significant (not ambiguous), flags nothing
    else, and the held-out error of its channel halves."""
    hf = hidden_flight(seed, excite=True)
    assert hf.log.meta["effects"] == "hidden"
    d = diagnose(hf.log)
    top = d.findings[0]
    name = hf.names[0]
    assert top.name == name and top.status == "significant", d.table()
    # nothing else, but what the effect acts through (wind: the drag on the air-relative
    # velocity, reported as linear_drag beside it)
    assert {f.name for f in d.significant} - set(REGISTRY[name].implies) == {name}, d.table()
    assert_error_halves(d, hf, AFFECTED_CHANNEL[name])


def test_error_beyond_noise_recovers_a_known_signal_under_white_noise():
    """A synthetic velocity: a known smooth signal plus white noise of known sigma. Its
    residual, the Savitzky-Golay filtered one-step acceleration, has RMS^2 = signal^2 +
    floor^2; with the floor estimated from the noisy data alone, the error beyond noise is the
    filtered signal's RMS within a few %, and ~0 for pure noise. Four noise draws: where the
    signal is half the floor (amplitude 0.05 m/s) one draw scatters by up to ~7 %."""
    from pinnvs.diagnose.data import (channel_floor, error_beyond_noise, smooth,
                                      smoothed_rate_floor, smoothing_window)
    dt, sigma = 0.02, 0.02                          # 50 Hz, 2 cm/s
    t = np.arange(0, 60, dt)
    w = smoothing_window(dt, 0.4)
    ratios = {0.05: [], 0.1: [], 0.2: []}
    for seed in range(4):
        rng = np.random.default_rng(seed)
        for amp in (0.0, 0.05, 0.1, 0.2):           # velocity amplitudes [m/s]
            v_true = amp * np.column_stack([np.sin(1.3 * t), np.cos(0.7 * t),
                                            np.sin(2.1 * t + 1)])
            v = v_true + sigma * rng.standard_normal(v_true.shape)
            r = smooth(np.diff(v, axis=0) / dt, w)      # residual of a model predicting 0
            s = smooth(np.diff(v_true, axis=0) / dt, w)  # the known signal, same filter
            e_raw = np.sqrt(np.mean(np.sum(r ** 2, axis=1)))
            e_sig = np.sqrt(np.mean(np.sum(s ** 2, axis=1)))
            floor = channel_floor(smoothed_rate_floor(v, dt, w), "accel_world")
            assert floor == pytest.approx(np.sqrt(3) * smoothed_rate_floor(
                np.random.default_rng(99).standard_normal((len(t), 1)) * sigma, dt, w)[0],
                rel=0.06)                            # the floor is the noise's, not the signal's
            e_b = error_beyond_noise(e_raw, floor)
            if amp == 0.0:
                assert e_b < 0.25 * floor            # pure noise: ~0 beyond it
            else:
                assert e_raw > 1.02 * e_sig          # the raw error is biased by the noise
                ratios[amp].append(e_b / e_sig)
    for amp, rs in ratios.items():
        assert np.mean(rs) == pytest.approx(1.0, abs=0.03), (amp, rs)
        assert np.all(np.abs(np.array(rs) - 1.0) < 0.12), (amp, rs)
    assert error_beyond_noise(0.3, 0.4) == 0.0 and error_beyond_noise(5.0, 3.0) == 4.0
    with pytest.raises(ValueError, match="floor"):
        error_beyond_noise(1.0, -1.0)


def test_generator_draws_the_effect_and_its_flight():
    drawn = {hidden_flight(s, excite=True, duration_s=1.0, settle_s=0.0).names[0]
             for s in range(12)}
    assert len(drawn) >= 5                       # the effect itself is drawn, not fixed
    a, b = (hidden_flight(3, excite=True, duration_s=2.0) for _ in range(2))
    assert a.names == b.names and a.log.data.equals(b.log.data)      # seeded
    hf = hidden_flight(0, names=["quadratic_drag"], excite=True, duration_s=1.0)
    assert hf.flight["controller"].name == "speed-sweep"
    with pytest.raises(KeyError, match="noise"):
        hidden_flight(0, names=[], noise={"pixels": 1.0})


def test_target_columns_carry_odometry_noise_and_diagnosis_survives_it():
    exact = hidden_flight(8, names=["torque_bias"], noise={"target_p_m": 0.0,
                                                           "target_v_mps": 0.0})
    noisy = hidden_flight(8, names=["torque_bias"], noise={"target_p_m": 0.05,
                                                           "target_v_mps": 0.05})
    dtv = noisy.log.data[["tvx", "tvy"]].to_numpy() - exact.log.data[["tvx", "tvy"]].to_numpy()
    assert dtv.std() == pytest.approx(0.05, rel=0.1)
    # the camera effects are fitted against the target columns: still found through 5 cm noise
    hf = hidden_flight(10, names=["camera_tilt"], noise={"target_p_m": 0.05,
                                                        "target_v_mps": 0.05})
    d = diagnose(hf.log)
    assert d.findings[0].name == "camera_tilt" and d.findings[0].status == "significant", \
        d.table()


def test_fitted_parameters_match_the_injected_formula():
    hf = hidden_flight(8, names=["torque_bias"])
    f = diagnose(hf.log).finding("torque_bias")
    e = hf.effects[0]
    assert f.params["com_x_m"] == pytest.approx(e.com_x_m, rel=0.05)
    assert f.params["com_y_m"] == pytest.approx(e.com_y_m, rel=0.05)


@pytest.mark.parametrize("seed", [1, 9, 13])
def test_fitted_focal_scale_matches_the_injected_one(seed):
    """On the flight that excites it (a hover above the ground vehicle's path: the marker
    sweeps the image) the focal scale is recovered within 0.02. What is left is the
    errors-in-variables bias of the closed-loop pose noise, which is in the projection the
    residual is taken against *and* in the regressor: the fitted deviation is low by about
    var(pose noise in px) / var(pixel), 0.002-0.015 here (on the tracking lemniscate, where the
    marker stays near the image centre, it was 0.03)."""
    hf = hidden_flight(seed, names=["camera_focal"], excite=True)
    f = diagnose(hf.log).finding("camera_focal")
    assert f.params["scale"] == pytest.approx(hf.effects[0].scale, abs=0.02)


def test_clean_flight_flags_nothing():
    d = diagnose(hidden_flight(0, names=[]).log)
    assert not d.significant, d.table()


def test_two_effects_at_once_are_both_found():
    hf = hidden_flight(1, names=["wind", "torque_bias"])
    d = diagnose(hf.log)
    assert {"wind", "torque_bias"} <= {f.name for f in d.significant}, d.table()
    for ch in ("translational", "rotational"):      # each effect's channel: the error halves
        assert_error_halves(d, hf, ch)


def test_ground_effect_at_4m_cannot_tell():
    hf = hidden_flight(2, names=["ground_effect"])
    f = diagnose(hf.log).finding("ground_effect")
    assert f.status == "cannot tell" and "landing" in f.message


def _hand_written_log(tmp_path, k_drag=0.4, rate_hz=100.0, sigma_v=0.003, seed=0):
    """A rigid body integrated here (not our simulator), with rotor drag, at another rate."""
    rng = np.random.default_rng(seed)
    m, g, J = 2.0, 9.81, np.array([0.02, 0.02, 0.04])
    dt, n, sub = 1.0 / rate_hz, int(30 * rate_hz), 20
    t = np.arange(n) * dt
    roll = 0.15 * np.sin(2 * np.pi * 0.23 * t)
    pitch = 0.12 * np.sin(2 * np.pi * 0.31 * t + 1.0)
    v = np.zeros(3)
    rows = []
    for k in range(n):
        cr, sr, cp, sp = np.cos(roll[k]), np.sin(roll[k]), np.cos(pitch[k]), np.sin(pitch[k])
        R = np.array([[cp, sr * sp, cr * sp], [0, cr, -sr], [-sp, sr * cp, cr * cp]])
        T = m * g / (cr * cp) + 0.5 * np.sin(2 * np.pi * 0.5 * t[k])
        from pinnvs.frames import rotmat_to_quat
        q = rotmat_to_quat(R)
        w = np.array([np.gradient(roll, dt)[k], np.gradient(pitch, dt)[k], 0.0])
        rows.append([t[k], 0, 0, 5, *(v + rng.normal(0, sigma_v, 3)), *q, *w, T, 0, 0, 0])
        for _ in range(sub):
            a = R[:, 2] * T / m - np.array([0, 0, g]) - R @ (np.array([k_drag, k_drag, 0.0])
                                                           * (R.T @ v)) / m
            v = v + a * dt / sub
    cols = ["t", "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
            "thrust", "mx", "my", "mz"]
    df = pd.DataFrame(rows, columns=cols)
    path = tmp_path / "hand.csv"
    df.to_csv(path, index=False)
    (tmp_path / "hand.json").write_text(json.dumps({"mass": m, "inertia": J.tolist(), "g": g,
                                                    "dt": dt}))
    return path


def test_hand_written_csv_log_through_the_command_line(tmp_path):
    from pinnvs.cli import main
    path = _hand_written_log(tmp_path)
    out = tmp_path / "out.json"
    assert main(["diagnose", str(path), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    first = res["effects"][0]
    assert first["name"] == "linear_drag" and first["significant"]
    assert first["params"]["k_xy"] == pytest.approx(0.4, rel=0.1)
    assert res["error_after"]["translational"] < 0.5 * res["error_before"]["translational"]
    assert {"translational", "rotational"} <= set(res["error_before"])
    for key in ("error_beyond_noise_before", "error_beyond_noise_after"):
        assert set(res[key]) == set(res["error_before"])
    assert res["error_beyond_noise_after"]["translational"] \
        <= res["error_after"]["translational"]


def test_malformed_log_is_named(tmp_path):
    path = _hand_written_log(tmp_path)
    df = pd.read_csv(path).drop(columns=["vz"])
    df.to_csv(path, index=False)
    with pytest.raises(LogError, match="'vz'"):
        load_log(path)
    from pinnvs.cli import main
    assert main(["diagnose", str(path)]) == 2


@pytest.mark.parametrize("seed", [1, 21, 2])
def test_a_log_at_another_rate_is_diagnosed_alike(seed):
    """Nothing may depend on our 50 Hz: the same hidden-effect flights logged at 25 Hz
    (thrust scale, motor lag, focal scale) are found and their errors halve. (At 10 Hz the
    thrust scale turns ambiguous with a vertical force and a 60 ms motor lag's error no
    longer halves: a 100 ms log interval is longer than the lag.)"""
    hf = hidden_flight(seed, excite=True, log_hz=25.0)
    assert np.median(np.diff(hf.log.t)) == pytest.approx(0.04)
    d = diagnose(hf.log)
    name = hf.names[0]
    assert [(f.name, f.status) for f in d.significant] == [(name, "significant")], d.table()
    assert_error_halves(d, hf, AFFECTED_CHANNEL[name])
