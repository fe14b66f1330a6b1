"""The downward camera, two modes: *projected* (pinhole, fast) and *rendered* (MuJoCo + ArUco).

Both return the marker's four corners, ArUco order, as the paper's n = 4 points of interest,
in pixels relative to the principal point (``u = f X_c / Z_c``, ``v = f Y_c / Z_c``, camera
frame of :data:`pinnvs.frames.R_BODY_CAM_NOMINAL`), plus a visibility flag. Both use the
*true* camera (:attr:`Plant.camera_truth`: an effect may change its focal length or mounting),
and both pass the pixels through every effect's
:meth:`~pinnvs.effects.base.Effect.corrupt_pixels` (noise, latency, dropouts), so the two
modes differ only in how the pixels are found:

* :class:`ProjectedCamera`: the pinhole projection of the marker's true corners; the marker is
  visible when it is in front of the camera and all four corners lie inside the image.
* :class:`RenderedCamera`: an offscreen MuJoCo frame (EGL) -> ``cv2.aruco.ArucoDetector`` with
  sub-pixel corner refinement -> the corners of our marker id (visible when detected).
  OpenCV's pixel centres are integers, so the principal point sits at
  ``((width - 1) / 2, (height - 1) / 2)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import marker_corners_world, project, world_to_camera
from ..effects.base import Effect
from ..params import CameraParams
from .plant import Plant

#: frame rate of the rendered camera by default [frames/s]: the paper's Logitech BRIO 500
#: webcam delivers 30 frames/s (the 50 Hz outer loop uses the latest frame, with its age)
WEBCAM_FPS = 30.0

__all__ = ["WEBCAM_FPS", "CameraFrame", "ProjectedCamera", "RenderedCamera", "make_camera",
           "project_points_px", "CAMERA_MODES"]


@dataclass
class CameraFrame:
    """One camera sample.

    Attributes:
        t: time the image was taken [s].
        uv_px: corners (4, 2) [px] relative to the principal point; NaN when not visible.
        visible: True when all four corners were found.
        image: the RGB frame (rendered mode only, when ``keep_image``), else None.
    """

    t: float
    uv_px: np.ndarray
    visible: bool
    image: np.ndarray | None = None


def project_points_px(p_world: np.ndarray, R_world_cam: np.ndarray, p_world_cam: np.ndarray,
                      f_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of world points (N, 3) [m] -> pixels (N, 2) [px] and depths Z_c (N,) [m].

    ``X_c = R_world_cam^T (P - p_world_cam)``, then :func:`pinnvs.camera.project`
    (``u = f X_c / Z_c``, ``v = f Y_c / Z_c``, the relation behind Eq. 5's interaction
    matrix); a point behind the camera (``Z_c <= 0``) gets NaN pixels instead of an error.
    """
    P_c = world_to_camera(p_world, R_world_cam, p_world_cam)
    Z = P_c[:, 2]
    if Z.min() > 0.0:
        return project(P_c, f_px), Z
    uv = np.full((len(Z), 2), np.nan)
    front = Z > 0.0
    if front.any():
        uv[front] = project(P_c[front], f_px)
    return uv, Z


def _pixel_effects(plant: Plant) -> list[Effect]:
    return [e for e in plant.effects
            if getattr(type(e), "corrupt_pixels") is not Effect.corrupt_pixels]


class _Camera:
    mode = "camera"

    def __init__(self, plant: Plant):
        self.plant = plant
        cam: CameraParams = plant.params.camera
        self.width_px, self.height_px = cam.width_px, cam.height_px
        self._pixel_fx = _pixel_effects(plant)

    def _finish(self, t: float, uv: np.ndarray | None, image=None) -> CameraFrame:
        if uv is not None:
            for e in self._pixel_fx:
                uv = e.corrupt_pixels(uv, t, self.plant.rng)
                if uv is None:
                    break
        if uv is None or not np.all(np.isfinite(uv)):
            return CameraFrame(t, np.full((4, 2), np.nan), False, image)
        return CameraFrame(t, np.asarray(uv, dtype=float).reshape(4, 2), True, image)

    def observe(self) -> CameraFrame:  # pragma: no cover - abstract
        raise NotImplementedError

    def close(self) -> None:
        pass


