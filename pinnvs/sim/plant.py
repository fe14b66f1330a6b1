"""The MuJoCo plant: rigid-body physics of the quadrotor, the AGV, and the effect hooks (READY).

:class:`Plant` is the only place where the simulator's truth lives. A command
``(thrust_N, moments_body_Nm)`` is held for a whole number of physics steps (``physics_hz``,
500 Hz by default, :data:`pinnvs.params.LOOP_RATES`); the hold is cut into *effect holds* of
``effect_hold_s`` (the 250 Hz inner-loop period, 4 ms). For each effect hold:

1. ``mix`` (:mod:`pinnvs.sim.mixer`) -> commanded rotor thrusts (4,) [N];
2. the sum of each effect's :meth:`~pinnvs.effects.base.Effect.wrench` (force in the world
   frame at the centre of mass, torque in the body frame) on the truth at the start of the
   hold -> ``data.xfrc_applied``, held (zero-order hold) for the effect hold;
3. every physics step of the hold: each effect's :meth:`~pinnvs.effects.base.Effect.actuate`
   in order (motor lag, thrust scale, asymmetry ...), each given *its own* previous output
   (an effect's state, e.g. the lagged thrust), so actuator dynamics stay exactly
   discretised at the physics step; then each rotor clipped to ``[0, max_rotor_thrust_N]``
   -> MuJoCo's four rotor actuators (thrust along the hub's +z and reaction torque
   ``+/- k_m f``) and ``mj_step``.

When no effect overrides ``actuate`` the rotor thrusts are constant over the hold and MuJoCo
gets all its steps at once (``mj_step(..., nstep=n)``): same physics, no per-step Python.
The AGV (a mocap body) is moved along its trajectory every ``agv_update_s`` while the vehicle
is high, every hold near the ground (contacts), and before every rendered frame.

Physics at 500 Hz against 1 kHz (semi-implicit Euler, our rate-loop crossover ~30 rad/s):
the closed-loop lemniscate differs by millimetres (chapter 4 and ``tests/test_sim.py``
measure it).

:meth:`Plant.measure` returns what a real vehicle's estimator and LiDAR give (state and range,
optionally with estimator noise, :class:`EstimatorNoise`, white or wandering), :meth:`Plant.truth`
the truth that effects see; a controller must only ever get the former. The AGV's own odometry
errors (:class:`TargetOdometryNoise`) are applied by :func:`pinnvs.sim.runner.fly` to the logged
target columns, which no controller reads.
"""
from __future__ import annotations

import math
import numbers
import os
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco  # noqa: E402

from ..camera import marker_corners_world  # noqa: E402
from ..effects.base import CameraTruth, Effect, TruthState  # noqa: E402
from ..frames import R_BODY_CAM_NOMINAL, euler_to_quat, rotmat_to_quat  # noqa: E402
from ..params import LOOP_RATES, TABLE_I, MultirotorParams  # noqa: E402
from .mixer import allocation_matrix, mix  # noqa: E402
from .scene import GEOMETRY, SceneGeometry, build_model, marker_corners_marker_m  # noqa: E402
from .trajectories import Trajectory  # noqa: E402

__all__ = ["Measurement", "EstimatorNoise", "TargetOdometryNoise", "gauss_markov_step",
           "target_odometry_rng", "Plant"]

#: MuJoCo camera axes in our camera frame: x_mj = x_c, y_mj = -y_c, z_mj = -z_c.
_R_CAM_MJCAM = np.diag([1.0, -1.0, -1.0])


@dataclass
class Measurement:
    """What a real vehicle measures (its state estimate and its range sensor), SI units.

    Attributes:
        t: time [s].
        p_world: position [m], world ENU, (3,).
        v_world: velocity [m/s], world ENU, (3,).
        q_wb: body-to-world unit quaternion, scalar first, (4,).
        w_body: body angular rate [rad/s], FLU, (3,).
        range_m: range along the sensor axis (body -z) [m]; NaN when nothing is within 40 m.
    """

    t: float
    p_world: np.ndarray
    v_world: np.ndarray
    q_wb: np.ndarray
    w_body: np.ndarray
    range_m: float


