"""%DTW: dtaidistance's C DTW against closed forms and a second (plain) implementation."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from pinnvs.experiments.metrics import (DEFAULT_DTW, DTWSettings, MetricError, dtw_alignment,
                                        dtw_distance, ground_track, percent_dtw,
                                        rms_tracking_error, track_dtw)


def dp_dtw(a, b, window=None):
    """The textbook O(n m) recursion, written here only as the check of dtaidistance:
    D[i, j] = ||a_i - b_j|| + min(D[i-1, j], D[i, j-1], D[i-1, j-1]), pairs |i - j| < window."""
    a = np.asarray(a, float).reshape(len(a), -1)
    b = np.asarray(b, float).reshape(len(b), -1)
    n, m = len(a), len(b)
    D = np.full((n + 1, m + 1), np.inf)
    D[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            if window is not None and abs(i - j) >= window:
                continue
            c = math.dist(a[i - 1], b[j - 1])
            D[i, j] = c + min(D[i - 1, j], D[i, j - 1], D[i - 1, j - 1])
    return D[n, m]


def test_identical_series_have_zero_dtw():
    a = np.random.default_rng(0).normal(size=(40, 2))
    assert dtw_distance(a, a) == 0.0
    assert dtw_distance(a, a, window=3) == 0.0


def test_constant_offset_between_straight_tracks_is_n_times_the_offset():
    # two equal-length straight tracks, the second shifted sideways by d: every warping path
    # other than the diagonal adds pairs at least d apart, so DTW = n d exactly
    n, d = 50, 0.37
    x = np.linspace(0.0, 5.0, n)
    a = np.column_stack([x, np.zeros(n)])
    b = np.column_stack([x, np.full(n, d)])
    assert dtw_distance(a, b) == pytest.approx(n * d, rel=1e-12)
    assert dtw_distance(a, b, window=1) == pytest.approx(n * d, rel=1e-12)


def test_time_shifted_sine_is_absorbed_inside_the_band_and_not_outside():
    # a sine delayed by k samples: within a band wider than k, DTW matches it back and only the
    # ends (k samples each side that have no partner) cost; a band narrower than k cannot
    t = np.arange(200) * 0.05
    k = 6
    a = np.sin(t)
    b = np.sin(t - k * 0.05)
    wide, narrow = dtw_distance(a, b, window=k + 2), dtw_distance(a, b, window=2)
    lockstep = np.abs(a - b).sum()
    assert wide < 0.2 * lockstep
    assert narrow > 0.5 * lockstep
    assert wide == pytest.approx(dp_dtw(a, b, k + 2), rel=1e-12)
    assert narrow == pytest.approx(dp_dtw(a, b, 2), rel=1e-12)


@pytest.mark.parametrize("window", [None, 1, 2, 4, 9])
def test_dtaidistance_agrees_with_the_plain_recursion(window):
    rng = np.random.default_rng(7)
    a = rng.normal(size=(35, 2))
    b = rng.normal(size=(31, 2))
    if window is not None and window <= 4:
        with pytest.raises(MetricError, match="length difference"):
            dtw_distance(a, b, window=window)
        b = rng.normal(size=(35, 2))
    assert dtw_distance(a, b, window=window) == pytest.approx(dp_dtw(a, b, window), rel=1e-12)


def test_alignment_path_sums_to_the_distance():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(30, 2)), rng.normal(size=(30, 2))
    path, d = dtw_alignment(a, b, window=5)
    assert d == pytest.approx(dtw_distance(a, b, window=5), rel=1e-12)
    assert sum(math.dist(a[i], b[j]) for i, j in path) == pytest.approx(d, rel=1e-9)
    assert path[0] == (0, 0) and path[-1] == (29, 29)
    assert all(abs(i - j) < 5 for i, j in path)


@pytest.mark.parametrize("a, b, match", [
    (np.zeros((0, 2)), np.zeros((3, 2)), "first series is empty"),
    (np.zeros((3, 2)), np.array([[0, 0], [np.nan, 1.0]]), "second series has a non-finite "
                                                           "value .* sample 1, dimension 0"),
    (np.zeros((3, 2)), np.zeros((3, 3)), "different dimensions: 2 and 3"),
    (np.zeros((3, 2, 2)), np.zeros((3, 2)), "shape"),
])
def test_bad_series_are_named(a, b, match):
    with pytest.raises(MetricError, match=match):
        dtw_distance(a, b)


def _log(t, xy, txy, status="ok"):
    """A minimal stand-in for a FlightLog: the metric reads only ``data``, ``col`` and ``meta``."""
    class L:
        data = pd.DataFrame({"t": t, "x": xy[:, 0], "y": xy[:, 1], "tx": txy[:, 0],
                             "ty": txy[:, 1]})
        meta = {"status": status}

        def col(self, c):
            return self.data[c].to_numpy(float)
    return L()


def _circle(t, r=1.0, w=0.5):
    return np.column_stack([r * np.cos(w * t), r * np.sin(w * t)])


def test_percent_dtw_of_a_known_offset_and_rate_independence():
    # the vehicle flies a circle of radius r + d around the AGV's circle of radius r, at the
    # same angle: every point of the one is at least d from every point of the other, and the
    # diagonal pairs are exactly d apart, so the DTW per sample is exactly d; %DTW of offset 2d
    # against offset d is 200 %
    t50 = np.arange(0, 20.0 + 1e-9, 0.02)
    path = _circle(t50)
    one = _log(t50, _circle(t50, r=1.1), path)
    two = _log(t50, _circle(t50, r=1.2), path)
    assert track_dtw(one) == pytest.approx(0.1, rel=1e-9)
    assert percent_dtw(two, one) == pytest.approx(200.0, rel=1e-9)
    assert percent_dtw(one, one) == 100.0
    # the same flight logged at 25 Hz instead of 50 Hz: the same number (the common grid)
    t25 = t50[::2]
    assert track_dtw(_log(t25, _circle(t25, r=1.1), _circle(t25))) == \
        pytest.approx(0.1, rel=1e-9)
    assert rms_tracking_error(one) == pytest.approx(0.1, rel=1e-9)
    # a translation by the same 0.1 m: where it lies along the path, warping absorbs it,
    # so the DTW is below the offset while the RMS error is the offset
    shifted = _log(t50, path + [0.1, 0.0], path)
    assert rms_tracking_error(shifted) == pytest.approx(0.1, rel=1e-9)
    assert 0.03 < track_dtw(shifted) < 0.1


def test_a_lag_is_forgiven_by_dtw_but_not_by_the_rms_error():
    t = np.arange(0, 20.0 + 1e-9, 0.02)
    lag = _log(t, _circle(t - 0.5), _circle(t))
    assert track_dtw(lag) < 0.2 * rms_tracking_error(lag)


def test_transient_is_skipped_and_the_grid_is_as_documented():
    t = np.arange(0, 10.0 + 1e-9, 0.02)
    xy = _circle(t)
    xy[t < 2.0] += 5.0          # a wild start-up, inside skip_s
    log = _log(t, xy, _circle(t))
    grid, track, path = ground_track(log)
    assert grid[0] == pytest.approx(2.0) and grid[-1] == pytest.approx(10.0)
    assert len(grid) == 8 * 25 + 1
    assert track_dtw(log) < 1e-12
    assert track_dtw(log, DTWSettings(skip_s=0.0)) > 0.1


def test_bad_logs_and_references_are_named():
    t = np.arange(0, 1.0, 0.02)
    short = _log(t, _circle(t), _circle(t))
    with pytest.raises(MetricError, match="nothing is left after the start-up transient"):
        track_dtw(short)
    assert track_dtw(_log(t, _circle(t), _circle(t), status="diverged")) == math.inf
    with pytest.raises(MetricError, match="reference run's DTW must be a positive"):
        percent_dtw(0.1, 0.0)
    with pytest.raises(MetricError, match="rate_hz must be a positive"):
        DTWSettings(rate_hz=0)
    assert DEFAULT_DTW.window_samples == 51
