"""Physical and experimental parameters of the paper, with units.

Everything here is a number printed in the paper (Table I and Section VI-A), or an assumption
we had to make to turn a printed number into one a model can use; each assumption says so.

>>> from pinnvs.params import TABLE_I
>>> TABLE_I.mass_kg
1.5
>>> round(TABLE_I.camera.focal_px(640, 480), 1)
499.2
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
import math

__all__ = ["MultirotorParams", "CameraParams", "LoopRates", "NMPCSettings", "ExperimentSettings",
           "TABLE_I", "TABLE_I_PRINTED_JY", "CAMERA", "LOOP_RATES", "NMPC", "EXPERIMENT",
           "FULL_FRAME_DIAGONAL_MM"]

#: Diagonal of a 36 mm x 24 mm ("35 mm") film frame [mm].
FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)

#: J_y as printed in Table I [kg m^2]. We do not use it: see :class:`MultirotorParams`.
TABLE_I_PRINTED_JY = 0.00150


@dataclass(frozen=True)
class CameraParams:
    """Downward camera (Table I: f = 27 mm; Section VI-A: Logitech BRIO 500).

    The paper gives the focal length as 27 mm, but every equation (Eqs. 5-7) needs it in
    pixels, and no sensor size or resolution is printed. A webcam's physical focal length is
    about 3-4 mm, so 27 mm can only be the 35 mm-equivalent focal length. That reading is
    consistent with the camera: 27 mm equivalent gives a diagonal field of view of
    2 atan(43.27 / (2 * 27)) = 77.4 deg, and the BRIO 500's middle field-of-view setting is
    78 deg. Hence, for an image of ``width x height`` pixels,

        f_px = f_equiv_mm / 43.27 mm * hypot(width, height).

    Attributes:
        focal_equiv_mm: 35 mm-equivalent focal length [mm] (Table I's "f").
        width_px, height_px: image size used by the simulator [px].
        marker_size_m: side of the ArUco marker on the ground vehicle [m] (not printed; ours).
        aruco_dictionary: OpenCV ArUco dictionary name (not printed; ours).
        marker_id: marker id in that dictionary.
    """

    focal_equiv_mm: float = 27.0
    width_px: int = 320
    height_px: int = 240
    marker_size_m: float = 0.5
    aruco_dictionary: str = "DICT_4X4_50"
    marker_id: int = 7

    def focal_px(self, width_px: int | None = None, height_px: int | None = None) -> float:
        """Focal length in pixels for an image of the given size (defaults: ours) [px]."""
        w = self.width_px if width_px is None else width_px
        h = self.height_px if height_px is None else height_px
        return self.focal_equiv_mm / FULL_FRAME_DIAGONAL_MM * math.hypot(w, h)

    @property
    def f_px(self) -> float:
        """Focal length at the simulator's resolution [px]."""
        return self.focal_px()

    def fov_diagonal_deg(self) -> float:
        """Diagonal field of view implied by the 35 mm-equivalent focal length [deg]."""
        return math.degrees(2 * math.atan(FULL_FRAME_DIAGONAL_MM / (2 * self.focal_equiv_mm)))

    def fov_vertical_deg(self) -> float:
        """Vertical field of view at the simulator's resolution [deg] (what MuJoCo's fovy takes)."""
        return math.degrees(2 * math.atan(self.height_px / (2 * self.f_px)))


@dataclass(frozen=True)
class MultirotorParams:
    """The quadrotor of Table I (DJI F450 frame), SI units.

    Attributes:
        mass_kg: m [kg].
        g_mps2: g [m/s^2] (Table I prints 9.8).
        Jx_kgm2, Jy_kgm2, Jz_kgm2: principal moments of inertia [kg m^2].
        arm_length_m: centre-to-rotor distance [m] (not printed; 0.225 m is the F450's half
            diagonal of 450 mm).
        yaw_moment_coeff_m: rotor drag-torque to thrust ratio k_m [m] (not printed; typical
            value for 10 inch propellers).
        max_rotor_thrust_N: thrust limit per rotor [N] (not printed; thrust-to-weight ~2.2).

    J_y: Table I prints J_y = 0.00150 kg m^2, ten times smaller than J_x = 0.0150. A
    symmetric X-frame quadrotor has J_x ~ J_y, and with J_z = 0.0300 the printed value violates
    the triangle inequality of a rigid body's principal moments (J_x + J_y >= J_z:
    0.0150 + 0.0015 = 0.0165 < 0.0300), which no physical body can have. We take it as a
    misplaced decimal and use J_y = 0.0150 kg m^2; the printed value is kept as
    :data:`TABLE_I_PRINTED_JY`.
    """

    mass_kg: float = 1.5
    g_mps2: float = 9.8
    Jx_kgm2: float = 0.0150
    Jy_kgm2: float = 0.0150
    Jz_kgm2: float = 0.0300
    arm_length_m: float = 0.225
    yaw_moment_coeff_m: float = 0.016
    max_rotor_thrust_N: float = 8.0
    camera: CameraParams = field(default_factory=CameraParams)

    @property
    def inertia_kgm2(self) -> tuple[float, float, float]:
        """(J_x, J_y, J_z) [kg m^2]."""
        return (self.Jx_kgm2, self.Jy_kgm2, self.Jz_kgm2)

    @property
    def hover_thrust_N(self) -> float:
        """Collective thrust that balances gravity, m g [N]."""
        return self.mass_kg * self.g_mps2

    def with_(self, **changes) -> "MultirotorParams":
        """A copy with some fields changed (e.g. a perturbed mass for the data set P)."""
        return replace(self, **changes)


@dataclass(frozen=True)
class LoopRates:
    """Loop rates of Section VI-A [Hz]."""

    outer_hz: float = 50.0       #: Pixhawk outer (position) loop
    inner_hz: float = 250.0      #: Pixhawk inner (attitude) loop
    nmpc_publish_hz: float = 1000.0  #: NMPC publishing frequency
    #: our MuJoCo physics step (not from the paper; >= 500 Hz). 500 Hz: a 20 s closed-loop
    #: lemniscate differs from 1 kHz by < 1 mm (pinnvs.sim.plant, tests/test_sim.py)
    physics_hz: float = 500.0


@dataclass(frozen=True)
class NMPCSettings:
    """The monotonically weighted NMPC of Section IV / VI-A."""

    horizon_s: float = 1.0       #: prediction horizon [s]
    n_points: int = 4            #: points of interest (the marker's corners)
    weight_exponent_m: int = 3   #: m in Eq. 20
    n_inputs: int = 6

    @property
    def n_states(self) -> int:
        """4n + 8 (Eq. 14): 24 for n = 4, matching Q in R^{24x24}."""
        return 4 * self.n_points + 8


@dataclass(frozen=True)
class ExperimentSettings:
    """The tracking task of Section VI-B and the data set sizes of Sections V-A and VI."""

    altitude_m: float = 4.0          #: tracking altitude above the AGV
    lemniscate_radius_m: float = 1.0
    agv_speed_mps: float = 0.5
    n_physics_train: int = 2000      #: N_p used in Section VI-B
    n_real_train: int = 2000         #: N_r used in Section VI-B
    n_physics_collected: int = 3000  #: size of P gathered (Section V-A)
    n_real_collected: int = 6000     #: size of D gathered (Section V-A): 3000 Gazebo + 3000 real


TABLE_I = MultirotorParams()
CAMERA = TABLE_I.camera
LOOP_RATES = LoopRates()
NMPC = NMPCSettings()
EXPERIMENT = ExperimentSettings()