def gauss_markov_step(e_prev: np.ndarray | None, n: np.ndarray, sigma, dt_s, tau_s: float
                      ) -> np.ndarray:
    """One step of a first-order Gauss-Markov process, discretised exactly.

    ``e_{k+1} = phi e_k + sqrt(1 - phi^2) sigma n_k`` with ``phi = exp(-dt / tau)``: the
    Ornstein-Uhlenbeck process ``de = -e / tau dt + sigma sqrt(2 / tau) dW`` sampled at
    intervals ``dt``, whatever they are; its stationary standard deviation is ``sigma`` and its
    autocorrelation at lag ``dt`` is ``phi``. ``e_prev = None`` starts it from the stationary
    distribution (``e_0 = sigma n_0``). Not from the paper: our model of wandering sensor errors.

    Args:
        e_prev: the previous error (any shape), or ``None`` for the first sample.
        n: standard normal draws, the shape of the error.
        sigma: stationary standard deviation(s), broadcast against ``n`` (units of the error).
        dt_s: time since the previous sample [s] (>= 0; a scalar or broadcast against ``n``).
        tau_s: correlation time [s] (> 0).
    Returns:
        the new error, ``n``'s shape.
    """
    if e_prev is None:
        return sigma * n
    phi = np.exp(-np.asarray(dt_s, dtype=float) / tau_s)
    return phi * e_prev + np.sqrt(1.0 - phi * phi) * sigma * n


def _check_noise_fields(obj) -> None:
    """Every field of a noise dataclass a finite real >= 0 (ValueError naming the field)."""
    for k, v in obj.__dict__.items():
        if not (isinstance(v, numbers.Real) and not isinstance(v, bool) and v >= 0.0
                and math.isfinite(v)):
            raise ValueError(f"{type(obj).__name__}.{k} must be a finite value >= 0, got {v!r}")


@dataclass(frozen=True)
class EstimatorNoise:
    """Optional Gaussian errors on what :meth:`Plant.measure` returns (default: off).

    Drawn from the plant's own generator (seeded: the same seed gives the same noise; a stream
    of its own, so switching it on leaves the effects' draws as they were). Magnitudes of
    :meth:`typical` are those of a PX4 EKF2 fusing an optical-flow / RTK-class position source
    and a MEMS IMU on a 1.5 kg frame: they are assumptions of ours, not from the paper (which
    does not describe its estimator).

    ``correlation_s = 0`` (default): independent (white) draws per measurement. ``correlation_s
    = tau > 0``: the position, velocity and attitude errors are first-order Gauss-Markov
    processes (:func:`gauss_markov_step`) with correlation time ``tau`` and stationary standard
    deviations ``sigma_p_m``, ``sigma_v_mps``, ``sigma_att_rad``, advanced at the plant time
    between :meth:`Plant.measure` calls (the first call after a reset starts from the
    stationary distribution). That is what an EKF's *output* error looks like: the filter
    propagates its state by integrating the IMU and corrects it only at the aiding source's
    rate, through a gain, so its error wanders slowly instead of jumping at every sample. Body
    rates (``sigma_w_radps``) stay white either way: they are the (bias-corrected) gyro itself,
    whose noise is white; the range stays white (the rangefinder's own reading). Our
    simplifications: each axis and each of p, v, attitude is an independent process (a real
    filter's position error is partly the integral of its velocity error), all with one ``tau``.

    Attributes:
        sigma_p_m: position [m] per axis.
        sigma_v_mps: velocity [m/s] per axis.
        sigma_att_rad: attitude [rad], a rotation about each body axis.
        sigma_w_radps: body rate [rad/s] per axis (also on the 250 Hz inner loop's rates), white.
        sigma_range_m: range [m], white.
        correlation_s: correlation time of the position, velocity and attitude errors [s];
            0 = white.
    """

    sigma_p_m: float = 0.0
    sigma_v_mps: float = 0.0
    sigma_att_rad: float = 0.0
    sigma_w_radps: float = 0.0
    sigma_range_m: float = 0.0
    correlation_s: float = 0.0

    def __post_init__(self) -> None:
        _check_noise_fields(self)

    @classmethod
    def typical(cls) -> "EstimatorNoise":
        """2 cm, 2 cm/s, 0.3 deg, 0.005 rad/s, 2 cm (LiDAR-Lite class range), white."""
        return cls(sigma_p_m=0.02, sigma_v_mps=0.02, sigma_att_rad=0.005,
                   sigma_w_radps=0.005, sigma_range_m=0.02)

    @classmethod
    def ekf_like(cls) -> "EstimatorNoise":
        """:meth:`typical`'s magnitudes with position, velocity and attitude errors wandering
        with a correlation time of 0.5 s (our assumption: an EKF aided at 5-10 Hz with a
        filter time constant of a few updates; not from the paper)."""
        return replace(cls.typical(), correlation_s=0.5)

    @property
    def active(self) -> bool:
        """Whether any error is switched on (a correlation time alone adds none)."""
        return (self.sigma_p_m > 0.0 or self.sigma_v_mps > 0.0 or self.sigma_att_rad > 0.0
                or self.sigma_w_radps > 0.0 or self.sigma_range_m > 0.0)