class ProjectedCamera(_Camera):
    """Pinhole projection of the marker's true corners (fast: for sweeps)."""

    mode = "projected"

    def true_pixels(self) -> tuple[np.ndarray, np.ndarray]:
        """Uncorrupted corner pixels (4, 2) [px] and depths (4,) [m] with the true camera."""
        p = self.plant
        R_wc, p_wc = p.camera_pose_world()
        return project_points_px(p.marker_corners_world(), R_wc, p_wc, p.camera_truth.f_px)

    def __init__(self, plant: Plant):
        super().__init__(plant)
        self._corners_m = [tuple(float(x) for x in c) for c in plant.marker_corners_m]
        self._cam_truth = None     # the true camera the float constants below belong to
        self._cam_f: tuple = ()

    def _camera_floats(self) -> tuple:
        """``(R_body_cam as 9 floats, t_body_cam_m as 3 floats, f_px)`` of the true camera
        (recomputed when the plant's :attr:`~Plant.camera_truth` changes: a reset)."""
        cam = self.plant.camera_truth
        if cam is not self._cam_truth:
            self._cam_truth = cam
            self._cam_f = (tuple(np.asarray(cam.R_body_cam, dtype=float).ravel().tolist()),
                           tuple(np.asarray(cam.t_body_cam_m, dtype=float).tolist()),
                           float(cam.f_px))
        return self._cam_f

    def true_pixels_f(self) -> tuple[list[float], list[float]]:
        """:meth:`true_pixels` in plain floats (the closed loop's fast path, ~5x faster at
        this size than the arrays): ``(uv_px [u0, v0, u1, v1, ...] (8), Z_c (4) [m])``.

        The same relations as :func:`project_points_px` with :meth:`Plant.camera_pose_world`
        and :meth:`Plant.marker_corners_world`: ``R_wc = R_wb R_bc``, ``p_wc = p + R_wb t_bc``,
        ``X_c = R_wc^T (P - p_wc)``, ``u = f X_c / Z_c``, ``v = f Y_c / Z_c``
        (``tests/test_sim_vision.py`` checks the two agree); NaN pixels behind the camera.
        """
        p = self.plant
        (b00, b01, b02, b10, b11, b12, b20, b21, b22), (tx, ty, tz), f = self._camera_floats()
        x, y, z, w, i, j, k = p.data.qpos[0:7].tolist()
        # R_world_body of the unit quaternion (w, i, j, k), as mju_quat2Mat
        r00, r01, r02 = w * w + i * i - j * j - k * k, 2 * (i * j - w * k), 2 * (i * k + w * j)
        r10, r11, r12 = 2 * (i * j + w * k), w * w - i * i + j * j - k * k, 2 * (j * k - w * i)
        r20, r21, r22 = 2 * (i * k - w * j), 2 * (j * k + w * i), w * w - i * i - j * j + k * k
        # camera position p_wc = p + R_wb t_bc and rotation R_wc = R_wb R_bc
        cx = x + r00 * tx + r01 * ty + r02 * tz
        cy = y + r10 * tx + r11 * ty + r12 * tz
        cz = z + r20 * tx + r21 * ty + r22 * tz
        c00, c01, c02 = (r00 * b00 + r01 * b10 + r02 * b20, r00 * b01 + r01 * b11 + r02 * b21,
                         r00 * b02 + r01 * b12 + r02 * b22)
        c10, c11, c12 = (r10 * b00 + r11 * b10 + r12 * b20, r10 * b01 + r11 * b11 + r12 * b21,
                         r10 * b02 + r11 * b12 + r12 * b22)
        c20, c21, c22 = (r20 * b00 + r21 * b10 + r22 * b20, r20 * b01 + r21 * b11 + r22 * b21,
                         r20 * b02 + r21 * b12 + r22 * b22)
        # the marker's corners in the world: centre + R_z(yaw) corner
        if p.agv_trajectory is None:
            mx, my, yaw = 0.0, 0.0, 0.0
        else:
            mx, my, _, _, yaw = p._agv_path_state(float(p.data.time))
        mz = p.geometry.agv_top_m
        cyaw, syaw = math.cos(yaw), math.sin(yaw)
        uv: list[float] = []
        Zs: list[float] = []
        for ax, ay, az in self._corners_m:
            dx = mx + cyaw * ax - syaw * ay - cx
            dy = my + syaw * ax + cyaw * ay - cy
            dz = mz + az - cz
            Xc = c00 * dx + c10 * dy + c20 * dz
            Yc = c01 * dx + c11 * dy + c21 * dz
            Zc = c02 * dx + c12 * dy + c22 * dz
            Zs.append(Zc)
            if Zc > 0.0:
                uv += (f * Xc / Zc, f * Yc / Zc)
            else:
                uv += (math.nan, math.nan)
        return uv, Zs

    def observe(self) -> CameraFrame:
        uv, Z = self.true_pixels_f()
        hw, hh = 0.5 * self.width_px, 0.5 * self.height_px
        # all in front (then all pixels are numbers) and all inside the image
        inside = min(Z) > 0.0
        if inside:
            us, vs = uv[0::2], uv[1::2]
            inside = -hw < min(us) and max(us) < hw and -hh < min(vs) and max(vs) < hh
        t = float(self.plant.data.time)
        if not inside:
            return self._finish(t, None)
        uv_px = np.array(uv).reshape(4, 2)
        if not self._pixel_fx:    # inside the image: finite, nothing to corrupt
            return CameraFrame(t, uv_px, True)
        return self._finish(t, uv_px)


