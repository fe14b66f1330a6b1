"""Drawings the book needs and the paper has as pictures: computed, not drawn by hand.

* :func:`frames_and_camera` -- the paper's Fig. 1: the world, body and camera frames, the
  downward camera looking at the ArUco marker on the ground vehicle, and the image the camera
  sees, with the marker's corners projected by :func:`pinnvs.camera.project` from the drawn pose
  (so the picture is the model's geometry, not an illustration of it).
* :func:`block_diagram` -- the paper's Fig. 2: offline PINN training, the online NMPC on the
  companion computer, PX4's inner loops on the flight controller, the vehicle and the camera.

Both return a :class:`matplotlib.figure.Figure` no wider than 7 in (the book's text column);
the book glues them as numbered figures. Conventions are those of :mod:`pinnvs.frames` (world
ENU, body FLU, camera ``x_c`` to the vehicle's right, ``y_c`` to its tail, ``z_c`` down:
:data:`pinnvs.frames.R_BODY_CAM_NOMINAL`) and :mod:`pinnvs.camera` (pixels relative to the
principal point).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import camera as cam
from .frames import R_BODY_CAM_NOMINAL, euler_to_rotmat
from .params import CAMERA, CameraParams

__all__ = ["FramesPose", "frames_and_camera", "block_diagram", "BLOCKS"]


@dataclass(frozen=True)
class FramesPose:
    """The pose drawn in :func:`frames_and_camera` (world frame, SI units).

    Attributes:
        p_world: vehicle (and camera) position [m], world ENU.
        euler_rad: roll, pitch, yaw [rad] of the body (FLU) in the world.
        marker_world: centre of the marker on the ground vehicle's deck [m].
        marker_yaw_rad: the marker's (and the vehicle's) heading [rad].
    """

    p_world: tuple[float, float, float] = (0.25, -0.2, 2.0)
    euler_rad: tuple[float, float, float] = (0.06, 0.1, 0.5)
    marker_world: tuple[float, float, float] = (0.0, 0.0, 0.3)
    marker_yaw_rad: float = 0.2


def _arrow3d(ax, origin, direction, color, label, length=0.5):
    d = np.asarray(direction, dtype=float) * length
    o = np.asarray(origin, dtype=float)
    ax.quiver(*o, *d, color=color, arrow_length_ratio=0.25, linewidth=1.6)
    ax.text(*(o + 1.18 * d), label, color=color, fontsize=8, ha="center", va="center")


def frames_and_camera(pose: FramesPose = FramesPose(), camera: CameraParams = CAMERA,
                      marker_size_m: float | None = None):
    """Fig. 1: frames, camera geometry and the image of the marker.

    Left: world frame ``(x_w, y_w, z_w)`` ENU at the origin; body frame ``(x_b, y_b, z_b)`` FLU
    and camera frame ``(x_c, y_c, z_c)`` at the vehicle (``R_wc = R_wb R_bc`` with
    ``R_bc`` = :data:`~pinnvs.frames.R_BODY_CAM_NOMINAL`); the ground vehicle's deck and the
    marker on it; the rays from the camera to the marker's four corners; the height ``h`` [m].
    Right: the ``width x height`` [px] image with the principal point at the centre, ``u``
    to the right and ``v`` down, and the corners ``r_i = (u_i, v_i)`` [px] projected from the
    same pose (``camera.world_to_camera`` then ``camera.project``).

    Returns:
        ``(fig, uv_px)``: the figure (7 x 3.6 in) and the drawn corners ``(4, 2)`` [px].
    """
    import matplotlib.pyplot as plt

    size = camera.marker_size_m if marker_size_m is None else marker_size_m
    f_px = camera.f_px
    R_wb = euler_to_rotmat(*pose.euler_rad)
    R_wc = R_wb @ R_BODY_CAM_NOMINAL
    p = np.asarray(pose.p_world, dtype=float)
    corners = cam.marker_corners_world(pose.marker_world, pose.marker_yaw_rad, size)
    uv_px = cam.project(cam.world_to_camera(corners, R_wb, p, R_BODY_CAM_NOMINAL), f_px)

    fig = plt.figure(figsize=(7.0, 3.6))
    ax = fig.add_axes((-0.06, -0.04, 0.62, 1.08), projection="3d")
    ax.set_proj_type("ortho")
    # ground vehicle's deck (a 1.0 x 0.7 m box) and the marker on it
    c, s = np.cos(pose.marker_yaw_rad), np.sin(pose.marker_yaw_rad)
    deck = np.array([[-0.5, -0.35], [0.5, -0.35], [0.5, 0.35], [-0.5, 0.35], [-0.5, -0.35]])
    deck = deck @ np.array([[c, s], [-s, c]]) + np.asarray(pose.marker_world[:2])
    z_deck = pose.marker_world[2]
    ax.plot(deck[:, 0], deck[:, 1], z_deck, color="0.45", linewidth=1.0)
    for x, y in deck[:-1]:
        ax.plot([x, x], [y, y], [0.0, z_deck], color="0.7", linewidth=0.8)
    ring = np.vstack([corners, corners[:1]])
    ax.plot(ring[:, 0], ring[:, 1], ring[:, 2], color="k", linewidth=1.5)
    ax.text(deck[1, 0] + 0.05, deck[1, 1], 0.0, "ground vehicle\nwith marker", fontsize=7,
            color="0.3")
    for P in corners:
        ax.plot(*np.column_stack([p, P]), color="tab:orange", linewidth=0.7, alpha=0.8)
    # frames: world at a corner of the floor, body (long arrows) and camera (short) at the
    # vehicle; the camera's z_c points down, its x_c and y_c are the body's -y and -x
    names = "xyz"
    for i, col in enumerate(("tab:red", "tab:green", "tab:blue")):
        _arrow3d(ax, (-1.0, -1.0, 0.0), np.eye(3)[i], col, f"${names[i]}_w$", 0.55)
        _arrow3d(ax, p, R_wb[:, i], col, f"${names[i]}_b$", 0.6)
        _arrow3d(ax, p, R_wc[:, i], col, f"${names[i]}_c$", 0.32)
    ax.plot([p[0], p[0]], [p[1], p[1]], [z_deck, p[2]], ":", color="0.3", linewidth=0.9)
    ax.text(p[0] + 0.08, p[1], 0.5 * (p[2] + z_deck) - 0.2, "$h$", fontsize=10)
    ax.set_xlim(-1.0, 1.0); ax.set_ylim(-1.0, 1.0); ax.set_zlim(0.0, 2.3)
    ax.set_box_aspect((1.0, 1.0, 1.15))
    ax.set_xticklabels([]); ax.set_yticklabels([]); ax.set_zticklabels([])
    ax.set_xlabel("x (east)", fontsize=7, labelpad=-12)
    ax.set_ylabel("y (north)", fontsize=7, labelpad=-12)
    ax.set_zlabel("z (up)", fontsize=7, labelpad=-12)
    ax.view_init(elev=20, azim=-25)

    ax2 = fig.add_axes((0.6, 0.13, 0.38, 0.78))
    w, h = camera.width_px, camera.height_px
    ax2.add_patch(plt.Rectangle((-w / 2, -h / 2), w, h, fill=False, color="0.3"))
    quad = np.vstack([uv_px, uv_px[:1]])
    ax2.plot(quad[:, 0], quad[:, 1], "k-", linewidth=1.2)
    ax2.plot(uv_px[:, 0], uv_px[:, 1], "o", color="tab:orange", ms=4)
    for k, (u, v) in enumerate(uv_px):
        ax2.annotate(f"$r_{k + 1}$", (u, v), xytext=(4, 3), textcoords="offset points",
                     fontsize=8)
    ax2.plot(0, 0, "+", color="tab:blue", ms=9)
    ax2.annotate("", (60, 0), (0, 0), arrowprops=dict(arrowstyle="->", color="tab:red"))
    ax2.annotate("", (0, 60), (0, 0), arrowprops=dict(arrowstyle="->", color="tab:green"))
    ax2.text(64, -6, "$u$, $x_c$", color="tab:red", fontsize=8)
    ax2.text(4, 72, "$v$, $y_c$", color="tab:green", fontsize=8)
    ax2.text(-w / 2 + 6, -h / 2 + 16, "forward (top of the image)", fontsize=7, color="0.35")
    ax2.set_xlim(-w / 2 - 10, w / 2 + 10)
    ax2.set_ylim(h / 2 + 10, -h / 2 - 10)      # v grows downwards, as in an image
    ax2.set_aspect("equal")
    ax2.set_xlabel("u [px]", fontsize=8)
    ax2.set_ylabel("v [px]", fontsize=8)
    ax2.tick_params(labelsize=7)
    ax2.set_title(f"image, {w} x {h} px, f = {f_px:.0f} px", fontsize=8)
    return fig, uv_px


#: The blocks of Fig. 2: name -> (x, y, width, height) in the drawing's units (0..10 x 0..6),
#: the text, and the group ("offline", "companion", "px4", "world").
BLOCKS: dict[str, tuple[tuple[float, float, float, float], str, str]] = {
    "P": ((0.1, 4.75, 2.3, 0.9), "data set $\\mathcal{P}$\nparameters ~ $\\mathcal{N}(0,1)$",
          "offline"),
    "D": ((0.1, 3.55, 2.3, 0.9), "data set $\\mathcal{D}$\nflights (simulated)", "offline"),
    "pinn": ((3.0, 4.1, 2.6, 1.1), "PINN training\nphysics + data loss\nL-BFGS",
             "offline"),
    "model": ((6.3, 4.2, 3.5, 0.9), "learned flow map $F_{ADVS}$\n(Eq. 15 + learned $D_{ADVS}$)",
              "offline"),
    "nmpc": ((6.3, 2.2, 3.5, 1.2), "NMPC, 50 Hz\nmonotonic weights,\nadaptive horizon",
             "companion"),
    "features": ((3.0, 2.25, 2.6, 1.1), "ArUco corners $r$ [px]\n+ $h$, attitude, rates\n"
                 "$\\to \\eta_{ADVS}$", "companion"),
    "px4": ((6.3, 0.2, 3.5, 1.1), "attitude + rate loops\n250 Hz, mixer", "px4"),
    "world": ((3.0, 0.2, 2.6, 1.1), "multirotor + ground\nvehicle (MuJoCo)", "world"),
    "cam": ((0.1, 0.2, 2.3, 1.1), "downward camera\n30 frames/s", "world"),
}

_GROUP_STYLE = {
    "offline": ("#e8f0fb", "offline (once)"),
    "companion": ("#fdf1e3", "online: companion computer"),
    "px4": ("#e9f6ea", "online: PX4 flight controller"),
    "world": ("#f2f2f2", "the world"),
}


def block_diagram():
    """Fig. 2: the system's blocks and signals (7 x 4.2 in); returns the figure.

    Offline, the PINN is trained once on the data sets P and D and yields the learned flow map;
    online, the companion computer turns each camera frame into the ADVS state, the NMPC
    predicts with the learned flow map and sends a thrust and attitude setpoint to PX4, whose
    attitude and rate loops drive the motors; the vehicle moves and the camera sees the marker.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyBboxPatch

    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    for (x, y, w, h), text, group in BLOCKS.values():
        face, _ = _GROUP_STYLE[group]
        ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.03,rounding_size=0.12",
                                    facecolor=face, edgecolor="0.35", linewidth=1.0))
        ax.text(x + w / 2, y + h / 2, text, ha="center", va="center", fontsize=7.5)

    def port(name, side):
        (x, y, w, h), _, _ = BLOCKS[name]
        return {"l": (x, y + h / 2), "r": (x + w, y + h / 2), "t": (x + w / 2, y + h),
                "b": (x + w / 2, y)}[side]

    def arrow(a, b, label="", offset=(0.0, 0.12), style="-|>", ls="-"):
        ax.annotate("", b, a, arrowprops=dict(arrowstyle=style, color="0.2", lw=1.1,
                                              linestyle=ls, shrinkA=2, shrinkB=2))
        if label:
            mx, my = (a[0] + b[0]) / 2 + offset[0], (a[1] + b[1]) / 2 + offset[1]
            ax.text(mx, my, label, ha="center", va="bottom", fontsize=6.8, color="0.15")

    arrow(port("P", "r"), (3.0, 4.85))
    arrow(port("D", "r"), (3.0, 4.45))
    arrow(port("pinn", "r"), port("model", "l"), "weights")
    arrow(port("model", "b"), port("nmpc", "t"), "prediction model", offset=(0.95, -0.1),
          ls="--")
    arrow(port("features", "r"), port("nmpc", "l"), "$\\eta_{ADVS}$")
    arrow(port("nmpc", "b"), port("px4", "t"), "thrust $u_T$,\nattitude setpoint",
          offset=(0.85, -0.25))
    arrow(port("px4", "l"), port("world", "r"), "rotor\nthrusts", offset=(0.0, 0.03))
    arrow(port("world", "l"), port("cam", "r"), "pose", offset=(0.0, 0.03))
    arrow(port("cam", "t"), (port("features", "l")[0], port("features", "l")[1]),
          "frames", offset=(-0.45, 0.05))
    arrow((3.9, 1.3), (3.9, 2.25), "estimator", offset=(0.45, -0.05))
    ax.annotate("", (1.25, 3.55), (1.25, 1.3), arrowprops=dict(arrowstyle="-|>", color="0.55",
                                                               lw=0.9, linestyle=":"))
    ax.text(0.55, 2.45, "logged\nflights", fontsize=6.5, color="0.4", ha="center")
    handles = [plt.Rectangle((0, 0), 1, 1, facecolor=face, edgecolor="0.35")
               for face, _ in _GROUP_STYLE.values()]
    ax.legend(handles, [lab for _, lab in _GROUP_STYLE.values()], loc="upper center",
              bbox_to_anchor=(0.5, 1.07), ncol=4, fontsize=6.8, frameon=False)
    ax.set_xlim(0, 10); ax.set_ylim(0, 6)
    ax.set_axis_off()
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=0.93)
    return fig