#: the AGV odometry's generator stream: ``np.random.default_rng([seed, this])`` ("AGVO")
_TARGET_STREAM = 0x4147564F


def target_odometry_rng(seed: int) -> np.random.Generator:
    """The generator of the AGV odometry's errors for a flight seeded ``seed``: a stream of its
    own (like the estimator's), so switching :class:`TargetOdometryNoise` on changes nothing
    else in the flight."""
    return np.random.default_rng([int(seed), _TARGET_STREAM])


@dataclass(frozen=True)
class TargetOdometryNoise:
    """Optional Gaussian errors on the AGV's reported odometry (the log's ``tx ty tz tvx tvy``).

    Models what the ground vehicle reports over its radio: its marker-centre position [m] and
    velocity [m/s] from its own estimator, wheel odometry fused with an IMU (and whatever
    absolute fix it has), which drifts slowly rather than jittering. Magnitudes and correlation
    time are for the user to choose; the paper gives no numbers for its AGV's odometry (these
    are assumptions of ours). Applied by :func:`pinnvs.sim.runner.fly` to the logged target
    columns only: no controller reads them (the PID tracks the marker in the image), so
    switching it on leaves every other column of the log bit-identical.

    ``correlation_s = 0``: independent (white) errors per log row. ``correlation_s = tau > 0``:
    each axis a first-order Gauss-Markov process (:func:`gauss_markov_step`) advanced at the
    time between log rows, started from the stationary distribution; the stationary standard
    deviation is ``sigma_p_m`` / ``sigma_v_mps`` either way.

    Attributes:
        sigma_p_m: marker-centre position [m] per axis (x, y, z; world ENU).
        sigma_v_mps: velocity [m/s] per axis (x, y; world ENU).
        correlation_s: correlation time [s]; 0 = white.
    """

    sigma_p_m: float = 0.0
    sigma_v_mps: float = 0.0
    correlation_s: float = 0.0

    def __post_init__(self) -> None:
        _check_noise_fields(self)

    @property
    def active(self) -> bool:
        """Whether any error is switched on."""
        return self.sigma_p_m > 0.0 or self.sigma_v_mps > 0.0

    def errors(self, t_s, rng: np.random.Generator) -> np.ndarray:
        """The errors at the log times ``t_s`` [s] (n,), increasing: (n, 5) array, columns
        ``tx ty tz`` [m] and ``tvx tvy`` [m/s]. Row ``k`` uses the draws ``5k .. 5k + 4`` of
        ``rng`` (a shorter log gets the first rows of a longer one's errors)."""
        t = np.asarray(t_s, dtype=float).ravel()
        if t.size > 1 and not np.all(np.diff(t) >= 0.0):
            raise ValueError("TargetOdometryNoise.errors: log times t [s] must be increasing")
        n = rng.standard_normal((t.size, 5))
        sigma = np.array([self.sigma_p_m] * 3 + [self.sigma_v_mps] * 2)
        if self.correlation_s <= 0.0 or t.size == 0:
            return sigma * n
        tau, dt = self.correlation_s, np.diff(t)
        e = np.empty_like(n)
        e[0] = gauss_markov_step(None, n[0], sigma, 0.0, tau)
        for k in range(1, t.size):   # ~10 us a row (a 20 s log at 50 Hz: 1000 rows)
            e[k] = gauss_markov_step(e[k - 1], n[k], sigma, dt[k - 1], tau)
        return e


def _overrides(effect: Effect, hook: str) -> bool:
    return getattr(type(effect), hook) is not getattr(Effect, hook)


