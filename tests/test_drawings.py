"""The book's drawings (pinnvs.drawings): the geometry drawn is the model's, the layout fits."""
from __future__ import annotations

import itertools

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from pinnvs import drawings  # noqa: E402
from pinnvs.params import CAMERA  # noqa: E402


def test_fig1_corners_are_the_pinhole_projection_of_the_drawn_pose():
    pose = drawings.FramesPose()
    fig, uv = drawings.frames_and_camera(pose)
    # independent of pinnvs.frames / pinnvs.camera: scipy's Z-Y-X Euler rotation, the downward
    # camera written out (x_c = -y_b, y_c = -x_b, z_c = -z_b), the pinhole u = f X/Z
    phi, theta, psi = pose.euler_rad
    R_wb = Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()
    R_bc = np.column_stack([[0, -1, 0], [-1, 0, 0], [0, 0, -1]])
    a = CAMERA.marker_size_m / 2
    c, s = np.cos(pose.marker_yaw_rad), np.sin(pose.marker_yaw_rad)
    local = np.array([[-a, a, 0], [a, a, 0], [a, -a, 0], [-a, -a, 0]])
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    P_world = local @ Rz.T + np.asarray(pose.marker_world)
    P_cam = (P_world - np.asarray(pose.p_world)) @ (R_wb @ R_bc)
    expected = CAMERA.f_px * P_cam[:, :2] / P_cam[:, 2:3]
    assert np.allclose(uv, expected, atol=1e-9)
    # and the image panel draws exactly those points, inside the image
    image_ax = fig.axes[1]
    drawn = [np.column_stack(line.get_data()) for line in image_ax.lines
             if len(line.get_xdata()) == 4]
    assert any(np.allclose(d, uv) for d in drawn)
    assert np.all(np.abs(uv) < [CAMERA.width_px / 2, CAMERA.height_px / 2])
    assert fig.get_figwidth() <= 7.0
    plt.close(fig)


def test_fig2_blocks_fit_and_do_not_overlap():
    fig = drawings.block_diagram()
    boxes = [b[0] for b in drawings.BLOCKS.values()]
    for x, y, w, h in boxes:
        assert 0 <= x and x + w <= 10 and 0 <= y and y + h <= 6
    for (x1, y1, w1, h1), (x2, y2, w2, h2) in itertools.combinations(boxes, 2):
        assert x1 + w1 <= x2 or x2 + w2 <= x1 or y1 + h1 <= y2 or y2 + h2 <= y1
    assert {g for _, _, g in drawings.BLOCKS.values()} == {"offline", "companion", "px4",
                                                           "world"}
    assert fig.get_figwidth() <= 7.0
    plt.close(fig)
