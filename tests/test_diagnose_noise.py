"""The noise floor of the diagnosis: what it counts as noise, and what it must not."""
import numpy as np
import pytest
from scipy.signal import savgol_coeffs

from pinnvs.diagnose import diagnose
from pinnvs.diagnose.data import (channel_floor, integrated_residual, prepare, rate_noise,
                                  robust_noise_sigma, smooth, smoothed_rate_floor,
                                  smoothing_window)
from pinnvs.experiments.excite import excitation_flight
from pinnvs.experiments.hidden import AFFECTED_CHANNEL, EKF_LIKE, error_fall, hidden_flight

DT = 0.02                                   # 50 Hz


def _gauss_markov(rng, n, sigma, tau_s):
    phi = np.exp(-DT / tau_s)
    e = np.empty(n)
    e[0] = sigma * rng.standard_normal()
    for k in range(1, n):
        e[k] = phi * e[k - 1] + np.sqrt(1 - phi ** 2) * sigma * rng.standard_normal()
    return e


def _white_only_floor(x, window):
    """The floor if the noise were white: second differences at one lag, through the filter
    (the estimator before the walk term)."""
    h = savgol_coeffs(window, 2)
    gain = np.sqrt(np.sum(np.diff(np.concatenate([[0.0], h, [0.0]])) ** 2)) / DT
    return robust_noise_sigma(x) * gain


def test_rate_noise_tells_white_noise_from_a_wandering_error():
    """White velocity noise: the floor is the white one and no walk is found. A Gauss-Markov
    error (an EKF's output, tau 0.5 s) is a random walk over a few samples: one-lag second
    differences see ~1/5 of its floor, the fitted walk sees all of it. Known answer: the RMS of
    the noise itself through the same filter, over 40 draws of 20 s."""
    rng = np.random.default_rng(3)
    w = smoothing_window(DT, 0.4)
    n = 1000
    t = np.arange(n) * DT
    for kind in ("white", "gauss-markov"):
        est, old, real = [], [], []
        for _ in range(40):
            e = (0.02 * rng.standard_normal(n) if kind == "white"
                 else _gauss_markov(rng, n, 0.02, 0.5))
            v = e + 0.3 * np.sin(1.1 * t)           # a smooth motion on top
            est.append(smoothed_rate_floor(v[:, None], DT, w)[0])
            old.append(_white_only_floor(v[:, None], w)[0])
            real.append(np.sqrt(np.mean(smooth(np.diff(e) / DT, w)[w:-w] ** 2)))
        ratio = np.mean(est) / np.mean(real)
        assert ratio == pytest.approx(1.0, abs=0.1), (kind, ratio)
        s_w, q = rate_noise(v[:, None], DT)
        if kind == "white":
            assert q[0] == 0.0 and s_w[0] == pytest.approx(0.02, rel=0.1)
        else:
            assert q[0] > 0 and np.mean(old) < 0.35 * np.mean(real)   # white-only: blind


def test_integrated_residual_is_the_measurement_noise_for_an_exact_model():
    rng = np.random.default_rng(0)
    t = np.arange(501) * DT
    v_true = np.column_stack([np.sin(t), np.cos(2 * t), 0.1 * t])
    a_true_mean = np.diff(v_true, axis=0) / DT        # exact mean acceleration per interval
    noise = 0.02 * rng.standard_normal(v_true.shape)
    v = v_true + noise
    y = integrated_residual(np.diff(v, axis=0) / DT, a_true_mean, np.full(500, DT))
    np.testing.assert_allclose(y, noise - noise[0], atol=1e-12)