class Plant:
    """The MuJoCo quadrotor (+ ground vehicle with its ArUco marker when a path is given).

    Args:
        params: the vehicle's *true* nominal parameters (Table I by default).
        effects: :class:`~pinnvs.effects.base.Effect` objects injected into the physics and
            the camera, in order.
        seed: seeds the generator handed to the effects.
        physics_hz: physics rate [Hz] (>= 500).
        agv_trajectory: the AGV's path (:mod:`pinnvs.sim.trajectories`); ``None`` parks the
            AGV at the origin.
        geometry: sizes of camera mount, legs, AGV (:class:`~pinnvs.sim.scene.SceneGeometry`).
        estimator_noise: errors on :meth:`measure` (:class:`EstimatorNoise`; default none).
        effect_hold_s: how long an effect's wrench is held [s] (a whole number of physics
            steps; default the 250 Hz inner-loop period).
    """

    def __init__(self, params: MultirotorParams = TABLE_I, effects: Sequence[Effect] = (),
                 seed: int = 0, physics_hz: float = LOOP_RATES.physics_hz,
                 agv_trajectory: Trajectory | None = None,
                 geometry: SceneGeometry = GEOMETRY,
                 estimator_noise: EstimatorNoise | None = None,
                 effect_hold_s: float = 1.0 / LOOP_RATES.inner_hz):
        if not physics_hz >= 500.0:
            raise ValueError(f"physics_hz must be >= 500 Hz, got {physics_hz!r}")
        for e in effects:
            if not isinstance(e, Effect):
                raise TypeError(f"effects must be pinnvs.effects Effect objects, got "
                                f"{type(e).__name__} ({e!r})")
        self.params = params
        self.geometry = geometry
        self.physics_hz = float(physics_hz)
        self.dt = 1.0 / self.physics_hz
        hold = effect_hold_s * self.physics_hz
        self.hold_steps = int(round(hold))
        if self.hold_steps < 1 or abs(hold - self.hold_steps) > 1e-6 * hold:
            raise ValueError(f"effect_hold_s = {effect_hold_s!r} s must be a whole number of "
                             f"physics steps of {self.dt:g} s")
        self.estimator_noise = estimator_noise or EstimatorNoise()
        self._noise_checked, self._noise_on = None, False
        if not isinstance(self.estimator_noise, EstimatorNoise):
            raise TypeError("estimator_noise must be an EstimatorNoise")
        self.effects = list(effects)
        self.seed = seed
        self.agv_trajectory = agv_trajectory
        self.model = build_model(params, self.physics_hz, geometry)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._quad = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "quad")
        self._down = np.array([0.0, 0.0, -1.0])
        self._ray_geom = np.zeros(1, dtype=np.int32)
        self._agv_mocap = int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "agv")])
        self._cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "down")
        self._range_adr = int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "range")])
        self._cam_pos0 = m.cam_pos[self._cam].copy()
        self._cam_quat0 = m.cam_quat[self._cam].copy()
        self._cam_fovy0 = float(m.cam_fovy[self._cam])
        self._wrench_fx = [e for e in self.effects if _overrides(e, "wrench")]
        self._actuate_fx = [e for e in self.effects if _overrides(e, "actuate")]
        self._no_fx = not self._wrench_fx and not self._actuate_fx   # step_n's fast path
        self._fmax = float(params.max_rotor_thrust_N)
        self._renderer = None
        self._A_inv_flat = tuple(np.linalg.inv(allocation_matrix(params)).ravel().tolist())
        self._agv_cache: tuple[float, tuple] | None = None   # (t, trajectory.state(t))
        #: how often the AGV (a mocap body) is moved along its path while the vehicle is high
        #: (it is moved every step when contacts are on, and before every rendered frame) [s]
        self.agv_update_s = 0.02
        self._agv_t = -math.inf
        #: above this height of the feet [m] the collision pipeline is skipped
        self.contact_margin_m = 0.5
        self._contact_ceiling_m = geometry.agv_top_m + self.contact_margin_m
        self._no_contact = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        self._contacts_off = False
        self._no_sensor = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        self._range_stale = False          # step_n(..., sense=False) was the last step
        self._opt = m.opt                  # views, bound once (attribute look-ups add up)
        self._ctrl, self._qpos = self.data.ctrl, self.data.qpos
        self.marker_corners_m = marker_corners_marker_m(params.camera.marker_size_m)
        self.reset()

    # -- setup -----------------------------------------------------------------------------
    def reset(self, p_world=(0.0, 0.0, 4.0), yaw_rad: float = 0.0, v_world=(0.0, 0.0, 0.0),
              euler_rad=None, w_body_radps=(0.0, 0.0, 0.0)) -> None:
        """Start a flight: pose, velocity, body rate (zero by default), rotors at hover thrust,
        t = 0. ``euler_rad`` (roll, pitch, yaw, Z-Y-X) [rad], when given, replaces ``yaw_rad``;
        ``w_body_radps`` is the body rate (FLU) [rad/s]."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self._agv_cache = None
        self.rng = np.random.default_rng(self.seed)
        # the estimator's noise has its own stream: switching it on leaves the effects' draws
        self._est_rng = np.random.default_rng([int(self.seed), 0x45535449])
        # correlated estimator errors (EstimatorNoise.correlation_s > 0): position, velocity,
        # attitude-rotation errors (3,) each and the plant time of the last measure(); None:
        # the next measure() draws them from the stationary distribution
        self._est_err: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._est_err_t = 0.0
        d.qpos[0:3] = p_world
        if euler_rad is None:
            d.qpos[3:7] = [math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]
        else:
            d.qpos[3:7] = euler_to_quat(*(float(a) for a in euler_rad))
        d.qvel[0:3] = v_world
        d.qvel[3:6] = w_body_radps
        self.rotor_thrust_N = mix(self.params.hover_thrust_N, np.zeros(3), self.params)
        self.thrust_cmd_N = self.params.hover_thrust_N
        # each actuator effect's own previous output (its state), hover thrust at the start
        self._act_prev = [np.array(self.rotor_thrust_N, dtype=float) for _ in self._actuate_fx]
        for e in self.effects:
            e.reset(self.rng)
        # the true camera: nominal, then each effect's view of it
        cam = CameraTruth(f_px=self.params.camera.f_px, R_body_cam=R_BODY_CAM_NOMINAL.copy(),
                          t_body_cam_m=np.array(self.geometry.t_body_cam_m, dtype=float))
        for e in self.effects:
            cam = e.camera(cam)
        self.camera_truth = cam
        R_body_mjcam = np.asarray(cam.R_body_cam) @ _R_CAM_MJCAM
        m.cam_quat[self._cam] = rotmat_to_quat(R_body_mjcam)
        m.cam_pos[self._cam] = cam.t_body_cam_m
        h = self.params.camera.height_px
        m.cam_fovy[self._cam] = math.degrees(2.0 * math.atan(h / (2.0 * cam.f_px)))
        self._move_agv(0.0)
        self._contacts_off = False
        m.opt.disableflags &= ~self._no_contact
        self._update_contacts()
        mujoco.mj_forward(m, d)
        self._range_stale = False

    # -- time --------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulation time [s]."""
        return float(self.data.time)

    def _agv_path_state(self, t: float) -> tuple[float, float, float, float, float]:
        """``agv_trajectory.state(t)``, remembered for the last ``t`` (the AGV is asked for
        its state up to three times per outer tick at the same time)."""
        c = self._agv_cache
        if c is not None and c[0] == t:
            return c[1]
        st = self.agv_trajectory.state(t)
        self._agv_cache = (t, st)
        return st

    def _move_agv(self, t: float) -> None:
        if self.agv_trajectory is None:
            return
        x, y, _, _, yaw = self._agv_path_state(t)
        self.data.mocap_pos[self._agv_mocap] = (x, y, 0.0)
        self.data.mocap_quat[self._agv_mocap] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        self._agv_t = t

    def _update_contacts(self) -> None:
        """Collisions only matter near the ground or the AGV: skip the collision pipeline
        while the feet are more than ``contact_margin_m`` above the AGV's top (same physics,
        less work: nothing can touch up there). Checked before every effect hold (4 ms): the
        airframe reaches at most ``contact_margin_m + leg_drop_m`` from its centre of mass
        (checked by ``tests/test_sim.py``), so nothing can touch before the next check unless
        the vehicle falls 0.5 m in 4 ms (125 m/s)."""
        high = self._qpos.item(2) - self.geometry.leg_drop_m > self._contact_ceiling_m
        if high != self._contacts_off:
            self._contacts_off = high
            if high:
                self.model.opt.disableflags |= self._no_contact
            else:
                self.model.opt.disableflags &= ~self._no_contact

    def step(self, thrust_N: float, moments_body_Nm, duration_s: float) -> None:
        """Hold a command for ``duration_s`` [s] (a whole number of physics steps).

        Args:
            thrust_N: commanded collective thrust along body +z [N].
            moments_body_Nm: commanded body moments (3,) [N m], FLU.
            duration_s: how long to hold it [s].
        """
        n = int(round(duration_s * self.physics_hz))
        if n < 1 or abs(n - duration_s * self.physics_hz) > 1e-6 * max(1, n):
            raise ValueError(f"duration_s = {duration_s!r} s must be a positive whole number of "
                             f"physics steps of {self.dt:g} s")
        mx, my, mz = (float(v) for v in moments_body_Nm)
        self.step_n(float(thrust_N), mx, my, mz, n)

    def step_n(self, thrust_N: float, mx: float, my: float, mz: float, n: int,
               sense: bool = True) -> None:
        """:meth:`step` for ``n`` physics steps, floats in (the closed loop's fast path).

        ``sense=False`` skips the range sensor on every step of this call (it is a ray cast,
        about half of a physics step's cost): for a caller that calls :meth:`measure` only
        after a later ``step_n(..., sense=True)`` (the runner's inner ticks but the last of each
        outer tick). With ``sense=True`` the sensor is evaluated on the last step only, which is
        the only one :meth:`measure` reads (same value: the sensor is stateless).
        """
        # one check for the common case (a NaN or inf in any makes the sum non-finite), the
        # four only when it fails (a sum of huge finite values can overflow)
        if not math.isfinite(thrust_N + mx + my + mz) and not (
                math.isfinite(thrust_N) and math.isfinite(mx) and math.isfinite(my)
                and math.isfinite(mz)):
            raise ValueError(f"non-finite command: thrust {thrust_N!r} N, moments "
                             f"({mx!r}, {my!r}, {mz!r}) N m")
        self.thrust_cmd_N = thrust_N
        # mix: f = A^-1 [T, M_x, M_y, M_z] (A^-1's 16 entries, row by row)
        a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23, a30, a31, a32, a33 = \
            self._A_inv_flat
        f0 = a00 * thrust_N + a01 * mx + a02 * my + a03 * mz
        f1 = a10 * thrust_N + a11 * mx + a12 * my + a13 * mz
        f2 = a20 * thrust_N + a21 * mx + a22 * my + a23 * mz
        f3 = a30 * thrust_N + a31 * mx + a32 * my + a33 * mz
        d = self.data
        self._range_stale = not sense
        if self._no_fx:
            fmax = self._fmax   # each rotor clipped to [0, max_rotor_thrust_N]
            f = [0.0 if f0 < 0.0 else (fmax if f0 > fmax else f0),
                 0.0 if f1 < 0.0 else (fmax if f1 > fmax else f1),
                 0.0 if f2 < 0.0 else (fmax if f2 > fmax else f2),
                 0.0 if f3 < 0.0 else (fmax if f3 > fmax else f3)]
            self._ctrl[:] = f
            self.rotor_thrust_N = f
            if (n <= self.hold_steps and self._contacts_off
                    and self._qpos.item(2) - self.geometry.leg_drop_m
                    > self._contact_ceiling_m and (self.agv_trajectory is None or d.time
                                                   - self._agv_t < self.agv_update_s - 1e-9)):
                # high, AGV not due: _before_hold has nothing to do, one chunk (the loop
                # below and _mj_steps, inlined)
                m, opt, no_sensor = self.model, self._opt, self._no_sensor
                if sense:
                    if n > 1:
                        opt.disableflags |= no_sensor
                        mujoco.mj_step(m, d, nstep=n - 1)
                        opt.disableflags &= ~no_sensor
                    mujoco.mj_step(m, d)
                else:
                    opt.disableflags |= no_sensor
                    mujoco.mj_step(m, d, nstep=n)
                    opt.disableflags &= ~no_sensor
                return
            while n > 0:   # effect holds: contacts on/off and the AGV checked before each
                self._before_hold()
                k = min(n, self.hold_steps)
                n -= k
                self._mj_steps(k, sense and n == 0)
            return
        m = self.model
        f_cmd = np.array([f0, f1, f2, f3])
        xfrc = d.xfrc_applied[self._quad]
        while n > 0:
            self._before_hold()
            k = min(n, self.hold_steps)
            n -= k
            s = self.truth()
            if self._wrench_fx:
                force_w = np.zeros(3)
                torque_b = np.zeros(3)
                for e in self._wrench_fx:
                    fw, tb = e.wrench(s, self.rng)
                    force_w += fw
                    torque_b += tb
                xfrc[0:3] = force_w
                xfrc[3:6] = s.R_world_body @ torque_b
            if self._actuate_fx:
                prev = self._act_prev
                opt = self._opt
                for i_step in range(k):
                    f = f_cmd
                    for i, e in enumerate(self._actuate_fx):
                        f = np.asarray(e.actuate(f, prev[i], self.dt, s), dtype=float)
                        prev[i] = f
                    f = np.clip(f, 0.0, self._fmax)
                    d.ctrl[:] = f
                    if sense and n == 0 and i_step == k - 1:
                        mujoco.mj_step(m, d)         # the last step: the range sensor on
                    else:
                        opt.disableflags |= self._no_sensor
                        mujoco.mj_step(m, d)
                        opt.disableflags &= ~self._no_sensor
                self.rotor_thrust_N = f
            else:
                f = np.clip(f_cmd, 0.0, self._fmax)
                d.ctrl[:] = f
                self.rotor_thrust_N = f
                self._mj_steps(k, sense and n == 0)
        xfrc[:] = 0.0

    def _mj_steps(self, k: int, sense: bool) -> None:
        """``k`` physics steps (``mj_step``); the range sensor evaluated on the last one if
        ``sense``, else on none (its ray cast is about half of a step's cost)."""
        m, d, opt = self.model, self.data, self._opt
        if sense:
            if k > 1:
                opt.disableflags |= self._no_sensor
                mujoco.mj_step(m, d, nstep=k - 1)
                opt.disableflags &= ~self._no_sensor
            mujoco.mj_step(m, d)
        else:
            opt.disableflags |= self._no_sensor
            mujoco.mj_step(m, d, nstep=k)
            opt.disableflags &= ~self._no_sensor

    def _before_hold(self) -> None:
        """Contacts on/off by height; the AGV moved when due."""
        self._update_contacts()
        if self.agv_trajectory is not None and (
                not self._contacts_off or self.data.time - self._agv_t
                >= self.agv_update_s - 1e-9):
            self._move_agv(float(self.data.time))

    # -- what is known -----------------------------------------------------------------------
    def _R_world_body(self) -> np.ndarray:
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, self.data.qpos[3:7])
        return R.reshape(3, 3)

    #: Below this height of the centre of mass [m] the height over the surface beneath is ray
    #: cast (ground or the AGV's deck); above it, it is the height over the ground plane
    #: (ground effect there is < 0.03 % for 10-inch rotors, and nothing else reads it).
    SURFACE_RAY_BELOW_M = 2.0

    def height_over_surface_m(self) -> float:
        """Height of the centre of mass over the surface straight beneath it [m] (truth).

        A ray cast along world -z from the centre of mass, ignoring the vehicle's own geoms,
        so that ground effect over the AGV's deck sees the deck, not the floor."""
        d = self.data
        z = float(d.qpos[2])
        if z >= self.SURFACE_RAY_BELOW_M:
            return z
        dist = mujoco.mj_ray(self.model, d, d.qpos[0:3], self._down, None, 1, self._quad,
                             self._ray_geom)
        return float(dist) if 0.0 <= dist < z + 1e-9 else z

    def truth(self) -> TruthState:
        """The simulator's truth now (for effects and for logs of the target; never a controller)."""
        d = self.data
        return TruthState(t=float(d.time), p_world=d.qpos[0:3].copy(), v_world=d.qvel[0:3].copy(),
                          R_world_body=self._R_world_body(), w_body=d.qvel[3:6].copy(),
                          rotor_thrust_N=np.array(self.rotor_thrust_N, dtype=float),
                          thrust_cmd_N=self.thrust_cmd_N,
                          height_agl_m=self.height_over_surface_m(), dt=self.dt)

    def attitude_rates(self) -> tuple[list[float], list[float]]:
        """``(q_wb [qw, qx, qy, qz], w_body [rad/s])`` as floats for the 250 Hz inner loop: the
        estimator of :meth:`measure` (the rigid body's state, plus rate noise if set)."""
        d = self.data
        q, w = d.qpos[3:7].tolist(), d.qvel[3:6].tolist()
        en = self.estimator_noise
        if en.sigma_w_radps > 0.0:
            w = (np.asarray(w) + self._est_rng.normal(0.0, en.sigma_w_radps, 3)).tolist()
        return q, w

    def _correlated_errors(self, en: EstimatorNoise, t: float, p: np.ndarray, v: np.ndarray,
                           w: np.ndarray) -> np.ndarray | None:
        """:meth:`measure`'s errors when ``en.correlation_s > 0``: position and velocity
        Gauss-Markov errors added to ``p``, ``v`` and white rate noise to ``w`` (in place);
        returns the attitude's Gauss-Markov rotation error (3,) [rad] (``None`` if
        ``sigma_att_rad`` is 0). Advanced over the plant time since the last call; draws in
        the white branch's order (p, v, w, attitude)."""
        g, tau = self._est_rng, en.correlation_s
        prev = self._est_err
        if prev is None:
            e_p0 = e_v0 = e_a0 = None
            dt = 0.0
        else:
            (e_p0, e_v0, e_a0), dt = prev, max(0.0, t - self._est_err_t)
        e_p = gauss_markov_step(e_p0, g.standard_normal(3), en.sigma_p_m, dt, tau)
        e_v = gauss_markov_step(e_v0, g.standard_normal(3), en.sigma_v_mps, dt, tau)
        w += g.normal(0.0, en.sigma_w_radps, 3)
        if en.sigma_att_rad > 0.0:
            e_a = gauss_markov_step(e_a0, g.standard_normal(3), en.sigma_att_rad, dt, tau)
        else:
            e_a = np.zeros(3)
        self._est_err, self._est_err_t = (e_p, e_v, e_a), t
        p += e_p
        v += e_v
        return e_a if en.sigma_att_rad > 0.0 else None

    def measure(self) -> Measurement:
        """State estimate and range: the rigid body's state (plus :attr:`estimator_noise`, off
        by default: white, or wandering position / velocity / attitude errors with
        ``correlation_s > 0``); the range is MuJoCo's rangefinder, evaluated at the start of
        the last physics step."""
        if self._range_stale:
            raise RuntimeError("Plant.measure() after step_n(..., sense=False): the range "
                               "sensor was not evaluated; step with sense=True before measuring")
        d = self.data
        qpos, qvel = d.qpos[0:7].copy(), d.qvel[0:6].copy()   # views of private copies
        p, q, v, w = qpos[0:3], qpos[3:7], qvel[0:3], qvel[3:6]
        r = float(d.sensordata[self._range_adr])
        r = r if r >= 0 else math.nan
        en = self.estimator_noise
        if en is not self._noise_checked:   # EstimatorNoise is frozen: check it once
            self._noise_checked, self._noise_on = en, en.active
            self._est_err = None            # (a new noise model starts its errors afresh)
        if self._noise_on:
            g = self._est_rng
            if en.correlation_s > 0.0:
                delta = self._correlated_errors(en, float(d.time), p, v, w)
            else:   # white: the draws as they always were (same calls, same order)
                p += g.normal(0.0, en.sigma_p_m, 3)
                v += g.normal(0.0, en.sigma_v_mps, 3)
                w += g.normal(0.0, en.sigma_w_radps, 3)
                delta = (g.normal(0.0, en.sigma_att_rad, 3) if en.sigma_att_rad > 0.0
                         else None)
            if delta is not None:   # q <- q (x) exp(delta / 2), delta a body rotation
                dq = np.empty(4)
                ang = float(np.linalg.norm(delta))
                if ang > 0.0:
                    mujoco.mju_axisAngle2Quat(dq, delta / ang, ang)
                    qn = np.empty(4)
                    mujoco.mju_mulQuat(qn, q, dq)
                    q = qn
            if math.isfinite(r):
                r += float(g.normal(0.0, en.sigma_range_m))
        q /= math.sqrt(q.dot(q))   # = np.linalg.norm(q), bit for bit, without its overhead
        if q[0] < 0:
            q = -q
        return Measurement(t=float(d.time), p_world=p, v_world=v, q_wb=q, w_body=w, range_m=r)

    # -- the target and the camera (the vision module uses these) -------------------------
    def agv_state(self) -> tuple[np.ndarray, np.ndarray, float]:
        """AGV marker centre (3,) [m], velocity (2,) [m/s], heading [rad] at the current time."""
        top = self.geometry.agv_top_m
        if self.agv_trajectory is None:
            return np.array([0.0, 0.0, top]), np.zeros(2), 0.0
        x, y, vx, vy, yaw = self._agv_path_state(self.t)
        return np.array([x, y, top]), np.array([vx, vy]), yaw

    def marker_corners_world(self) -> np.ndarray:
        """The marker's four corners in the world [m], (4, 3), ArUco order, now."""
        c, _, yaw = self.agv_state()
        return marker_corners_world(c, yaw, self.params.camera.marker_size_m)

    def camera_pose_world(self) -> tuple[np.ndarray, np.ndarray]:
        """True camera pose now: ``(R_world_cam (3, 3), p_world_cam (3,) [m])``."""
        R_wb = self._R_world_body()
        cam = self.camera_truth
        return R_wb @ cam.R_body_cam, self.data.qpos[0:3] + R_wb @ cam.t_body_cam_m

    def render(self) -> np.ndarray:
        """The downward camera's RGB image now, (height, width, 3) uint8 (EGL, offscreen)."""
        if self._renderer is None:
            cam = self.params.camera
            self._renderer = mujoco.Renderer(self.model, cam.height_px, cam.width_px)
            self._scene_option = mujoco.MjvOption()
            self._scene_option.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = False
        self._move_agv(self.t)
        mujoco.mj_forward(self.model, self.data)   # (the range sensor too, as before)
        self._range_stale = False
        self._renderer.update_scene(self.data, camera=self._cam, scene_option=self._scene_option)
        return self._renderer.render()

    def close(self) -> None:
        """Release the renderer's GL context (call before the interpreter exits)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> "Plant":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
