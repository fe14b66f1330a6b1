"""Scoring a discrete-time model on a transition set: one-step loss and open-loop errors.

:func:`one_step_loss` is the yardstick every model is compared by (and the held-out loss the
benchmark trains to); :func:`open_loop_errors` rolls a model out under logged inputs over
0.1-1 s horizons and reports pixel [px], height [m] and attitude [rad] errors.
"""
from __future__ import annotations

import numpy as np

__all__ = ["rate_scale_of", "one_step_loss", "open_loop_errors", "predict_transitions",
           "heldout_metric", "input_jacobian_errors"]


def predict_transitions(model, D) -> np.ndarray:
    """``F(T_j, eta_j, u_j)`` for every row of the transition set ``D``, ``(Nr, 4n+8)``."""
    T_s = np.asarray(D.T_s, dtype=float)
    eta, u = np.asarray(D.eta, dtype=float), np.asarray(D.u, dtype=float)
    out = np.empty_like(eta)
    for t in np.unique(T_s):
        m = T_s == t
        out[m] = np.asarray(model.step(eta[m], u[m], float(t)))
    return out


def rate_scale_of(D, floor: float = 1e-3) -> np.ndarray:
    """Per-component scale of the one-step rates ``(eta_next - eta) / T`` of ``D`` [state/s]:
    their standard deviation, floored (the common yardstick of :func:`one_step_loss`)."""
    rate = (np.asarray(D.eta_next) - np.asarray(D.eta)) / np.asarray(D.T_s)[:, None]
    return np.maximum(rate.std(axis=0), floor)


def one_step_loss(model, D, scale: np.ndarray) -> float:
    """``mean(((F(T, eta, u) - eta_next) / (T scale))^2)`` over the rows and components of
    ``D``: the one-step error as a rate, in units of ``scale`` [state/s] (dimensionless)."""
    pred = predict_transitions(model, D)
    err = (pred - D.eta_next) / (np.asarray(D.T_s)[:, None] * scale)
    return float(np.mean(err ** 2))


def _contiguous_windows(D, K: int, stride: int):
    """Start rows of windows of ``K`` consecutive transitions of one flight (``eta_next[j]`` is
    ``eta[j+1]``, the same ``T``), every ``stride`` rows."""
    eta, nxt, T = np.asarray(D.eta), np.asarray(D.eta_next), np.asarray(D.T_s)
    flight = np.asarray(getattr(D, "flight", np.zeros(len(T), int)))
    link = np.zeros(len(T), bool)
    if len(T) > 1:
        link[:-1] = ((flight[1:] == flight[:-1]) & np.isclose(T[1:], T[:-1])
                     & np.all(np.isclose(nxt[:-1], eta[1:], rtol=1e-9, atol=1e-9), axis=1))
    starts, j = [], 0
    while j < len(T):
        k = j
        while k < len(T) - 1 and link[k]:
            k += 1
        run = k - j + 1                       # rows j..k chain together
        starts += list(range(j, j + run - K + 1, stride)) if run >= K else []
        j = k + 1
    return np.asarray(starts, dtype=int)


