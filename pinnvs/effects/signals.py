"""What the fitting side of an effect sees: signals computed from a flight log.

:class:`Signals` holds, for ``N`` log intervals ``[t_k, t_{k+1}]``, the measured state at the
interval's midpoint and the command held over it (a log row's command is what the
controller sent at ``t_k``, applied until ``t_{k+1}``). Every effect's
:meth:`~pinnvs.effects.base.Effect.regressors` is a function of these arrays only, so it can
be evaluated on a log (diagnosis) and on a predicted state (multi-step rollouts) alike.

Channels of a regressor (what one unit of the effect's coefficient adds):

* ``"accel_world"``: translational acceleration, world ENU [m/s^2], ``(N, 3)``;
* ``"alpha_body"``: angular acceleration, body FLU [rad/s^2], ``(N, 3)``;
* ``"pixel"``: marker-centre pixel position [px], ``(N, 2)``;
* ``"pixel_accel"``: the four corners' pixel accelerations [px/s^2], ``(N, 8)``, ordered
  ``u1, v1, ..., u4, v4`` (see :mod:`pinnvs.effects.image_motion`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..params import TABLE_I
from ..rotors import allocation_matrix, allocation_matrix_inverse

__all__ = ["Signals", "CHANNELS", "CHANNEL_UNITS", "allocation_matrix"]

#: channel name -> number of components.
CHANNELS = {"accel_world": 3, "alpha_body": 3, "pixel": 2, "pixel_accel": 8}
CHANNEL_UNITS = {"accel_world": "m/s^2", "alpha_body": "rad/s^2", "pixel": "px",
                 "pixel_accel": "px/s^2"}
#: the fields of :class:`Signals` that are not per-sample arrays (never subset)
_NOT_PER_SAMPLE = ("inertia_kgm2", "R_body_cam", "t_body_cam_m")


@dataclass
class Signals:
    """Measured and commanded signals over ``N`` samples (see the module docstring).

    Attributes:
        t: time [s], (N,).
        dt: duration of each interval [s], (N,).
        p_world: position, world ENU [m], (N, 3).
        v_world: velocity, world ENU [m/s], (N, 3).
        R_wb: rotation body->world, (N, 3, 3).
        w_body: angular rate, body FLU [rad/s], (N, 3).
        thrust_N: commanded collective thrust [N], (N,).
        moments_body: commanded body moments [N m], (N, 3).
        thrust_rate: backward difference of the commanded thrust [N/s], (N,).
        moments_rate: backward difference of the commanded moments [N m/s], (N, 3).
        height_m: height of the centre of mass over the surface beneath it [m], (N,): from
            the range sensor where the log has one (:func:`pinnvs.diagnose.data.height_over_surface_m`).
        mass_kg, inertia_kgm2, g: the nominal parameters from the sidecar.
        arm_length_m, yaw_moment_coeff_m: rotor geometry (sidecar, or Table I defaults).
        uv_meas_px: measured marker-centre pixel [px], (N, 2) or None.
        p_cam_m: marker centre in the nominal camera frame [m], (N, 3) or None.
        f_px: nominal focal length [px] or None.
        pixel_ok: rows where ``uv_meas_px`` and ``p_cam_m`` are usable, (N,) bool.

        For the image-feature accelerations (:mod:`pinnvs.effects.image_motion`), at the log
        rows ``t_k`` (not the midpoints), raw (unfiltered):
        uv_corners_px: corner pixels (N, 4, 2) [px]; img_ok_raw: rows with all four corners
        visible (N,) bool; img_R_wb, img_w_body, img_v_world, img_p_world: the vehicle's
        attitude, rate [rad/s], velocity [m/s], position [m]; target_p_world [m],
        target_v_world [m/s] (N, 3): the marker centre and the AGV's velocity;
        target_yaw_rate [rad/s] (N,); R_body_cam (3, 3), t_body_cam_m (3,) [m]: the nominal
        camera mount; img_window: the Savitzky-Golay window [samples].
    """

    t: np.ndarray
    dt: np.ndarray
    p_world: np.ndarray
    v_world: np.ndarray
    R_wb: np.ndarray
    w_body: np.ndarray
    thrust_N: np.ndarray
    moments_body: np.ndarray
    thrust_rate: np.ndarray
    moments_rate: np.ndarray
    height_m: np.ndarray
    mass_kg: float
    inertia_kgm2: np.ndarray
    g: float
    arm_length_m: float = TABLE_I.arm_length_m
    yaw_moment_coeff_m: float = TABLE_I.yaw_moment_coeff_m
    #: rotor thrust limit [N] (sidecar, else :mod:`pinnvs.diagnose.achievable`'s default)
    max_rotor_thrust_N: float | None = None
    uv_meas_px: np.ndarray | None = None
    p_cam_m: np.ndarray | None = None
    f_px: float | None = None
    pixel_ok: np.ndarray | None = field(default=None)
    uv_corners_px: np.ndarray | None = None
    img_ok_raw: np.ndarray | None = None
    img_R_wb: np.ndarray | None = None
    img_w_body: np.ndarray | None = None
    img_v_world: np.ndarray | None = None
    img_p_world: np.ndarray | None = None
    target_p_world: np.ndarray | None = None
    target_v_world: np.ndarray | None = None
    target_yaw_rate: np.ndarray | None = None
    R_body_cam: np.ndarray | None = None
    t_body_cam_m: np.ndarray | None = None
    img_window: int | None = None
    #: the full, time-ordered signals this one is a subset of, and its rows there (set by
    #: :meth:`subset`: effects with a memory, such as a motor lag, filter the full history)
    root: "Signals | None" = field(default=None, repr=False)
    root_index: np.ndarray | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def v_body(self) -> np.ndarray:
        """Velocity in the body frame [m/s], (N, 3)."""
        return np.einsum("nji,nj->ni", self.R_wb, self.v_world)

    @property
    def thrust_dir_world(self) -> np.ndarray:
        """Body +z axis in the world frame, ``R e3``, (N, 3)."""
        return self.R_wb[:, :, 2]

    @property
    def rotor_thrust_N(self) -> np.ndarray:
        """Rotor thrusts [N] (N, 4) that the commanded thrust and moments ask the mixer for."""
        A_inv = allocation_matrix_inverse(self.arm_length_m, self.yaw_moment_coeff_m)
        wrench = np.column_stack([self.thrust_N, self.moments_body])
        return wrench @ A_inv.T

    @property
    def has_pixels(self) -> bool:
        return self.uv_meas_px is not None and self.pixel_ok is not None \
            and bool(np.any(self.pixel_ok))

    @property
    def has_corners(self) -> bool:
        """True when the image-feature acceleration channel can be evaluated."""
        return self.uv_corners_px is not None and self.img_ok_raw is not None \
            and bool(np.any(self.img_ok_raw))

    def world_accel(self, force_world_N: np.ndarray) -> np.ndarray:
        """A world force [N] (N, 3) as an acceleration [m/s^2] of the nominal mass."""
        return np.asarray(force_world_N) / self.mass_kg

    def body_alpha(self, torque_body_Nm: np.ndarray) -> np.ndarray:
        """A body torque [N m] (N, 3) as an angular acceleration [rad/s^2], ``J^-1 tau``."""
        return np.asarray(torque_body_Nm) / np.asarray(self.inertia_kgm2)

    def body_to_world(self, x_body: np.ndarray) -> np.ndarray:
        return np.einsum("nij,nj->ni", self.R_wb, x_body)

    def world_to_body(self, x_world: np.ndarray) -> np.ndarray:
        return np.einsum("nji,nj->ni", self.R_wb, x_world)

    def history(self) -> tuple["Signals", np.ndarray]:
        """The time-ordered signals these rows come from, and their indices there."""
        if self.root is None:
            return self, np.arange(len(self))
        return self.root, self.root_index

    def subset(self, idx: np.ndarray) -> "Signals":
        """The rows ``idx`` (an index or boolean array); :meth:`history` keeps the whole."""
        root, ridx = self.history()
        kw = {}
        for name, val in self.__dict__.items():
            if name in ("root", "root_index"):
                continue
            kw[name] = val[idx] if isinstance(val, np.ndarray) and val.ndim >= 1 \
                and name not in _NOT_PER_SAMPLE else val
        return Signals(**kw, root=root, root_index=ridx[idx])
