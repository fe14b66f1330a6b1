"""Compare a model with a log: one-step and multi-step errors, per phase, per regime.

* :func:`residuals`: measured minus predicted, per channel, Savitzky-Golay smoothed (see
  :mod:`pinnvs.diagnose.data`), and divided by the noise floor when ``whiten=True``.
* :func:`error_by_phase`: RMS residual per flight phase (hover, cruise, climb, descent, low).
* :func:`error_by_regime`: RMS residual binned against candidate regressors (speed, body
  velocity, thrust, thrust rate, tilt, altitude, angular rate, pixel radius), with a *trend*:
  the spread of the bin RMS in units of the noise floor -- where the model fails.
* :func:`rollout_errors`: multi-step predictions (e.g. 0.1 s and 0.5 s) integrated from logged
  states with the logged commands, against the logged states.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from ..effects.signals import CHANNELS, Signals
from ..frames import quat_multiply, quat_normalize, quat_to_rotmat
from ..logs import FlightLog
from .data import UNSMOOTHED, LogData
from .models import Model

__all__ = ["residuals", "rms", "error_by_phase", "error_by_regime", "rollout_errors",
           "regime_variables", "flight_phases"]


def residuals(ld: LogData, model: Model, whiten: bool = False, smooth: bool = True
              ) -> dict[str, np.ndarray]:
    """Measured minus predicted per channel (NaN rows where the pixel is not usable)."""
    pred = model.predict(ld.sig)
    out = {}
    for ch, meas in ld.meas.items():
        if ch not in pred:
            continue
        r = meas - pred[ch]
        if smooth and ch not in UNSMOOTHED:
            r = ld.smooth(r)
        if whiten:
            r = r / ld.floor[ch]
        out[ch] = r
    return out


def rms(x: np.ndarray, axis=None) -> float | np.ndarray:
    """Root mean square over finite rows (per column with ``axis=0``)."""
    x = np.asarray(x, dtype=float)
    if x.ndim > 1:
        x = x[np.all(np.isfinite(x), axis=1)]
    else:
        x = x[np.isfinite(x)]
    if len(x) == 0:
        return np.nan
    return np.sqrt(np.mean(x ** 2, axis=axis))


def flight_phases(sig: Signals) -> np.ndarray:
    """A phase label per interval: ``low`` (below 0.6 m), ``climb``/``descent`` (|vz| > 0.2
    m/s), ``hover`` (speed < 0.2 m/s), else ``cruise``."""
    vz = sig.v_world[:, 2]
    sp = np.linalg.norm(sig.v_world, axis=1)
    lab = np.full(len(sig), "cruise", dtype=object)
    lab[sp < 0.2] = "hover"
    lab[vz > 0.2] = "climb"
    lab[vz < -0.2] = "descent"
    lab[sig.height_m < 0.6] = "low"
    return lab


def regime_variables(sig: Signals) -> dict[str, np.ndarray]:
    """Candidate regressors of where a model fails, each with its unit in the name."""
    vb = sig.v_body
    tilt = np.degrees(np.arccos(np.clip(sig.R_wb[:, 2, 2], -1.0, 1.0)))
    out = {"speed [m/s]": np.linalg.norm(sig.v_world, axis=1),
           "v_body_x [m/s]": vb[:, 0], "v_body_y [m/s]": vb[:, 1], "v_body_z [m/s]": vb[:, 2],
           "thrust [N]": sig.thrust_N, "thrust rate [N/s]": sig.thrust_rate,
           "tilt [deg]": tilt, "altitude [m]": sig.height_m,
           "angular rate [rad/s]": np.linalg.norm(sig.w_body, axis=1)}
    if sig.has_pixels:
        r = np.linalg.norm(sig.uv_meas_px, axis=1)
        out["pixel radius [px]"] = np.where(sig.pixel_ok, r, np.nan)
    return out


def error_by_phase(ld: LogData, model: Model) -> pd.DataFrame:
    """RMS residual norm per channel and phase, and in units of the noise floor."""
    res = residuals(ld, model)
    resw = residuals(ld, model, whiten=True)
    lab = flight_phases(ld.sig)
    rows = []
    for ph in ("hover", "cruise", "climb", "descent", "low"):
        m = lab == ph
        if m.sum() < 5:
            continue
        row = {"phase": ph, "samples": int(m.sum())}
        for ch in res:
            row[f"{ch} rms"] = float(rms(np.linalg.norm(res[ch][m], axis=1)))
            row[f"{ch} / floor"] = float(rms(resw[ch][m]))
        rows.append(row)
    return pd.DataFrame(rows)


def error_by_regime(ld: LogData, model: Model, bins: int = 8) -> pd.DataFrame:
    """Residuals binned (quantiles) against each regime variable.

    Returns one row per (variable, channel): the bin centres, the RMS whitened residual per
    bin, and ``trend`` = max minus min of the bin RMS [noise floors]; a large trend says the
    error depends on that variable.
    """
    resw = residuals(ld, model, whiten=True)
    rows = []
    for vname, x in regime_variables(ld.sig).items():
        finite = np.isfinite(x)
        if finite.sum() < 4 * bins or np.nanstd(x) < 1e-9:
            continue
        edges = np.unique(np.quantile(x[finite], np.linspace(0, 1, bins + 1)))
        if len(edges) < 3:
            continue
        idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
        for ch, r in resw.items():
            per_bin, centres = [], []
            for b in range(len(edges) - 1):
                m = finite & (idx == b) & np.all(np.isfinite(r), axis=1)
                if m.sum() < 3:
                    continue
                per_bin.append(float(rms(r[m])))
                centres.append(float(np.median(x[m])))
            if len(per_bin) >= 2:
                rows.append({"variable": vname, "channel": ch, "centres": centres,
                             "rms_per_bin": per_bin, "trend": max(per_bin) - min(per_bin)})
    df = pd.DataFrame(rows)
    return df.sort_values("trend", ascending=False, ignore_index=True) if len(df) else df


def _step_state(p, v, q, w, acc, alpha, dt):
    """One interval of the rigid-body kinematics (semi-implicit, exact attitude exponential)."""
    v1 = v + acc * dt[:, None]
    p1 = p + 0.5 * (v + v1) * dt[:, None]
    w1 = w + alpha * dt[:, None]
    wm = 0.5 * (w + w1)
    ang = np.linalg.norm(wm, axis=1) * dt
    axis = wm / np.maximum(np.linalg.norm(wm, axis=1, keepdims=True), 1e-12)
    dq = np.column_stack([np.cos(ang / 2), axis * np.sin(ang / 2)[:, None]])
    q1 = quat_normalize(quat_multiply(q, dq))
    return p1, v1, q1, w1


def rollout_errors(log: FlightLog, ld: LogData, model: Model, horizons_s=(0.1, 0.5),
                   stride: int = 5, rows: slice | None = None) -> pd.DataFrame:
    """Multi-step prediction errors of ``model`` over each horizon.

    From every ``stride``-th logged state (within ``rows``, default all), the model is
    integrated with the logged commands for ``H`` seconds and compared with the logged state:
    RMS position [m], velocity [m/s], attitude [deg] and rate [rad/s] errors.
    """
    sig0 = ld.sig
    t = log.t
    P, V, Q, W = log.p_world, log.v_world, log.q_wb, log.w_body
    dt = np.diff(t)
    n = len(dt)
    rng_rows = np.arange(n)[rows] if rows is not None else np.arange(n)
    out = []
    for H in horizons_s:
        steps = max(1, int(round(H / np.median(dt))))
        starts = rng_rows[(rng_rows + steps <= n)][::stride]
        if len(starts) == 0:
            continue
        p, v, q, w = P[starts].copy(), V[starts].copy(), Q[starts].copy(), W[starts].copy()
        for j in range(steps):
            k = starts + j
            s = sig0.subset(k)
            s.p_world, s.v_world, s.w_body = p, v, w
            s.R_wb = quat_to_rotmat(q)
            s.height_m = p[:, 2] - (sig0.p_world[k, 2] - sig0.height_m[k])
            pred = model.predict(s)
            p, v, q, w = _step_state(p, v, q, w, pred["accel_world"], pred["alpha_body"], dt[k])
        e = starts + steps
        dq = quat_multiply(quat_conjugate_batch(Q[e]), q)
        ang = np.degrees(2 * np.arccos(np.clip(np.abs(dq[:, 0]), 0, 1)))
        out.append({"horizon [s]": steps * float(np.median(dt)),
                    "position [m]": float(rms(np.linalg.norm(p - P[e], axis=1))),
                    "velocity [m/s]": float(rms(np.linalg.norm(v - V[e], axis=1))),
                    "attitude [deg]": float(rms(ang)),
                    "rate [rad/s]": float(rms(np.linalg.norm(w - W[e], axis=1))),
                    "starts": len(starts)})
    return pd.DataFrame(out)


def quat_conjugate_batch(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def channels_present(ld: LogData) -> list[str]:
    return [c for c in CHANNELS if c in ld.meas]
