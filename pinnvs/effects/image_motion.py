"""Image-feature accelerations of the marker's corners, predicted from measured kinematics.

The diagnosis's image channel ``"pixel_accel"`` compares the measured second derivative of
the four corner pixels ``u1 v1 ... u4 v4`` [px/s^2] with what the nominal camera model
predicts from Eq. 6 (:func:`pinnvs.camera.pixel_motion`, interaction matrix and the derived
second-order terms of Eq. 7), given the camera's motion *relative to the target*:

* **The target frame.** The marker lies flat on the ground vehicle (AGV), at the height
  ``tz`` [m] of its centre ``(tx, ty, tz)``, moving at the logged ``(tvx, tvy)`` [m/s] and
  turning at the yaw rate ``psi_dot`` [rad/s] of its heading. A ground vehicle drives along
  its heading (it does not slide sideways), so ``psi_dot`` is the rate of turn of its
  velocity, ``d/dt atan2(tvy, tvx)`` (taken as 0 below 0.05 m/s, where the heading is
  undefined). The corners are static in this frame.
* **The relative twist** of the camera with respect to that frame, camera-frame components
  (``R_wc = R_wb R_bc``, camera position ``p_c = p + R_wb t_bc``, ``w_t = (0, 0, psi_dot)``)::

      nu    = R_wc^T (v_c - v_t - w_t x (p_c - p_t)),   v_c = v + R_wb (w_b x t_bc)
      omega = R_wc^T (R_wb w_b - w_t)

  with which a corner ``P_c`` obeys ``dP_c/dt = -nu - omega x P_c`` exactly (a static point
  seen by a camera with twist ``(nu, omega)``), so Eqs. 5-7 hold with ``V = (nu, omega)`` and
  ``A = dV/dt`` (the derivative of those components).
* **Depth** of each corner: its measured pixel back-projected with the nominal focal length
  onto the marker's plane ``z = tz``: ``Z = (tz - p_c,z) / (R_wc (u/f, v/f, 1))_z``.
* **Filter.** One Savitzky-Golay filter (order 2, the diagnosis window) throughout: the
  measured ``r_ddot`` is its second derivative of the raw corner pixels; ``V`` and the pixels
  ``u, v`` that enter ``L`` and the second-order terms are its smoothed values, ``A`` its first
  derivative of the raw twist. A row is usable only when the marker was visible over the
  whole window around it.

Everything is a logged measurement (the vehicle's state estimate, the AGV's own odometry) and
the sidecar's *nominal* camera (``f``, ``R_body_cam``, ``t_body_cam``): no simulator truth.
The camera effects' regressors in this channel are the derivatives of this prediction with
respect to the effect's parameters (:func:`feature_accel_derivative`).
"""
from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

from ..camera import camera_twist, depth_on_plane, pixel_motion
from ..frames import rotation_xyz
from .signals import Signals

__all__ = ["marker_centre_px", "target_yaw_rate", "relative_camera_twist", "corner_depths_m",
           "feature_motion_inputs", "predict_feature_accel", "feature_accel_derivative", "window_ok",
           "measured_feature_accel"]

#: below this AGV speed [m/s] its heading (and so its yaw rate) is undefined: taken as 0
MIN_TARGET_SPEED_MPS = 0.05


def marker_centre_px(corners_px: np.ndarray) -> np.ndarray:
    """The image of the marker's centre [px] (N, 2): the intersection of the diagonals
    1-3 and 2-4 of its four corners (N, 4, 2) (cyclic order, as ArUco's).

    A perspective projection maps lines to lines, so the centre of the square (where its
    diagonals cross) is imaged exactly where the imaged diagonals cross. The *mean* of the
    four corner pixels is not the centre's image when the marker plane is not parallel to
    the image plane (perspective foreshortening: ~0.1 px at 4 m with a 0.5 m marker and a few
    degrees of tilt), a systematic error a noise-free log resolves. NaN where the diagonals
    are (nearly) parallel or a corner is missing.
    """
    c = np.asarray(corners_px, dtype=float)
    a, b, cc, d = c[:, 0], c[:, 1], c[:, 2], c[:, 3]
    r1, r2 = cc - a, d - b
    det = r1[:, 0] * (-r2[:, 1]) - r1[:, 1] * (-r2[:, 0])
    rhs = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (rhs[:, 0] * (-r2[:, 1]) - rhs[:, 1] * (-r2[:, 0])) / det
    scale = np.hypot(r1[:, 0], r1[:, 1]) * np.hypot(r2[:, 0], r2[:, 1])
    s = np.where(np.abs(det) > 1e-9 * np.maximum(scale, 1e-300), s, np.nan)
    return a + s[:, None] * r1


