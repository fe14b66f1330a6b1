"""Tracking metrics of a flight: %DTW (the paper's, Section VI-C, ref. [37]) and the RMS error.

The paper measures every result as a "percentage dynamic time warping" error: the DTW between
what the quadrotor flew and what the AGV drove, as a percentage of the DTW of a reference run
(Table II: the image PID on the nominal model; Tables IV-VII: the NMPC on the nominal model).
It prints no formula, no sampling, window or normalisation. Ours, fixed here once:

1. **Signals.** The quadrotor's *ground track* ``p(t) = (x, y)`` [m] (the log's ``x y``: the
   state estimate, world ENU; the altitude is not compared) against the AGV's *path*
   ``q(t) = (tx, ty)`` [m] (the log's ``tx ty``: the marker centre the AGV reports), from the
   same flight.
2. **Start-up transient excluded.** Samples with ``t < t_0 + skip_s`` are dropped
   (``skip_s = 2 s`` by default): every flight starts at rest above a moving AGV, and the
   first seconds measure how the controller catches up, not how it tracks.
3. **Common sampling.** Both series are resampled, by linear interpolation in time, onto one
   uniform grid at ``rate_hz = 25 Hz`` from ``t_0 + skip_s`` to the last sample, so that the
   value does not depend on the log's rate (a 50 Hz and a 25 Hz log of the same flight agree)
   and the two series have the same length ``n``.
4. **DTW.** ``D = min over warping paths W of sum_{(i, j) in W} || p_i - q_j ||_2`` [m]: the
   Euclidean distance between matched samples (``inner_dist="euclidean"``: a sum of
   distances, not the square root of a sum of squares), steps (1, 0), (0, 1), (1, 1) without
   weights, computed by :func:`dtaidistance.dtw_ndim.distance` in its C implementation
   (``use_c=True``), with a Sakoe-Chiba band of ``window_s = 2 s``: only pairs
   ``|i - j| <= window_s * rate_hz`` may match (dtaidistance's ``window = that + 1``). The
   band keeps a lagging vehicle from being matched to another lap of a closed path.
5. **Normalisation.** ``d = D / n`` [m]: the DTW per sample, so flights of different lengths
   compare. ``%DTW = 100 d_run / d_ref``, both computed with the same settings.

A flight that diverged (the log's sidecar ``status == "diverged"``) has ``d = inf``.

>>> import numpy as np
>>> a = np.zeros((4, 2)); b = a + [3.0, 4.0]
>>> dtw_distance(a, b)      # four pairs matched, each 5 m apart
20.0
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["DTWSettings", "DEFAULT_DTW", "MetricError", "dtw_distance", "dtw_alignment",
           "ground_track", "track_dtw", "percent_dtw", "rms_tracking_error"]


class MetricError(ValueError):
    """The series given to a metric are not usable (empty, NaN, wrong shape, ...)."""


@dataclass(frozen=True)
class DTWSettings:
    """How :func:`track_dtw` turns a flight into one number (see the module docstring).

    Attributes:
        rate_hz: the common sampling rate both series are resampled to [Hz].
        window_s: Sakoe-Chiba half-width [s] (``None``: no band).
        skip_s: start-up transient dropped from the start of the flight [s].
    """

    rate_hz: float = 25.0
    window_s: float | None = 2.0
    skip_s: float = 2.0

    def __post_init__(self) -> None:
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)):
            raise MetricError(f"rate_hz must be a positive number [Hz], got {self.rate_hz!r}")
        if self.window_s is not None and not (self.window_s >= 0 and
                                              math.isfinite(self.window_s)):
            raise MetricError(f"window_s must be >= 0 [s] or None, got {self.window_s!r}")
        if not (self.skip_s >= 0 and math.isfinite(self.skip_s)):
            raise MetricError(f"skip_s must be >= 0 [s], got {self.skip_s!r}")

    @property
    def window_samples(self) -> int | None:
        """dtaidistance's ``window``: pairs with ``|i - j| < window`` may match."""
        if self.window_s is None:
            return None
        return int(round(self.window_s * self.rate_hz)) + 1


#: the settings every result of the book uses
DEFAULT_DTW = DTWSettings()