def test_floor_does_not_count_the_commanded_motion_as_noise():
    """A clean flight on typical closed-loop noise (0.005 rad/s white on the rates): the
    vehicle's roll and pitch rates jitter with the commands the noisy estimates cause.
    Second differences of the logged rates count that as noise (2.4x the injected sd on our
    logs); on the model's integrated residual the estimate is the injected 0.005 rad/s."""
    hf = hidden_flight(2, names=[])
    ld = prepare(hf.log)
    sd = hf.flight["noise"]["w_radps"]
    np.testing.assert_allclose(ld.sigma_meas["alpha_body"], sd, rtol=0.12)
    assert np.max(robust_noise_sigma(hf.log.w_body)[:2]) > 1.5 * sd
    np.testing.assert_allclose(ld.sigma_meas["accel_world"], hf.flight["noise"]["v_mps"],
                               rtol=0.12)


def test_floor_under_ekf_like_estimator_errors():
    """Under Gauss-Markov estimator errors (EstimatorNoise.ekf_like: 2 cm/s, tau 0.5 s) a clean
    flight's held-out raw error is pure noise: the floor is within 25 % of it (the white-only
    estimate would be ~1/5 of it), and nothing is flagged."""
    hf = hidden_flight(1, names=[], noise=EKF_LIKE, **excitation_flight("motor_lag", 20, 1))
    d = diagnose(hf.log)
    assert d.heldout_floor["translational"] == pytest.approx(d.error_before["translational"],
                                                             rel=0.25)
    white_only = channel_floor(_white_only_floor(d.data.noise_src["accel_world"],
                                                 d.data.window), "accel_world")
    assert white_only < 0.35 * d.error_before["translational"]
    assert not d.significant, d.table()


def test_an_effect_seen_in_too_few_parts_of_the_flight_is_not_flagged():
    """The speed sweep flies 3 m beside the ground vehicle: the marker passes through the
    image in ~10 % of the samples, in two of the five cross-validation blocks. A fit to those
    passes used to flag camera_focal and camera_tilt beside the drag (and made the held-out
    pixel error 8x worse); now they are not flagged (the corner accelerations' floor is
    estimated on their residual, which holds the pose noise of the prediction, and an effect
    must hold in 3 of the 5 blocks). Also 40 s of the same flight (3 of 5 blocks see the
    marker)."""
    for seed, dur in ((30, 20.0), (23, 40.0)):
        hf = hidden_flight(seed, excite=True, duration_s=dur)
        assert hf.flight["controller"].name == "speed-sweep"
        d = diagnose(hf.log)
        assert [f.name for f in d.significant] == hf.names, d.table()
        assert d.error_after["pixel"] <= 1.05 * d.error_before["pixel"], d.table()


@pytest.mark.parametrize("seed", [1, 7, 21, 28])
def test_drawn_effect_found_under_ekf_like_estimator_errors(seed):
    """The issue's test under Gauss-Markov (EKF-like) estimator errors instead of white ones:
    ranked first, significant, error halved. (Not asserted: nothing else flagged -- in 4 of
    8 torque-bias tracking flights of seeds 0-59 a small camera_focal, delta 0.03-0.05, is
    flagged beside it: pose errors correlated over 0.5 s reach the image through the
    controller's feedback, an errors-in-variables bias of the marker-centre fit.)"""
    hf = hidden_flight(seed, excite=True, noise=EKF_LIKE)
    d = diagnose(hf.log)
    name = hf.names[0]
    assert d.findings[0].name == name and d.findings[0].status == "significant", d.table()
    fall = error_fall(d, hf, AFFECTED_CHANNEL[name])
    assert fall.halved, f"{fall}\n{d.table()}"


def test_a_real_effect_seen_in_two_parts_of_the_fit_is_cannot_tell():
    """A real mount tilt on the speed sweep, which sees the marker in ~7 % of the samples, in
    2 of the 5 cross-validation blocks: the diagnosis does not flag it from so little and
    says that the data cannot tell (the rule of 3 blocks), not that it is absent."""
    hf = hidden_flight(1, names=["camera_tilt"], **excitation_flight("drag", 20, 1))
    assert hf.log.col("visible").mean() < 0.15
    f = diagnose(hf.log).finding("camera_tilt")
    assert f.status == "cannot tell" and "2 of the 5 parts of the fit" in f.message, f.message