class RenderedCamera(_Camera):
    """Offscreen MuJoCo rendering + ``cv2.aruco.ArucoDetector`` (sub-pixel corners).

    Args:
        plant: the plant to look at.
        keep_image: keep each frame's RGB image in :attr:`CameraFrame.image`.
    """

    mode = "rendered"

    def __init__(self, plant: Plant, keep_image: bool = False):
        super().__init__(plant)
        import cv2

        self._cv2 = cv2
        cam = plant.params.camera
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, cam.aruco_dictionary))
        prm = cv2.aruco.DetectorParameters()
        prm.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        prm.cornerRefinementWinSize = 3
        prm.cornerRefinementMaxIterations = 50
        prm.cornerRefinementMinAccuracy = 0.01
        self.detector = cv2.aruco.ArucoDetector(dictionary, prm)
        self.marker_id = int(cam.marker_id)
        self.keep_image = keep_image
        self._c = np.array([(self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0])

    def detect(self, image_rgb: np.ndarray) -> np.ndarray | None:
        """Our marker's corners (4, 2) [px, relative to the principal point] in an RGB frame,
        or None when it is not detected."""
        gray = self._cv2.cvtColor(image_rgb, self._cv2.COLOR_RGB2GRAY)
        corners, ids, _ = self.detector.detectMarkers(gray)
        if ids is None:
            return None
        for c, i in zip(corners, np.ravel(ids)):
            if int(i) == self.marker_id:
                return np.asarray(c, dtype=float).reshape(4, 2) - self._c
        return None

    def observe(self) -> CameraFrame:
        img = self.plant.render()
        uv = self.detect(img)
        return self._finish(self.plant.t, uv, img if self.keep_image else None)

    def close(self) -> None:
        self.plant.close()


CAMERA_MODES = {"projected": ProjectedCamera, "rendered": RenderedCamera}


def make_camera(mode: str, plant: Plant, **kw) -> _Camera:
    """``"projected"`` or ``"rendered"`` camera on a plant."""
    try:
        return CAMERA_MODES[mode](plant, **kw)
    except KeyError:
        raise ValueError(f"unknown camera mode '{mode}'; choose 'projected' or "
                         f"'rendered'") from None


def projected_corners_for_log(log, params=None) -> np.ndarray:
    """Pinhole projection (nominal camera) of the marker's corners for each row of a simulator
    log, from the logged vehicle pose and the AGV path in its sidecar: (N, 4, 2) [px].

    Used to check the rendered camera against the projected one over a flight.
    """
    from ..frames import quat_to_rotmat
    from ..params import TABLE_I
    from .scene import GEOMETRY
    from .trajectories import make_trajectory

    params = params or TABLE_I
    tr = log.meta["trajectory"]
    path = make_trajectory(tr["name"], radius_m=tr["radius_m"], speed_mps=tr["speed_mps"])
    size_m = float(log.meta["marker_size"])
    R_bc = np.asarray(log.meta["R_body_cam"], dtype=float)
    t_bc = np.asarray(log.meta["t_body_cam"], dtype=float)
    out = np.empty((len(log), 4, 2))
    for i, (t, p, q) in enumerate(zip(log.t, log.p_world, log.q_wb)):
        x, y, _, _, yaw = path.state(float(t))
        P = marker_corners_world([x, y, GEOMETRY.agv_top_m], yaw, size_m)
        R_wb = quat_to_rotmat(q)
        out[i] = project_points_px(P, R_wb @ R_bc, p + R_wb @ t_bc, float(log.meta["f"]))[0]
    return out