def _series(s, name: str) -> np.ndarray:
    arr = np.asarray(s, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise MetricError(f"{name} must be a series of shape (n,) or (n, d), got shape "
                          f"{arr.shape}")
    if arr.shape[0] == 0:
        raise MetricError(f"{name} is empty (0 samples)")
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise MetricError(f"{name} has a non-finite value ({arr[i, j]}) at sample {i}, "
                          f"dimension {j}")
    return np.ascontiguousarray(arr)


def _pair(a, b) -> tuple[np.ndarray, np.ndarray]:
    a, b = _series(a, "first series"), _series(b, "second series")
    if a.shape[1] != b.shape[1]:
        raise MetricError(f"the two series have different dimensions: {a.shape[1]} and "
                          f"{b.shape[1]} (shapes {a.shape} and {b.shape})")
    return a, b


def dtw_distance(a, b, window: int | None = None) -> float:
    """DTW between two series, the sum of Euclidean distances along the best warping path.

    Args:
        a, b: series (n, d) and (m, d) (or (n,), (m,)), any unit (the result has it).
        window: dtaidistance's Sakoe-Chiba ``window``: pairs with ``|i - j| < window`` may
            match (1: the diagonal only); ``None``: no band.
    Returns:
        ``min_W sum_{(i, j) in W} ||a_i - b_j||_2`` (dtaidistance's C implementation).
    Raises:
        MetricError: empty series, non-finite values, different dimensions, or a band too
            narrow for the lengths (``window <= |n - m|``).
    """
    from dtaidistance import dtw, dtw_ndim

    a, b = _pair(a, b)
    if window is not None:
        window = int(window)
        if window < 1:
            raise MetricError(f"window must be >= 1 sample (1 = the diagonal), got {window}")
        if window <= abs(len(a) - len(b)):
            raise MetricError(f"window {window} cannot join series of {len(a)} and {len(b)} "
                              f"samples: it must exceed their length difference")
    if not dtw.try_import_c(verbose=False):   # pragma: no cover - the wheel ships it
        raise RuntimeError("dtaidistance's C library is not available (reinstall "
                           "dtaidistance from a wheel)")
    return float(dtw_ndim.distance(a, b, window=window, use_c=True, inner_dist="euclidean"))


def dtw_alignment(a, b, window: int | None = None) -> tuple[list[tuple[int, int]], float]:
    """The best warping path ``[(i, j), ...]`` and its DTW (as :func:`dtw_distance`), for plots.

    dtaidistance 2.5's C ``warping_path`` ignores ``inner_dist``; the full C cost matrix
    (``warping_paths``) honours it, and :func:`dtaidistance.dtw.best_path` reads the path
    from it (O(n m) memory: for figures, not for sweeps).
    """
    from dtaidistance import dtw, dtw_ndim

    a, b = _pair(a, b)
    d, paths = dtw_ndim.warping_paths(a, b, window=window, use_c=True, inner_dist="euclidean")
    return [(int(i), int(j)) for i, j in dtw.best_path(paths)], float(d)


def ground_track(log, settings: DTWSettings = DEFAULT_DTW
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The quadrotor's ground track and the AGV's path on the metric's common grid.

    Args:
        log: a :class:`~pinnvs.logs.FlightLog` with target columns ``tx ty``.
        settings: the grid (``rate_hz``) and the transient dropped (``skip_s``).
    Returns:
        ``t`` (n,) [s], ``track`` (n, 2) [m] (``x y``), ``path`` (n, 2) [m] (``tx ty``).
    Raises:
        MetricError: no target columns, or nothing left after ``skip_s``.
    """
    cols = getattr(log, "data", None)
    if cols is None or not all(c in cols.columns for c in ("x", "y", "tx", "ty")):
        raise MetricError("the log needs the columns x, y (the quadrotor) and tx, ty (the "
                          "AGV's path) [m]")
    t = log.col("t")
    t0 = float(t[0]) + settings.skip_s
    t1 = float(t[-1])
    if t1 < t0:
        raise MetricError(f"the flight is {t1 - t[0]:.3g} s long: nothing is left after the "
                          f"start-up transient skip_s = {settings.skip_s:g} s")
    n = int(math.floor((t1 - t0) * settings.rate_hz + 1e-9)) + 1
    grid = t0 + np.arange(n) / settings.rate_hz
    track = np.column_stack([np.interp(grid, t, log.col(c)) for c in ("x", "y")])
    path = np.column_stack([np.interp(grid, t, log.col(c)) for c in ("tx", "ty")])
    return grid, track, path


def track_dtw(log, settings: DTWSettings = DEFAULT_DTW) -> float:
    """A flight's DTW per sample ``d = D / n`` [m] (the module docstring's steps 1-5).

    ``inf`` for a flight whose sidecar says ``status: diverged``.
    """
    if getattr(log, "meta", {}).get("status") == "diverged":
        return math.inf
    _, track, path = ground_track(log, settings)
    return dtw_distance(track, path, settings.window_samples) / len(track)


def rms_tracking_error(log, settings: DTWSettings = DEFAULT_DTW) -> float:
    """RMS of ``||(x, y) - (tx, ty)||`` [m] at equal times, on the metric's grid (no warping)."""
    if getattr(log, "meta", {}).get("status") == "diverged":
        return math.inf
    _, track, path = ground_track(log, settings)
    return float(np.sqrt(np.mean(np.sum((track - path) ** 2, axis=1))))


def percent_dtw(run, reference, settings: DTWSettings = DEFAULT_DTW) -> float:
    """``%DTW = 100 d_run / d_ref``: a run's DTW as a percentage of a reference run's.

    Args:
        run, reference: flight logs, or their DTW per sample ``d`` [m] already computed
            (:func:`track_dtw` with the same ``settings``).
    Raises:
        MetricError: the reference's DTW is zero, negative or not finite.
    """
    d_run = float(run) if isinstance(run, (int, float, np.floating)) else track_dtw(run, settings)
    d_ref = (float(reference) if isinstance(reference, (int, float, np.floating))
             else track_dtw(reference, settings))
    if not (d_ref > 0 and math.isfinite(d_ref)):
        raise MetricError(f"the reference run's DTW must be a positive finite number [m], got "
                          f"{d_ref!r}")
    if math.isnan(d_run) or d_run < 0:
        raise MetricError(f"the run's DTW must be >= 0 [m], got {d_run!r}")
    return 100.0 * d_run / d_ref
