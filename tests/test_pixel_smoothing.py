"""The offline pixel fit D is built with (:func:`pinnvs.measured.smooth_pixel_states`), against
closed forms: a quadratic track is recovered exactly, white pixel noise is cut by the factor a
least-squares slope has, stretches split at gaps, and the one-step correlation of the causal
2-point rate (the reason for the fit) is -0.5 while the fit's is near 0 at one step."""
import numpy as np
import pytest

from pinnvs.augmented import StateLayout
from pinnvs.measured import smooth_pixel_states

LAY = StateLayout(4)
DT = 0.02


def _states(r):
    """Rows (one frame each) with pixels ``r (N, 8)`` and the causal 2-point rate."""
    N = len(r)
    eta = np.zeros((N, LAY.size))
    eta[:, LAY.r] = r
    eta[1:, LAY.r_dot] = np.diff(r, axis=0) / DT
    eta[0, LAY.r_dot] = np.nan
    valid = np.ones(N, bool)
    valid[0] = False
    return eta, valid, DT * np.arange(N), np.ones(N, bool)


def test_quadratic_track_is_recovered_exactly():
    t = DT * np.arange(60)
    a, b, c = np.linspace(-50, 50, 8), np.linspace(-20, 30, 8), np.linspace(5, -5, 8)
    r = a + b * t[:, None] + c * t[:, None] ** 2
    eta, valid, image_t, new = _states(r)
    out, ok = smooth_pixel_states(eta, valid, image_t, new, window_s=0.12)
    assert ok[1:].all() and not ok[0]     # a row the causal estimate calls invalid stays so
    assert np.isfinite(out[0, LAY.r_dot]).all()       # (its fitted rate exists)
    np.testing.assert_allclose(out[:, LAY.r], r, atol=1e-9)
    np.testing.assert_allclose(out[:, LAY.r_dot], b + 2 * c * t[:, None], atol=1e-8)
    # the causal rate is the mean over the last frame: off by -c dt exactly
    np.testing.assert_allclose(eta[1:, LAY.r_dot] - (b + 2 * c * t[1:, None]),
                               np.broadcast_to(-c * DT, (59, 8)), atol=1e-9)


def test_white_noise_falls_by_the_least_squares_factor_and_decorrelates():
    rng = np.random.default_rng(3)
    N, sigma = 4000, 0.5
    r = sigma * rng.standard_normal((N, 8))           # a still marker, noisy corners [px]
    eta, valid, image_t, new = _states(r)
    out, ok = smooth_pixel_states(eta, valid, image_t, new, window_s=0.12, order=2)
    causal = eta[1:, LAY.r_dot].ravel()
    fit = out[3:-3, LAY.r_dot]                        # interior: the full 7-frame window
    # a slope's sd from 7 equally spaced frames (quadratic fit: same as linear at the centre)
    k = np.arange(-3, 4) * DT
    sd_slope = sigma / np.sqrt(np.sum(k ** 2))
    assert np.std(causal) == pytest.approx(np.sqrt(2) * sigma / DT, rel=0.05)
    assert np.std(fit) == pytest.approx(sd_slope, rel=0.05)
    # one-step correlation of the state's rate with the next one: -0.5 causal, ~0.4 (window
    # overlap, positive, not the -0.5 that makes a model learn the rate vanishes) fitted
    c_causal = np.corrcoef(eta[1:-1, LAY.r_dot].ravel(), eta[2:, LAY.r_dot].ravel())[0, 1]
    c_fit = np.corrcoef(fit[:-1].ravel(), fit[1:].ravel())[0, 1]
    assert c_causal == pytest.approx(-0.5, abs=0.03)
    assert c_fit > 0.2


def test_stretches_split_at_unseen_frames_and_short_stretches_stay_invalid():
    t = DT * np.arange(40)
    r = np.tile(3.0 * t[:, None], (1, 8))            # 3 px/s on every coordinate
    eta, valid, image_t, new = _states(r)
    eta[20, LAY.r] = np.nan                           # the marker lost for one frame
    eta[20, LAY.r_dot] = np.nan
    valid[20] = False
    eta[21, LAY.r_dot] = np.nan                       # (the causal rate restarts)
    valid[21] = False
    out, ok = smooth_pixel_states(eta, valid, image_t, new, window_s=0.12)
    assert not ok[20]
    assert ok[22:].all() and ok[1:20].all()
    np.testing.assert_allclose(out[ok][:, LAY.r_dot], 3.0, atol=1e-9)
    # a stretch of 2 frames cannot carry a quadratic: invalid
    eta2, valid2, image_t2, new2 = _states(r[:2])
    _, ok2 = smooth_pixel_states(eta2, valid2, image_t2, new2, window_s=0.12)
    assert not ok2.any()
    with pytest.raises(ValueError, match="window_s"):
        smooth_pixel_states(eta, valid, image_t, new, window_s=0.0)
