"""Closed-loop flights of the NMPC and what the book reports about them.

* :func:`fly_tracking`: one tracking flight in the simulator (:func:`pinnvs.sim.runner.fly`)
  with a given controller; returns the log and :func:`tracking_metrics`.
* :func:`tracking_metrics`: horizontal distance of the vehicle to the AGV's marker centre
  (mean, RMS, max [m]; judged against the AGV's report in the log, which no controller
  reads), the marker's visibility, and the saturated share of the NMPC's applied inputs.
* :func:`closed_loop_cost`: Eq. 20's stage cost summed along the flown ticks (the realised
  ``|eta - eta_d|_Q^2 + |u - u_hover|_R^2``, unweighted in time), the quantity on which the
  real-time iteration and the converged solve are compared on the same flight.
"""
from __future__ import annotations

import numpy as np

from ...sim.runner import fly

__all__ = ["fly_tracking", "tracking_metrics", "closed_loop_cost", "saturated_share"]


def saturated_share(ctrl) -> float:
    """Share of the NMPC's applied input components on a bound of ``U`` (within 0.1 %)."""
    u = ctrl.history_arrays()["u0"]
    u = u[np.all(np.isfinite(u), axis=1)]
    if not len(u):
        return float("nan")
    p = ctrl.problem
    tol = 1e-3 * (p.u_hi - p.u_lo)
    at = (np.abs(u - p.u_lo) <= tol) | (np.abs(u - p.u_hi) <= tol)
    return float(at[:, :3].mean())          # the force components (the ones sent)


def tracking_metrics(log, ctrl=None, skip_s: float = 1.0) -> dict:
    """Errors of a tracking flight after ``skip_s`` [s] (the start transient).

    Returns ``err_mean_m``, ``err_rms_m``, ``err_max_m`` (horizontal distance to the marker
    centre [m]), ``visible`` (share of rows with the marker seen), ``status``; with an NMPC
    ``ctrl`` also ``saturated`` (:func:`saturated_share`) and its tick counters.
    """
    d = log.data
    keep = d.t.to_numpy() >= skip_s
    e = np.hypot(d.x - d.tx, d.y - d.ty).to_numpy()[keep]
    out = {"err_mean_m": float(e.mean()), "err_rms_m": float(np.sqrt((e * e).mean())),
           "err_max_m": float(e.max()), "visible": float(d.visible.to_numpy()[keep].mean()),
           "status": log.meta.get("status")}
    if ctrl is not None and hasattr(ctrl, "history_arrays"):
        out["saturated"] = saturated_share(ctrl)
        out["ticks"] = dict(ctrl.counters)
    return out


def fly_tracking(controller, trajectory: str = "lemniscate", radius_m: float = 1.0,
                 speed_mps: float = 0.5, duration_s: float = 20.0, seed: int = 0, **kw):
    """One tracking flight (Section VI-B's task by default: lemniscate r = 1 m, 0.5 m/s,
    4 m); returns ``(log, tracking_metrics(log, controller))``."""
    log = fly(trajectory=trajectory, radius_m=radius_m, speed_mps=speed_mps,
              duration_s=duration_s, controller=controller, seed=seed, **kw)
    return log, tracking_metrics(log, controller)


def closed_loop_cost(ctrl, skip_s: float = 0.0) -> float:
    """Mean over the solver ticks of ``|eta - eta_d|_Q^2 + |u - u_hover|_R^2`` (Eq. 20's
    stage cost on what was measured and applied), after ``skip_s`` [s]."""
    h = ctrl.history_arrays()
    p = ctrl.problem
    ok = (h["source"] == "solver") & (h["t"] >= skip_s)
    e = h["eta"][ok] - h["eta_d"][ok]
    du = h["u0"][ok] - p.u_hover
    return float(np.mean(e * e @ p.Q + du * du @ p.R))
