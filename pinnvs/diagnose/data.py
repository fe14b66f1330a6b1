"""From a flight log to what diagnosis compares: interval signals, measured accelerations, noise.

**Derivatives.** A log row holds the measured state at ``t_k`` and the command the controller
sent then, held until ``t_{k+1}``. The measured mean acceleration over that interval is the
exact one-step velocity difference ``a_k = (v_{k+1} - v_k) / dt_k`` (likewise
``alpha_k = (w_{k+1} - w_k) / dt_k`` in the body frame), and a model predicts it from the
state at the interval's midpoint and the command held over it: their difference is the
model's **one-step prediction error** in acceleration units. Velocities and rates in real logs
are noisy, and a difference amplifies noise, so every acceleration residual -- and, with the
same filter, every regressor it is fitted against -- is smoothed with a Savitzky-Golay filter
(polynomial order 2, window ``smooth_s``, 0.4 s by default, whatever the log's rate): the
filtered one-step difference is a Savitzky-Golay derivative of the velocity. Filtering
residual and regressors alike keeps the linear fit unbiased.

**Noise floor.** The measurement noise ``sigma`` of ``v`` (and ``w``, and the pixels) is
estimated from the data by a robust second-difference estimator, ``sigma`` = the clipped RMS
of ``Delta^2 x`` over ``sqrt(6)`` (:func:`robust_noise_sigma`; for a smooth signal plus white
noise, the second difference is dominated by the noise, whose variance it multiplies by 6). For ``v``
and ``w`` it runs on the model's residual integrated back to m/s and rad/s
(:func:`integrated_residual`: the measurement minus what the model predicts of its change),
not on ``v`` and ``w`` themselves: on a vehicle flown on noisy estimates, the controller's
commands jitter and the vehicle's true velocity and rate jitter with them, faster than any
smoothing; second differences of ``w`` count that commanded motion as noise (by ~2x on our
closed-loop logs), while the model predicts it from the logged commands. A state
estimate's error need not be white either: an EKF's wanders between its corrections, a
random walk over a few samples, which second differences at one lag hardly see; the
variance of second differences at lags 1..8 tells the two apart (:func:`rate_noise`).
White part and walk are carried through the exact linear filter (difference, divide by
``dt``, Savitzky-Golay) to give the noise floor of each residual component: "the model
fails" means a residual beyond that floor. The pixel residual's floor is likewise estimated
on the residual itself (its noise comes from the logged pose as much as from the pixels);
the corner accelerations' floor from the corners' own noise through the Savitzky-Golay second derivative. Both are
estimated again (:func:`refine_floors`) on the residual of the model a first diagnosis
found, with second differences at one sample and at 1 s (:func:`level_noise_sigma`): a pose
error correlated over ~0.5 s (an EKF's) hardly shows at one sample (there it read 1.45
against 2.4 px per axis on our EKF-like logs), and the corner accelerations' prediction
takes the logged, noisy pose, rates and target (on our closed-loop logs their residual holds
~40 px/s^2 of noise where the corners alone give ~10). No floor is taken below
:data:`RESOLUTION` (0.005 m/s^2, 0.005 rad/s^2, 0.1 px).

**Held-out floor and the error beyond noise.** The same estimator, run on the held-out rows
alone (:func:`heldout_floor`: the log rows from the split on, same filter gain, same
resolution limits), gives the noise floor of the held-out error, per component, in the
units of the residual after the same Savitzky-Golay filter. Per channel it combines as the
error does (:func:`channel_floor`: the root sum of squares over the components for the RMS of
a vector norm; the root mean square over the components for the corner accelerations). White
noise no model can predict adds its power to the residual's, so the part of a held-out RMS
error that a model *can* remove is the **error beyond noise** (:func:`error_beyond_noise`)
``e_beyond = sqrt(max(rms^2 - floor^2, 0))``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls
from scipy.signal import savgol_coeffs, savgol_filter
from scipy.stats import truncnorm

from ..camera import project, world_to_camera
from ..effects.image_motion import (marker_centre_px, measured_feature_accel,
                                    target_yaw_rate, window_ok)
from ..effects.signals import CHANNELS, Signals
from ..frames import R_BODY_CAM_NOMINAL, quat_normalize, quat_to_rotmat
from ..logs import FlightLog, LogError, params_from_sidecar

#: resolution floors: below these a residual is not called a model failure, however exact
#: the data (a simulator's log can be noise-free; no real model is right to 1e-6 m/s^2).
RESOLUTION = {"accel_world": 0.005, "alpha_body": 0.005, "pixel": 0.1, "pixel_accel": 1.0}

#: channels whose residual is not smoothed again: the marker-centre pixel (a position, compared
#: sample by sample) and the corner accelerations (already a Savitzky-Golay derivative, their
#: prediction built from the same filter's outputs)
UNSMOOTHED = ("pixel", "pixel_accel")

__all__ = ["RESOLUTION", "UNSMOOTHED", "LogData", "prepare", "smoothing_window",
           "robust_noise_sigma", "smooth", "height_over_surface_m", "smoothed_rate_floor",
           "rate_noise", "level_noise_sigma", "integrated_residual", "refine_floors",
           "heldout_floor", "channel_floor", "error_beyond_noise"]


@dataclass
class LogData:
    """A log made ready for comparison.

    Attributes:
        sig: :class:`~pinnvs.effects.signals.Signals` over the ``N`` intervals.
        meas: measured channels before smoothing: ``"accel_world"`` [m/s^2] (N, 3),
            ``"alpha_body"`` [rad/s^2] (N, 3), ``"pixel"`` [px] (N, 2) (NaN where unusable).
        window: Savitzky-Golay window [samples] (odd).
        floor: noise floor of each smoothed residual component, per channel.
        sigma_meas: estimated measurement noise of ``v`` [m/s], ``w`` [rad/s], pixels [px].
        noise_src: per channel, the per-row series whose noise gives its floor (``v`` and
            ``w`` per log row; the marker-centre residual [px] and the corners [px] per
            interval, NaN where unusable), for :func:`heldout_floor`.
    """

    sig: Signals
    meas: dict[str, np.ndarray]
    window: int
    floor: dict[str, np.ndarray]
    sigma_meas: dict[str, np.ndarray]
    noise_src: dict[str, np.ndarray] | None = None
    #: the logged commands mixed into rotor thrusts: which intervals were not achievable
    #: (:func:`pinnvs.diagnose.achievable.check_commands`)
    commands: "Commands | None" = None
    #: the state estimator the sidecar declares (its ``estimator`` key, validated by
    #: :func:`pinnvs.logs.validate_meta`): ``{"kind": "ekf", "correlation_time_s": ...}``
    #: when its errors are correlated; ``None`` when the sidecar says nothing
    estimator: dict | None = None

    def __len__(self) -> int:
        return len(self.sig)

    def smooth(self, x: np.ndarray) -> np.ndarray:
        return smooth(x, self.window)


def smoothing_window(dt_s: float, smooth_s: float) -> int:
    """Odd Savitzky-Golay window [samples] spanning about ``smooth_s`` [s] (at least 5)."""
    w = int(round(smooth_s / dt_s))
    w = max(w, 5)
    return w if w % 2 else w + 1


def smooth(x: np.ndarray, window: int) -> np.ndarray:
    """Savitzky-Golay smoothing (order 2) along time; NaNs are filled from neighbours first."""
    x = np.asarray(x, dtype=float)
    if len(x) < window:
        return x.copy()
    return savgol_filter(x, window, 2, axis=0, mode="interp")


#: clipping of the second differences in :func:`robust_noise_sigma` [robust sd]
NOISE_CLIP = 4.0
#: variance of a standard normal truncated to +-NOISE_CLIP (the clipped estimator's bias)
_CLIP_VAR = float(truncnorm.var(-NOISE_CLIP, NOISE_CLIP))


def _clipped_var(d: np.ndarray) -> np.ndarray:
    """Variance of each column of ``d`` about its median: the mean square within
    ``NOISE_CLIP`` robust sd (``MAD / 0.6745``), corrected for the clip (glitches beyond it
    are left out; unbiased for Gaussian noise)."""
    d = d[np.all(np.isfinite(d), axis=1)] if d.ndim > 1 else d[np.isfinite(d)]
    if len(d) == 0:
        return np.full(d.shape[1:], np.nan)
    dev = d - np.median(d, axis=0)
    s0 = np.median(np.abs(dev), axis=0) / 0.6745
    inside = np.abs(dev) <= NOISE_CLIP * s0
    n_in = np.maximum(inside.sum(axis=0), 1)
    v = np.sum(np.where(inside, dev, 0.0) ** 2, axis=0) / n_in / _CLIP_VAR
    return np.where(s0 > 0, v, 0.0)


def _second_difference(x: np.ndarray, lag: int) -> np.ndarray:
    """``x_{k+2 lag} - 2 x_{k+lag} + x_k`` along the first axis (NaN where a sample is)."""
    return x[2 * lag:] - 2.0 * x[lag:-lag] + x[:-2 * lag]


def robust_noise_sigma(x: np.ndarray) -> np.ndarray:
    """White-noise standard deviation of each column of ``x`` from its second differences.

    For a smooth signal plus white noise of sd ``sigma``, the second difference is dominated
    by the noise, whose variance it multiplies by 6. A first, robust scale ``s0 = MAD /
    0.6745`` of the second differences sets a clip at ``NOISE_CLIP s0`` (glitches and impacts
    beyond it are left out); the root mean square of those within, corrected for the clip
    (the variance of a normal truncated there), divided by ``sqrt(6)``, is ``sigma``. On
    Gaussian noise this is unbiased and ~1.4x more efficient than the MAD alone (sd of the
    estimate 5.3 % against 7.5 % from 300 samples).
    """
    x = np.asarray(x, dtype=float)
    return np.sqrt(_clipped_var(_second_difference(x, 1))) / np.sqrt(6.0)


#: lags [samples] of the second differences that tell white noise from a random walk
WALK_LAGS = np.arange(1, 9)
#: above this ratio of the lag-8 to the lag-1 second-difference variance the noise is taken
#: to have a random-walk part (white noise: 1; a random walk: 8)
WALK_RATIO = 1.5


def rate_noise(x: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """White and random-walk noise of each column of ``x`` (a velocity [m/s] or rate
    [rad/s], or a model's :func:`integrated_residual` of one): ``(sigma_white, q_walk)``,
    the white sd [unit of x] and the walk's variance per step [unit^2].

    A state estimate's error need not be white: an EKF integrates the IMU between its
    corrections, so its velocity error wanders (a Gauss-Markov process; over a few samples a
    random walk, i.e. white noise on the *acceleration*), and second differences at one lag
    see almost none of it. The variance of the second difference at lag ``L``,
    ``x_{k+2L} - 2 x_{k+L} + x_k``, is ``6 sigma_white^2 + 2 L q_walk`` (+ ``(L dt)^4`` times
    a smooth signal's squared third derivative); it is estimated (clipped, :func:`_clipped_var`)
    at the lags :data:`WALK_LAGS` and, when the lag-8 variance exceeds the lag-1 one by
    :data:`WALK_RATIO`, fitted by non-negative least squares (relative errors) with the three
    terms; otherwise the noise is white and ``sigma_white`` is :func:`robust_noise_sigma`.
    """
    x = np.asarray(x, dtype=float)
    x2 = x.reshape(len(x), -1)
    V = np.array([_clipped_var(_second_difference(x2, L)) if len(x2) > 2 * L
                  else np.full(x2.shape[1], np.nan) for L in WALK_LAGS])      # (lags, cols)
    s_w = np.sqrt(V[0] / 6.0)
    q = np.zeros(x2.shape[1])
    L = WALK_LAGS.astype(float)
    A = np.column_stack([np.full(len(L), 6.0), 2.0 * L, (L * dt_s) ** 4])
    for j in range(x2.shape[1]):
        v = V[:, j]
        if not (np.all(np.isfinite(v)) and v[0] > 0 and v[-1] > WALK_RATIO * v[0]):
            continue
        sol, _ = nnls(A / v[:, None], np.ones(len(L)))
        s_w[j], q[j] = np.sqrt(sol[0]), sol[1]
    return s_w.reshape(x.shape[1:]), q.reshape(x.shape[1:])


#: lag [s] of the second differences that see a level's correlated noise (its plateau)
LEVEL_LAG_S = 1.0


def level_noise_sigma(x: np.ndarray, dt_s: float) -> np.ndarray:
    """Noise sd of each column of a level compared sample by sample (the marker-centre pixel
    residual [px]), white or correlated: the larger of :func:`robust_noise_sigma` (one-lag
    second differences: white noise) and the same estimator at the lag :data:`LEVEL_LAG_S`
    (1 s). Noise correlated over ``tau`` (an EKF's pose error, tau ~0.5 s, seen through the
    projection) has nearly its whole variance in the second differences at a lag of a few
    ``tau`` (83 % at 2 tau) and little at one sample, while a slow signal adds only
    ``(lag)^4`` times its squared second derivative. NaN rows (marker not in view) break
    the differences; with fewer than 30 differences at the long lag the white estimate
    stands."""
    x = np.asarray(x, dtype=float)
    x2 = x.reshape(len(x), -1)
    s_w = robust_noise_sigma(x2)
    L = max(int(round(LEVEL_LAG_S / dt_s)), 1)
    if len(x2) <= 2 * L:
        return s_w.reshape(x.shape[1:])
    d = _second_difference(x2, L)
    if np.sum(np.all(np.isfinite(d), axis=1)) < 30:
        return s_w.reshape(x.shape[1:])
    s_long = np.sqrt(_clipped_var(d) / 6.0)
    return np.fmax(s_w, s_long).reshape(x.shape[1:])


def smoothed_rate_floor(x: np.ndarray, dt_s: float, window: int) -> np.ndarray:
    """Noise floor of ``smooth(diff(x) / dt_s, window)`` per column of ``x``: its white and
    random-walk noise (:func:`rate_noise`) carried through the exact linear filter
    (difference, divide by ``dt_s`` [s], Savitzky-Golay order 2): white noise of ``x`` with
    the gain of the filtered difference, the walk's white increments with that of the
    Savitzky-Golay smoothing alone."""
    h = savgol_coeffs(window, 2)
    g_white = np.sqrt(np.sum(np.diff(np.concatenate([[0.0], h, [0.0]])) ** 2)) / dt_s
    g_walk = np.sqrt(np.sum(h ** 2)) / dt_s
    s_w, q = rate_noise(x, dt_s)
    return np.sqrt((g_white * s_w) ** 2 + g_walk ** 2 * q)


def integrated_residual(meas_rate: np.ndarray, pred_rate: np.ndarray, dt_s: np.ndarray
                        ) -> np.ndarray:
    """The one-step residual integrated back to the measured quantity's units, (N + 1, k).

    With ``meas_rate_k = (x_{k+1} - x_k) / dt_k`` (``x`` = ``v`` [m/s] or ``w`` [rad/s]) and a
    model's prediction ``pred_rate_k`` of it, ``y_k = sum_{j<k} (meas_rate_j - pred_rate_j)
    dt_j = x_k - x_0 - sum_{j<k} pred_rate_j dt_j``: the measurement minus what the model
    predicts of its change. The measurement noise of ``x`` enters ``y`` unchanged (white
    noise of the same standard deviation), while everything the model predicts -- the motion
    the controller makes in reaction to noisy estimates included -- is taken out, so that
    :func:`robust_noise_sigma` of ``y`` is the noise of ``x`` and not the noise plus the
    vehicle's fast, commanded motion (what the second differences of ``x`` itself would
    count). What the model does not predict stays in ``y``; it is slow unless the missing
    effect itself is fast, and second differences remove what is slow.
    """
    r = np.nan_to_num(np.asarray(meas_rate, dtype=float) - np.asarray(pred_rate, dtype=float))
    inc = r * np.asarray(dt_s, dtype=float).reshape(-1, 1)
    return np.vstack([np.zeros((1, inc.shape[1])), np.cumsum(inc, axis=0)])


def _corner_floor(corners: np.ndarray, window: int, dt_s: float) -> np.ndarray:
    """Floor (8,) [px/s^2] of the Savitzky-Golay corner accelerations from corners (n, 4, 2)."""
    s_c = np.array([np.nanmedian(robust_noise_sigma(corners[:, :, j])) for j in (0, 1)])
    h2 = savgol_coeffs(window, 2, deriv=2, delta=dt_s, use="dot")
    return np.tile(np.nan_to_num(s_c, nan=1.0), 4) * float(np.sqrt(np.sum(h2 ** 2)))


def _channel_floors(src: dict[str, np.ndarray], dt_s: float, window: int
                    ) -> dict[str, np.ndarray]:
    """The floor of each channel from its noise series (see :class:`LogData.noise_src`); the
    image channels' floors also see noise correlated over ~0.5 s (:func:`level_noise_sigma`
    on their residuals; :func:`prepare`'s first estimate does not: on the base model's
    residual a camera effect's slow signal would read as noise)."""
    out = {}
    for c in ("accel_world", "alpha_body"):
        if c in src:
            out[c] = smoothed_rate_floor(src[c], dt_s, window)
    if "pixel" in src:
        r = src["pixel"]
        out["pixel"] = np.nan_to_num(level_noise_sigma(r, dt_s)
                                     if np.sum(np.all(np.isfinite(r), axis=1)) > 10
                                     else np.full(2, np.nan), nan=1.0)
    if "pixel_accel" in src:
        c_ok = src["pixel_accel"][np.all(np.isfinite(src["pixel_accel"]), axis=(1, 2))]
        if len(c_ok) > 10:      # else: too few visible rows to estimate (caller falls back)
            out["pixel_accel"] = _corner_floor(c_ok, window, dt_s)
            r = src.get("pixel_accel_residual")
            if r is not None and np.sum(np.all(np.isfinite(r), axis=1)) > 10:
                out["pixel_accel"] = np.fmax(out["pixel_accel"], level_noise_sigma(r, dt_s))
    return {c: np.maximum(np.nan_to_num(f, nan=RESOLUTION[c]), RESOLUTION[c])
            for c, f in out.items()}


def mask_unachievable(src: dict[str, np.ndarray], commands) -> dict[str, np.ndarray]:
    """The translational and rotational noise series with the rows of unachievable commands
    (:attr:`LogData.commands`, with their settling time) set to NaN: the second differences
    that span them are left out of the floors (a saturation transient is no noise)."""
    if commands is None or not commands.excluded.any():
        return src
    out = dict(src)
    bad = np.zeros(len(commands.excluded) + 1, dtype=bool)
    bad[:-1] |= commands.excluded
    bad[1:] |= commands.excluded
    for c in ("accel_world", "alpha_body"):
        if c in out:
            x = np.array(out[c], dtype=float, copy=True)
            x[bad[:len(x)]] = np.nan
            out[c] = x
    return out


def _residual_noise_src(ld: LogData, model) -> dict[str, np.ndarray]:
    """The noise series of ``model``'s residual (see :class:`LogData.noise_src`): the
    translational and rotational :func:`integrated_residual`, the marker-centre pixel and the
    corner-acceleration residuals, for the channels the log and the model both have."""
    pred = model.predict(ld.sig)
    out = {c: integrated_residual(ld.meas[c], pred[c], ld.sig.dt)
           for c in ("accel_world", "alpha_body") if c in pred}
    if "pixel" in ld.meas and "pixel" in pred:
        out["pixel"] = ld.meas["pixel"] - pred["pixel"]
    if "pixel_accel" in ld.meas and "pixel_accel" in pred:
        out["pixel_accel_residual"] = ld.meas["pixel_accel"] - pred["pixel_accel"]
    return mask_unachievable(out, ld.commands)


def heldout_floor(ld: LogData, split: int, models=()) -> dict[str, np.ndarray]:
    """Noise floor of each residual component on the held-out intervals ``split:`` only (the
    estimator of :func:`prepare` on those rows: same units, same filter, same resolution
    limits). A log prepared without noise series falls back to the whole-log floor.

    ``models``: further models (the base model with effects added) whose residuals the
    translational and rotational floors are also estimated on (:func:`integrated_residual`);
    per component the smallest estimate is kept: a model that predicts more of the fast
    motion leaves less of it to be mistaken for noise, and none can predict white noise.
    """
    if not ld.noise_src:
        return dict(ld.floor)
    dt_s = float(np.median(ld.sig.dt))
    # v, w per log row (rows split.. give the intervals split..); image series per interval
    src = {c: x[split:] for c, x in ld.noise_src.items()}
    fl = _channel_floors(src, dt_s, ld.window)
    for m in models:
        alt = {c: x[split:] for c, x in _residual_noise_src(ld, m).items()}
        if "pixel_accel_residual" in alt and "pixel_accel" in src:
            alt["pixel_accel"] = src["pixel_accel"]       # the corners: the same for any model
        for c, f in _channel_floors(alt, dt_s, ld.window).items():
            if c in fl:
                fl[c] = np.minimum(fl[c], f)
    return {c: fl.get(c, ld.floor[c]) for c in ld.floor}


def refine_floors(ld: LogData, model) -> LogData:
    """``ld`` with every channel's noise floor estimated again on the residual of ``model``
    (the base model with the effects a first pass found): the translational and rotational
    floors on its :func:`integrated_residual`, the image channels' also seeing correlated
    noise (:func:`level_noise_sigma`, which a first pass cannot use: on the base model's
    residual a camera effect's slow signal would read as noise). Same resolution limits."""
    from dataclasses import replace
    src = {**(ld.noise_src or {}), **_residual_noise_src(ld, model)}
    fl = _channel_floors(src, float(np.median(ld.sig.dt)), ld.window)
    return replace(ld, floor={c: fl.get(c, f) for c, f in ld.floor.items()}, noise_src=src)


def channel_floor(floor_components: np.ndarray, channel: str) -> float:
    """The floor of a channel's held-out error from its components' floors, combined as the
    error is: RMS of a vector norm (translational, rotational, pixel) -> root sum of squares;
    RMS over the components (corner accelerations, ``pixel_accel``) -> root mean square."""
    f = np.asarray(floor_components, dtype=float)
    return float(np.sqrt(np.mean(f ** 2)) if channel == "pixel_accel"
                 else np.sqrt(np.sum(f ** 2)))


def error_beyond_noise(rms_error: float, floor: float) -> float:
    """The part of an RMS error beyond white noise of RMS ``floor`` (same units):
    ``sqrt(max(rms^2 - floor^2, 0))``. Noise no model predicts adds its power to the error's,
    so this is what a model can still remove (0 when the error is within the noise)."""
    if not (np.isfinite(rms_error) and np.isfinite(floor)):
        return float("nan")
    if floor < 0:
        raise ValueError(f"noise floor must be >= 0, got {floor!r}")
    return float(np.sqrt(max(rms_error ** 2 - floor ** 2, 0.0)))


def _avg_quat(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Normalised average of consecutive unit quaternions (sign aligned): the midpoint."""
    s = np.sign(np.sum(q0 * q1, axis=1, keepdims=True))
    s[s == 0] = 1.0
    return quat_normalize(q0 + s * q1)


def height_over_surface_m(log: FlightLog) -> np.ndarray:
    """Height [m] of the centre of mass over the surface beneath it, per log row (N + 1,).

    What a real vehicle measures: the ``depth`` column, the range [m] along the sensor axis
    (the sidecar's camera axis ``R_body_cam e3``, body -z for the nominal downward mount) from
    the sensor at ``t_body_range`` [m] (body frame; else ``t_body_cam``, else the centre of
    mass), corrected for the attitude: the ray from ``p_s = p + R t_s`` along ``d = R a`` hits
    the surface at ``z_hit = p_s,z + depth d_z``, so the height of the centre of mass is
    ``p_z - z_hit = -(R t_s)_z - depth d_z`` (the surface taken flat between the hit point and
    the spot beneath the centre of mass). Over the AGV it sees the AGV's deck, as the
    simulator's ground effect does. Rows with no return (``depth`` NaN, out of range, or a ray
    that does not point down) and logs without ``depth`` fall back to ``z - ground_z_m``
    (sidecar, default 0: the floor).
    """
    meta = log.meta
    p = log.p_world
    fallback = p[:, 2] - float(meta.get("ground_z_m", 0.0))
    if "depth" not in log.data.columns:
        return fallback
    R = quat_to_rotmat(log.q_wb)
    R_bc = np.asarray(meta.get("R_body_cam", R_BODY_CAM_NOMINAL), dtype=float)
    t_s = np.asarray(meta.get("t_body_range", meta.get("t_body_cam", [0.0, 0.0, 0.0])),
                     dtype=float)
    if R_bc.shape != (3, 3) or t_s.shape != (3,):
        raise LogError(f"sidecar 'R_body_cam' must be 3x3 and 't_body_range'/'t_body_cam' a "
                       f"3-vector [m], got shapes {R_bc.shape} and {t_s.shape}")
    d_z = R[:, 2, :] @ R_bc[:, 2]                 # world z of the sensor axis
    lever_z = R[:, 2, :] @ t_s                    # world z of the sensor's offset [m]
    rng = log.col("depth")
    h = -lever_z - rng * d_z
    ok = np.isfinite(rng) & (d_z < -0.1) & (rng >= 0.0)
    return np.where(ok, h, fallback)


def prepare(log: FlightLog, smooth_s: float = 0.4, model=None) -> LogData:
    """Interval signals, measured accelerations and noise floors of ``log``.

    ``model`` (default: :class:`~pinnvs.diagnose.models.NominalModel`) is the model whose
    one-step residual the translational and rotational noise floors are estimated on
    (:func:`integrated_residual`).

    Raises:
        LogError: when the log is too short for the smoothing window, or its time steps
            vary by more than a factor 3 (resample such a log first).
    """
    meta = log.meta
    vehicle = params_from_sidecar(meta)        # the sidecar <-> MultirotorParams mapping
    t = log.t
    dt = np.diff(t)
    dt_med = float(np.median(dt))
    if dt.max() > 3 * dt_med or dt.min() < dt_med / 3:
        i = int(np.argmax(np.abs(np.log(dt / dt_med))))
        raise LogError(f"column 't' [s]: time steps must be nearly uniform for diagnosis; the "
                       f"step after row {i} is {dt[i]:.4g} s against a median of {dt_med:.4g} s "
                       f"(resample the log first)")
    window = smoothing_window(dt_med, smooth_s)
    n = len(dt)
    if n < 3 * window:
        raise LogError(f"the log has {len(t)} rows; diagnosis needs at least {3 * window + 1} "
                       f"at this rate ({dt_med:.4g} s per row, window {smooth_s} s)")
    v = log.v_world
    w = log.w_body
    q = log.q_wb
    qm = _avg_quat(q[:-1], q[1:])
    R = quat_to_rotmat(qm)
    T = log.thrust_N
    M = log.moments_body
    T_rate = np.concatenate([[0.0], np.diff(T) / dt])[:n]
    M_rate = np.vstack([np.zeros((1, 3)), np.diff(M, axis=0) / dt[:, None]])[:n]
    p = log.p_world
    p_mid = 0.5 * (p[:-1] + p[1:])
    h_row = height_over_surface_m(log)
    sig = Signals(
        t=0.5 * (t[:-1] + t[1:]), dt=dt, p_world=p_mid, v_world=0.5 * (v[:-1] + v[1:]),
        R_wb=R, w_body=0.5 * (w[:-1] + w[1:]), thrust_N=T[:-1], moments_body=M[:-1],
        thrust_rate=T_rate, moments_rate=M_rate, height_m=0.5 * (h_row[:-1] + h_row[1:]),
        mass_kg=vehicle.mass_kg, inertia_kgm2=np.asarray(vehicle.inertia_kgm2, dtype=float),
        g=vehicle.g_mps2, arm_length_m=vehicle.arm_length_m,
        yaw_moment_coeff_m=vehicle.yaw_moment_coeff_m)
    from .achievable import check_commands
    commands = check_commands(sig, meta, window)
    sig.max_rotor_thrust_N = commands.f_max_N
    meas = {"accel_world": np.diff(v, axis=0) / dt[:, None],
            "alpha_body": np.diff(w, axis=0) / dt[:, None]}
    sigma, floor, noise_src = {}, {}, {}
    # image channel: the marker centre against the nominal projection of the target
    if log.has_image and log.has_target:
        corners = log.pixels                                       # (N+1, 4, 2) [px]
        uv = marker_centre_px(corners[:-1])                        # (N, 2) [px]
        tgt = log.col("tx", "ty", "tz")
        Rk = quat_to_rotmat(q)
        R_bc = np.asarray(meta.get("R_body_cam", R_BODY_CAM_NOMINAL), dtype=float)
        t_bc = np.asarray(meta.get("t_body_cam", meta.get("t_body_cam_m", [0.0, 0.0, 0.0])),
                          dtype=float)
        p_cam = world_to_camera(tgt[:-1], Rk[:-1], p[:-1], R_bc, t_bc)  # (N, 3) [m]
        vis = np.ones(len(t), dtype=bool)
        if "visible" in log.data.columns:
            vis = log.col("visible") == 1
        vis &= np.all(np.isfinite(corners.reshape(len(t), 8)), axis=1)
        ok = np.all(np.isfinite(uv), axis=1) & (p_cam[:, 2] > 0.1) & vis[:-1]
        sig.uv_meas_px = np.where(ok[:, None], uv, np.nan)
        sig.p_cam_m = np.where(ok[:, None], p_cam, np.array([0.0, 0.0, 1.0]))
        sig.f_px = float(meta["f"])
        sig.pixel_ok = ok
        meas["pixel"] = sig.uv_meas_px
        # the pixel residual's noise comes from the pixels *and* from the logged pose that the
        # projection uses, so its floor is estimated on the residual itself (second
        # differences remove its slow, structured part); pixel residuals are not smoothed
        r_px = uv - project(sig.p_cam_m, sig.f_px)
        s_px = robust_noise_sigma(r_px[ok]) if ok.sum() > 10 else np.full(2, np.nan)
        floor["pixel"] = np.nan_to_num(s_px, nan=1.0)
        sigma["pixel"] = s_px
        noise_src["pixel"] = np.where(ok[:, None], r_px, np.nan)
        # image-feature accelerations (pinnvs.effects.image_motion): at the rows t_k
        tv = np.column_stack([log.col("tvx", "tvy"), np.zeros(len(t))])
        ok_raw = vis[:-1]
        sig.uv_corners_px = np.where(ok_raw[:, None, None], corners[:-1], np.nan)
        sig.img_ok_raw = ok_raw
        sig.img_R_wb, sig.img_w_body = Rk[:-1], w[:-1]
        sig.img_v_world, sig.img_p_world = v[:-1], p[:-1]
        sig.target_p_world, sig.target_v_world = tgt[:-1], tv[:-1]
        sig.target_yaw_rate = target_yaw_rate(tv[:-1, :2], dt_med)
        sig.R_body_cam, sig.t_body_cam_m, sig.img_window = R_bc, t_bc, window
        if window_ok(ok_raw, window).sum() > 10:
            meas["pixel_accel"] = measured_feature_accel(sig.uv_corners_px, ok_raw, window,
                                                         dt_med)
            # noise of the corners (second differences of the raw pixels, u and v apart)
            # through the Savitzky-Golay second derivative
            c_ok = corners[:-1][ok_raw]
            floor["pixel_accel"] = _corner_floor(c_ok, window, dt_med)
            sigma["pixel_accel"] = np.tile(
                [np.nanmedian(robust_noise_sigma(c_ok[:, :, j])) for j in (0, 1)], 4)
            noise_src["pixel_accel"] = np.where(ok_raw[:, None, None], corners[:-1], np.nan)
    # the noise of v and w, seen through the residual of the model (integrated_residual)
    if model is None:
        from .models import NominalModel
        model = NominalModel()
    pred = model.predict(sig)
    noise_src.update(mask_unachievable(
        {c: integrated_residual(meas[c], pred[c], dt) for c in ("accel_world", "alpha_body")},
        commands))
    for c in ("accel_world", "alpha_body"):
        sigma[c] = robust_noise_sigma(noise_src[c])
        # exact noise gain of difference / dt followed by Savitzky-Golay smoothing
        floor[c] = smoothed_rate_floor(noise_src[c], dt_med, window)
    if "pixel_accel" in floor and "pixel_accel" in pred:
        noise_src["pixel_accel_residual"] = meas["pixel_accel"] - pred["pixel_accel"]
    floor = {c: np.maximum(np.nan_to_num(f, nan=RESOLUTION[c]), RESOLUTION[c])
             for c in CHANNELS if (f := floor.get(c)) is not None}
    sigma = {c: sigma[c] for c in CHANNELS if c in sigma}
    noise_src = {c: noise_src[c] for c in (*CHANNELS, "pixel_accel_residual")
                 if c in noise_src}
    return LogData(sig=sig, meas=meas, window=window, floor=floor, sigma_meas=sigma,
                   noise_src=noise_src, commands=commands,
                   estimator=dict(meta["estimator"]) if isinstance(meta.get("estimator"), dict)
                   else None)


def channel_names() -> tuple[str, ...]:
    return tuple(CHANNELS)
