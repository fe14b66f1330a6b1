"""Projected against rendered camera (engineer B)."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from pinnvs.params import TABLE_I  # noqa: E402
from pinnvs.sim.plant import Plant  # noqa: E402
from pinnvs.sim.runner import fly  # noqa: E402
from pinnvs.sim.trajectories import make_trajectory  # noqa: E402
from pinnvs.sim.vision import (ProjectedCamera, RenderedCamera, project_points_px,  # noqa: E402
                               projected_corners_for_log)


def test_rendered_agrees_with_projected_over_a_flight():
    # frames at the outer rate, so that each logged row's pixels are of that row's time
    log = fly(duration_s=3.0, camera="rendered", seed=1, camera_hz=50.0)
    d = log.data
    assert d["visible"].mean() >= 0.95
    uv_r = log.pixels[d["visible"].to_numpy() == 1]
    uv_p = projected_corners_for_log(log)[d["visible"].to_numpy() == 1]
    dist = np.linalg.norm(uv_r - uv_p, axis=2)
    assert np.median(dist) <= 1.0, np.median(dist)
    assert np.percentile(dist, 95) <= 2.0


def test_modes_agree_at_random_poses_and_order_of_corners():
    p = Plant(agv_trajectory=make_trajectory("circle", radius_m=1.0))
    proj, rend = ProjectedCamera(p), RenderedCamera(p)
    rng = np.random.default_rng(3)
    x0, y0 = p.agv_trajectory.position(0.0)
    seen = 0
    try:
        for _ in range(12):
            p.reset(p_world=(x0 + rng.normal(0, 0.4), y0 + rng.normal(0, 0.4),
                             rng.uniform(1.5, 5.0)), yaw_rad=rng.uniform(-np.pi, np.pi))
            a, b = proj.observe(), rend.observe()
            if a.visible and b.visible:
                seen += 1
                # same corner order (ArUco's), within a pixel
                assert np.max(np.linalg.norm(a.uv_px - b.uv_px, axis=1)) < 1.0
    finally:
        rend.close()
    assert seen >= 8


def test_projection_formula_and_fast_path_agree():
    p = Plant(agv_trajectory=make_trajectory("lemniscate"))
    p.reset(p_world=(1.2, 0.1, 3.0), yaw_rad=0.3)
    uv, Z = ProjectedCamera(p).true_pixels()
    R, c = p.camera_pose_world()
    uv2, Z2 = project_points_px(p.marker_corners_world(), R, c, p.camera_truth.f_px)
    assert np.allclose(uv, uv2) and np.allclose(Z, Z2)
    # level camera over the marker centre: corners symmetric about the principal point
    ctr, _, _ = p.agv_state()
    p.reset(p_world=(ctr[0], ctr[1], 4.0))
    uv, Z = ProjectedCamera(p).true_pixels()
    assert np.allclose(uv.mean(axis=0), 0.0, atol=1e-9)
    assert np.allclose(Z, 4.0 - 0.06 - 0.30)
    side = np.linalg.norm(uv[0] - uv[1])
    assert np.isclose(side, p.camera_truth.f_px * 0.5 / (4.0 - 0.36))


def test_one_corner_order_and_one_projection():
    """The simulator's marker corners and pinhole are engineer A's (pinnvs.augmented,
    pinnvs.camera): same ArUco order, same pixels."""
    from pinnvs.augmented import pixels_from_pose, square_marker_corners
    from pinnvs.frames import euler_to_rotmat, R_BODY_CAM_NOMINAL
    from pinnvs.sim.scene import marker_corners_marker_m

    assert np.array_equal(marker_corners_marker_m(0.5), square_marker_corners(0.5))
    p = Plant(agv_trajectory=make_trajectory("cardioid", radius_m=1.5))
    p.reset(p_world=(0.3, -0.2, 3.0))
    p.step(TABLE_I.hover_thrust_N, np.zeros(3), 0.6)   # the AGV has turned
    c, _, yaw = p.agv_state()
    assert np.allclose(p.marker_corners_world(), square_marker_corners(0.5, c, yaw), atol=1e-12)
    # the projected camera (nominal camera: no effects) = the ADVS model's pixels of a pose
    uv, _ = ProjectedCamera(p).true_pixels()
    m = p.measure()
    from pinnvs.frames import quat_to_euler
    t_bc = np.asarray(p.geometry.t_body_cam_m)
    R_wb = euler_to_rotmat(*quat_to_euler(m.q_wb))
    r = pixels_from_pose(m.p_world + R_wb @ t_bc, quat_to_euler(m.q_wb),
                         p.marker_corners_world(), TABLE_I.camera.f_px, R_BODY_CAM_NOMINAL)
    assert np.allclose(uv.ravel(), r, atol=1e-9)
    # behind the camera: NaN pixels, not an error
    uv2, Z = project_points_px(np.array([[0.0, 0.0, 10.0], [0.0, 0.0, 0.0]]), np.diag(
        [1.0, -1.0, -1.0]), np.array([0.0, 0.0, 4.0]), 250.0)
    assert np.isnan(uv2[0]).all() and np.allclose(uv2[1], 0.0) and Z[0] < 0 < Z[1]
