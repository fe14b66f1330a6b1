"""A discrete-time ADVS model seen through the diagnosis ``Model`` protocol.

Why an adapter rather than ``predict(sig)`` on every model: a learned model's native input is
the ADVS state and its output the state a step later (the NMPC's view), while diagnosis works on
the vehicle's accelerations over log intervals (:class:`pinnvs.effects.signals.Signals`). The
adapter is the one place that translates, so the models keep one small contract and any
:class:`~pinnvs.learn.base.DiscreteModel` (nominal, PINN, KNODE, GP, data-driven) plugs into
:func:`pinnvs.diagnose.compare` / ``add`` alike.

Translation, per log interval ``k`` (from what the log measured, never the truth):

* ``eta_k``: ``h`` from the height over the surface (range sensor), ``h_dot`` the climb rate,
  ``r`` the marker's four corners [px] at the row, ``r_dot`` their central difference [px/s],
  the Euler angles of ``R_wb`` and their rates from the body rates;
  ``u_k = [u_z, u_x, u_y, moments]`` from the commanded thrust and moments (Eq. 4);
* the model's step ``F(dt_k, eta_k, u_k)`` gives the predicted accelerations: ``z`` from
  ``h_dot``; the horizontal ones from the mean pixel acceleration through the nominal image
  relation of Eq. 10, ``a_xy = -(h / f) R_cam^UAV(psi)^-1 mean_i(r_dd_i)``; the Euler
  accelerations become the body angular acceleration ``W eul_dd + W_dot eul_d``.

The image channels come from the flow map too, so the diagnosis compares pixels for a learned
model as it does for the nominal one:

* ``pixel_accel`` (N, 2n) [px/s^2]: the corner accelerations the model predicts over each
  interval, ``(r_dot(k+1) - r_dot(k)) / dt`` of its step, in the corners' order ``u1, v1, ...``;
* ``pixel`` (N, 2) [px]: the marker centre (the mean of the corners) the model predicts at
  ``t_k`` by one step from the row before (NaN on the first row and after a row without image).

Rows where the marker was not seen have no image state: there the horizontal acceleration is the
nominal rigid body's (:func:`pinnvs.diagnose.models.rigid_body_accel`), the image channels are
NaN, and so said in :attr:`DiagnosisAdapter.image_rows`.
"""
from __future__ import annotations

import numpy as np

from ..augmented import _body_rates, r_cam_uav
from ..frames import rotmat_to_euler
from ..symbolic import NUMPY

__all__ = ["DiagnosisAdapter", "advs_from_signals"]


def advs_from_signals(sig, n_points: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(eta (N, 4n+8), u (N, 6), image_ok (N,))`` from a log's signals (see the module)."""
    from ..measured import euler_rates_from_body_rates

    N = len(sig)
    nx = 4 * n_points + 8
    eta = np.zeros((N, nx))
    eta[:, 0] = sig.height_m
    eta[:, 1] = sig.v_world[:, 2]
    euler = np.array([rotmat_to_euler(R) for R in sig.R_wb])
    rates = np.array([euler_rates_from_body_rates(e, w) for e, w in zip(euler, sig.w_body)])
    eta[:, 4 * n_points + 2:4 * n_points + 5] = euler
    eta[:, 4 * n_points + 5:] = rates
    ok = np.zeros(N, bool)
    if sig.uv_corners_px is not None and sig.img_ok_raw is not None and n_points == 4:
        c = np.asarray(sig.uv_corners_px, float).reshape(N, -1)
        ok = np.asarray(sig.img_ok_raw, bool) & np.isfinite(c).all(axis=1)
        t = np.asarray(sig.t, float)
        cd = np.full_like(c, np.nan)
        if N > 2:
            cd[1:-1] = (c[2:] - c[:-2]) / (t[2:] - t[:-2])[:, None]
        ok &= np.isfinite(cd).all(axis=1)
        eta[ok, 2:2 + 2 * n_points] = c[ok]
        eta[ok, 2 + 2 * n_points:2 + 4 * n_points] = cd[ok]
    F = sig.R_wb[:, :, 2] * np.asarray(sig.thrust_N, float)[:, None]
    u = np.column_stack([F[:, 2], F[:, 0], F[:, 1], np.asarray(sig.moments_body, float)])
    return eta, u, ok


class DiagnosisAdapter:
    """``model`` as a :class:`pinnvs.diagnose.models.Model` (see the module docstring).

    Args:
        model: a :class:`~pinnvs.learn.base.DiscreteModel`.
        f_px: the focal length of Eq. 10's inversion [px] (default: the log's nominal one).
    """

    def __init__(self, model, f_px: float | None = None):
        self.model = model
        self.f_px = f_px
        self.name = getattr(model, "name", "model")
        self.image_rows = None

    def predict(self, sig) -> dict[str, np.ndarray]:
        from ..diagnose.models import rigid_body_accel

        lay = self.model.layout
        eta, u, ok = advs_from_signals(sig, lay.n_points)
        dt = np.asarray(sig.dt, float)
        nxt = np.empty_like(eta)
        for t in np.unique(np.round(dt, 9)):
            m = np.isclose(dt, t)
            nxt[m] = np.asarray(self.model.step(eta[m], u[m], float(t)))
        acc = (nxt - eta) / dt[:, None]            # the velocity-like rows are accelerations
        a_rb, _ = rigid_body_accel(sig)
        a = a_rb.copy()
        a[:, 2] = acc[:, lay.h_dot]
        f = self.f_px if self.f_px is not None else (sig.f_px or getattr(self.model, "f_px",
                                                                         None))
        if f is not None and np.any(ok):
            r_dd = acc[:, lay.r_dot]
            mean_u, mean_v = r_dd[:, 0::2].mean(axis=1), r_dd[:, 1::2].mean(axis=1)
            for k in np.flatnonzero(ok):
                R2 = np.asarray(r_cam_uav(NUMPY, eta[k, lay.euler][2]), float)
                a[k, :2] = -(eta[k, lay.h] / f) * np.linalg.solve(R2, [mean_u[k], mean_v[k]])
        out = {}
        if np.any(ok):
            # the image channels of the flow map itself: the corner accelerations it predicts
            # over each interval [px/s^2] (N, 2n), and the marker centre it predicts at t_k
            # from the row before, the mean of its corners [px] (N, 2); NaN without an image
            r_dd = np.where(ok[:, None], acc[:, lay.r_dot], np.nan)
            out["pixel_accel"] = r_dd
            r_next = nxt[:, lay.r]
            centre = np.column_stack([r_next[:, 0::2].mean(axis=1), r_next[:, 1::2].mean(axis=1)])
            px = np.full((len(dt), 2), np.nan)
            prev_ok = ok[:-1] & ok[1:]
            px[1:][prev_ok] = centre[:-1][prev_ok]
            out["pixel"] = px
        eul_dd = acc[:, lay.euler_rates]
        alpha = np.empty((len(dt), 3))
        for k in range(len(dt)):
            _, wd = _body_rates(NUMPY, list(eta[k, lay.euler]), list(eta[k, lay.euler_rates]),
                                list(eul_dd[k]))
            alpha[k] = np.asarray(wd, float)
        self.image_rows = ok
        return {"accel_world": a, "alpha_body": alpha, **out}