def open_loop_errors(model, D, horizons_s=(0.1, 0.2, 0.5, 1.0),
                     stride_s: float = 0.2) -> dict:
    """Open-loop prediction errors of ``model`` on the flights of ``D``.

    From every ``stride_s`` of each flight the model is rolled out under the logged inputs for
    the longest horizon; at each horizon the errors against the logged states are

    * ``pixel_rms_px``: RMS over windows and the ``2n`` pixel coordinates [px];
    * ``height_rms_m``: RMS of the height error [m];
    * ``euler_rms_rad``: RMS over the three Euler angles [rad].

    Returns a dict of lists (one entry a horizon) with ``horizon_s``, ``n_windows``, ``T_s``.
    """
    lay = model.layout
    T = float(np.median(D.T_s))
    steps = [max(1, int(round(h / T))) for h in horizons_s]
    K = max(steps)
    starts = _contiguous_windows(D, K, max(1, int(round(stride_s / T))))
    starts = starts[np.isclose(np.asarray(D.T_s)[starts], T)]
    if starts.size == 0:
        raise ValueError(f"transition set D has no {K} consecutive transitions of one flight "
                         f"({K * T:.2f} s at T = {T} s) to score an open-loop horizon on")
    idx = starts[:, None] + np.arange(K)[None, :]
    u_seq = np.asarray(D.u)[idx]                                   # (B, K, 6)
    truth = np.concatenate([np.asarray(D.eta)[idx], np.asarray(D.eta_next)[idx[:, -1:]]], 1)
    pred = model.rollout(np.asarray(D.eta)[starts], u_seq, T)      # (B, K+1, nx)
    out = {"horizon_s": [s * T for s in steps], "n_windows": int(starts.size), "T_s": T,
           "pixel_rms_px": [], "height_rms_m": [], "euler_rms_rad": []}
    for s in steps:
        e = pred[:, s] - truth[:, s]
        out["pixel_rms_px"].append(float(np.sqrt(np.mean(e[:, lay.r] ** 2))))
        out["height_rms_m"].append(float(np.sqrt(np.mean(e[:, lay.h] ** 2))))
        out["euler_rms_rad"].append(float(np.sqrt(np.mean(e[:, lay.euler] ** 2))))
    return out


def heldout_metric(H, kind: str = "one_step", horizon_s: float = 0.2):
    """A held-out loss ``model -> float`` on the transition set ``H``.

    ``"one_step"``: :func:`one_step_loss` in ``H``'s own rate scale (dimensionless);
    ``"open_loop"``: the open-loop pixel RMS error at ``horizon_s`` (:func:`open_loop_errors`)
    [px], which noisy one-step targets do not dominate.
    """
    if kind == "one_step":
        scale = rate_scale_of(H)
        return lambda model: one_step_loss(model, H, scale)
    if kind == "open_loop":
        return lambda model: open_loop_errors(model, H, (horizon_s,))["pixel_rms_px"][0]
    raise ValueError(f"kind must be 'one_step' or 'open_loop', got {kind!r}")


def input_jacobian_errors(model, reference, eta, u, T: float = 0.02, state_scale=None) -> dict:
    """Relative error of a model's input Jacobian ``B = dF/du`` against a reference model's,
    per input, over the states ``eta (N, 4n+8)`` and inputs ``u (N, 6)`` at step ``T`` [s].

    Each state row is divided by ``state_scale`` (default: the standard deviation of that state
    component over ``eta``, floored at 1e-9 of its largest), so rows of different units
    compare; then for input ``j``, ``||dB_j|| / ||B_ref_j||`` (Frobenius norms over the states
    and the samples). The NMPC's gradient with respect to its plan is ``B``'s, so this is how
    far the learned model's steering is off. Returns ``{input name: error [-]}`` (and
    ``"max"``).
    """
    from ..augmented import INPUT_NAMES

    eta = np.atleast_2d(np.asarray(eta, float))
    u = np.atleast_2d(np.asarray(u, float))
    _, B = model.linearize(eta, u, T)
    _, B_ref = reference.linearize(eta, u, T)
    sc = np.std(eta, axis=0) if state_scale is None else np.asarray(state_scale, float)
    sc = np.maximum(sc, 1e-9 * max(float(np.max(sc)), 1e-300))
    dB = (B - B_ref) / sc[None, :, None]
    Br = B_ref / sc[None, :, None]
    out = {}
    for j, name in enumerate(INPUT_NAMES):
        den = np.sqrt(np.sum(Br[:, :, j] ** 2))
        out[name] = float(np.sqrt(np.sum(dB[:, :, j] ** 2)) / den) if den > 0 else float("nan")
    out["max"] = float(np.nanmax(list(out.values())))
    return out