def _sg(x: np.ndarray, window: int, dt_s: float, deriv: int = 0) -> np.ndarray:
    return savgol_filter(np.asarray(x, dtype=float), window, 2, deriv=deriv, delta=dt_s,
                         axis=0, mode="interp")


def target_yaw_rate(tv_world_xy: np.ndarray, dt_s: float) -> np.ndarray:
    """Yaw rate [rad/s] (N,) of a ground vehicle driving along its velocity ``(tvx, tvy)``
    [m/s] (N, 2): the rate of turn of the velocity direction (0 where slower than
    :data:`MIN_TARGET_SPEED_MPS`)."""
    tv = np.asarray(tv_world_xy, dtype=float)
    speed = np.hypot(tv[:, 0], tv[:, 1])
    heading = np.unwrap(np.arctan2(tv[:, 1], tv[:, 0]))
    rate = np.gradient(heading, dt_s) if len(tv) > 1 else np.zeros(len(tv))
    return np.where(speed > MIN_TARGET_SPEED_MPS, rate, 0.0)


def relative_camera_twist(R_wb, w_body, v_world, p_world, target_p_world, target_v_world,
                          target_yaw_rate_radps, R_body_cam, t_body_cam_m):
    """The camera's twist relative to the (moving, turning) target frame, camera-frame
    components: ``nu`` [m/s] (N, 3), ``omega`` [rad/s] (N, 3) (see the module docstring).

    Args: body->world ``R_wb`` (N, 3, 3); ``w_body`` [rad/s] (N, 3) FLU; ``v_world`` [m/s],
    ``p_world`` [m] (N, 3) ENU; the target's centre ``target_p_world`` [m] and velocity
    ``target_v_world`` [m/s] (N, 3); its yaw rate [rad/s] (N,); the camera mount
    ``R_body_cam`` (camera->body) and ``t_body_cam_m`` [m] (body frame). The batched NumPy
    call of :func:`pinnvs.camera.camera_twist`.
    """
    def comps(x):          # (N, ...) array -> nested lists of (N,) components
        x = np.asarray(x, dtype=float)
        return [comps(x[:, i]) for i in range(x.shape[1])] if x.ndim > 1 else x

    nu, omega = camera_twist(comps(R_wb), comps(w_body), comps(v_world),
                             np.asarray(R_body_cam, dtype=float).tolist(),
                             np.asarray(t_body_cam_m, dtype=float).tolist(), comps(p_world),
                             comps(target_p_world), comps(target_v_world),
                             np.asarray(target_yaw_rate_radps, dtype=float))
    return np.column_stack(nu), np.column_stack(omega)


def corner_depths_m(uv_px, f_px, R_wb, p_world, target_z_m, R_body_cam, t_body_cam_m):
    """Depth ``Z_c`` [m] (N, 4) of each corner: its pixel ``uv_px`` (N, 4, 2) [px]
    back-projected with ``f_px`` onto the horizontal marker plane ``z = target_z_m`` (N,)
    (:func:`pinnvs.camera.depth_on_plane`)."""
    R_wc = R_wb @ R_body_cam
    p_cz = p_world[:, 2] + np.einsum("nj,j->n", R_wb[:, 2, :], np.asarray(t_body_cam_m, float))
    row_z = [R_wc[:, 2, j][:, None] for j in range(3)]
    with np.errstate(divide="ignore", invalid="ignore"):
        return depth_on_plane(uv_px[..., 0], uv_px[..., 1], f_px, row_z,
                              (p_cz - target_z_m)[:, None])


def window_ok(ok: np.ndarray, window: int) -> np.ndarray:
    """True where every sample of the centred ``window`` is ``ok``."""
    ok = np.asarray(ok, dtype=bool)
    bad = np.convolve((~ok).astype(float), np.ones(window), mode="same")
    return (bad < 0.5) & ok


def _fill(x: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Rows not ``ok`` linearly interpolated from their neighbours (so the filter runs; such
    rows and their windows are masked afterwards)."""
    x = np.array(x, dtype=float, copy=True)
    idx = np.arange(len(x))
    if not ok.any():
        return np.zeros_like(x)
    flat = x.reshape(len(x), -1)
    for j in range(flat.shape[1]):
        flat[~ok, j] = np.interp(idx[~ok], idx[ok], flat[ok, j])
    return flat.reshape(x.shape)


def measured_feature_accel(uv_px: np.ndarray, ok: np.ndarray, window: int, dt_s: float
                           ) -> np.ndarray:
    """Savitzky-Golay second derivative [px/s^2] (N, 8), ordered ``u1, v1, ..., u4, v4``, of
    the raw corner pixels ``uv_px`` (N, 4, 2); NaN where the window is not all ``ok``."""
    acc = _sg(_fill(uv_px, ok), window, dt_s, deriv=2).reshape(len(uv_px), 8)
    return np.where(window_ok(ok, window)[:, None], acc, np.nan)


def feature_motion_inputs(sig: Signals, f_px: float | None = None,
                          R_body_cam: np.ndarray | None = None):
    """What Eq. 6 needs on the rows of ``sig``: the filtered corner pixels ``uv`` (N, 4, 2)
    [px], their depths ``Z`` (N, 4) [m], the relative twist ``V`` (N, 6) [m/s, rad/s] and its
    derivative ``A`` (N, 6) [m/s^2, rad/s^2], camera frame, and the usable rows ``good`` (N,)
    (see the module docstring). Filters the whole time-ordered history of ``sig``
    (:meth:`Signals.history`) and returns the rows of ``sig``; ``f_px`` [px] and
    ``R_body_cam`` default to the sidecar's nominal camera."""
    root, idx = sig.history()
    if root.uv_corners_px is None:
        raise ValueError("the signals hold no image features (u1..v4) with target columns")
    f = float(root.f_px if f_px is None else f_px)
    R_bc = np.asarray(root.R_body_cam if R_body_cam is None else R_body_cam, dtype=float)
    w, dt = int(root.img_window), float(np.median(root.dt))
    ok = root.img_ok_raw
    nu, om = relative_camera_twist(root.img_R_wb, root.img_w_body, root.img_v_world,
                                   root.img_p_world, root.target_p_world, root.target_v_world,
                                   root.target_yaw_rate, R_bc, root.t_body_cam_m)
    tw = np.hstack([nu, om])
    V = _sg(tw, w, dt)
    A = _sg(tw, w, dt, deriv=1)
    uv = _sg(_fill(root.uv_corners_px, ok), w, dt)                 # (N, 4, 2)
    Z = corner_depths_m(uv, f, root.img_R_wb, _sg(root.img_p_world, w, dt),
                        root.target_p_world[:, 2], R_bc, root.t_body_cam_m)
    good = window_ok(ok, w) & np.all(np.isfinite(Z) & (Z > 0.1), axis=1)
    Z = np.where(good[:, None], Z, 1.0)
    return uv[idx], Z[idx], V[idx], A[idx], good[idx]


def predict_feature_accel(sig: Signals, f_px: float | None = None,
                          R_body_cam: np.ndarray | None = None) -> np.ndarray:
    """Predicted corner accelerations ``r_ddot`` [px/s^2] (N, 8), ordered ``u1, v1, ...``,
    from Eq. 6 (:func:`pinnvs.camera.pixel_motion`: interaction matrix and the derived
    second-order terms) with the relative twist (module docstring); NaN on unusable rows.

    ``f_px`` [px] and ``R_body_cam`` default to the sidecar's nominal camera (the camera
    effects' regressors evaluate other values).
    """
    root, _ = sig.history()
    f = float(root.f_px if f_px is None else f_px)
    uv, Z, V, A, good = feature_motion_inputs(sig, f_px, R_body_cam)
    Vc = [V[:, j:j + 1] for j in range(6)]
    Ac = [A[:, j:j + 1] for j in range(6)]
    _, (udd, vdd) = pixel_motion(uv[..., 0], uv[..., 1], Z, f, Vc, Ac)
    out = np.stack([udd, vdd], axis=-1).reshape(len(uv), 8)
    out[~good] = np.nan
    return out


def feature_accel_derivative(sig: Signals, *, focal_scale: bool = False,
                             axis: int | None = None, eps: float = 1e-4) -> np.ndarray:
    """Derivative of :func:`predict_feature_accel` [px/s^2 per unit] (N, 8), by central
    differences: with respect to the focal length's relative error ``delta`` (``f (1 +
    delta)``, ``focal_scale=True``), or to a small camera rotation [rad] about the camera's own
    ``axis`` (0, 1, 2: ``R_bc Rx/Ry/Rz(a)``, as :class:`~pinnvs.effects.catalog.CameraTilt`)."""
    root, _ = sig.history()
    f, R_bc = float(root.f_px), np.asarray(root.R_body_cam, dtype=float)
    if focal_scale:
        hi = predict_feature_accel(sig, f_px=f * (1 + eps))
        lo = predict_feature_accel(sig, f_px=f * (1 - eps))
    else:
        e = np.zeros(3)
        e[axis] = eps
        hi = predict_feature_accel(sig, R_body_cam=R_bc @ rotation_xyz(*e))
        lo = predict_feature_accel(sig, R_body_cam=R_bc @ rotation_xyz(*(-e)))
    return (hi - lo) / (2 * eps)
