"""The catalog of physical effects: each one named term with its formula, units and parameters.

Every effect here is injected by the simulator through the hooks of
:class:`pinnvs.effects.base.Effect` and, where the physics allows, fitted by
:mod:`pinnvs.diagnose` through :meth:`regressors` (one formula for both sides: the regressor
is the effect's formula with its parameter factored out, evaluated on what a log holds).

Conventions: world ENU, body FLU, SI units; ``R`` is body->world; ``v`` the velocity in the
world frame; ``P_xy = diag(1, 1, 0)``, ``P_z = diag(0, 0, 1)``; ``f_i`` the thrust of rotor
``i`` [N] (PX4 order, see :mod:`pinnvs.sim.mixer`); ``T = sum f_i``; ``m``, ``J`` the
nominal mass and inertia (the fit divides forces and torques by them, so a fitted
coefficient is in the effect's own physical unit).

Families:

* aerodynamics: :class:`LinearDrag`, :class:`QuadraticDrag`, :class:`PolynomialDrag`,
  :class:`Wind`, :class:`GroundEffect`;
* actuators: :class:`MotorLag`, :class:`MotorSpeedLag`, :class:`ThrustScale`, :class:`PropellerAsymmetry`,
  :class:`PropellerElasticity`;
* rigid body: :class:`TorqueBias` (centre-of-mass offset), :class:`VerticalForce`,
  :class:`GaussianDisturbance` (the paper's N(0, 1) disturbance);
* camera: :class:`CameraFocal`, :class:`CameraTilt`, :class:`PrincipalPoint`,
  :class:`PixelNoise`, :class:`PixelLatency`.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..camera import project
from ..frames import rotation_xyz  # noqa: F401 - re-exported (it lived here)
from .base import CameraTruth, Effect, TruthState, register
from .image_motion import feature_accel_derivative
from .signals import Signals, allocation_matrix

__all__ = ["LinearDrag", "QuadraticDrag", "PolynomialDrag", "Wind", "GroundEffect",
           "MotorLag", "MotorSpeedLag", "rotor_speed_lag_step", "rotor_speed_lagged_mean",
           "ThrustScale",
           "PropellerAsymmetry", "PropellerElasticity",
           "TorqueBias", "VerticalForce", "GaussianDisturbance", "CameraFocal", "CameraTilt",
           "PrincipalPoint", "PixelNoise", "PixelLatency", "rotation_xyz",
           "ground_effect_thrust_ratio", "lagged_mean_command"]

_P_XY = np.diag([1.0, 1.0, 0.0])
_P_Z = np.diag([0.0, 0.0, 1.0])


def _unit(unit: str, doc: str = "") -> dict:
    return {"unit": unit, "doc": doc}


def _drag_force_world(R: np.ndarray, v_rel_world: np.ndarray, k_xy: float, k_z: float
                      ) -> np.ndarray:
    """Rotor drag ``-R diag(k_xy, k_xy, k_z) R^T v_rel`` [N], world frame."""
    v_body = R.T @ v_rel_world
    return -R @ (np.array([k_xy, k_xy, k_z]) * v_body)


def _proj_world(sig: Signals, P: np.ndarray, x_world: np.ndarray) -> np.ndarray:
    """``R P R^T x`` for every row (x_world (N, 3) or (3,))."""
    x = np.broadcast_to(x_world, (len(sig), 3))
    return sig.body_to_world(sig.world_to_body(x) @ P.T)


# =========================================================================================
# aerodynamics
# =========================================================================================
@register
@dataclass
class LinearDrag(Effect):
    """Rotor drag, linear in the body-frame velocity (blade flapping and induced drag).

    ``F_world = -R diag(k_xy, k_xy, k_z) R^T v_world`` [N]. The classic first-order rotor
    drag model of quadrotors (Mahony, Kumar & Corke 2012): horizontal body velocity tilts
    the rotor discs back; ``k_xy`` is typically 0.1-0.5 N s/m for a 1.5 kg vehicle.
    Fitted through ``-R P_xy R^T v / m`` and ``-R P_z R^T v / m``.
    """

    k_xy: float = 0.3
    k_z: float = 0.1
    name: ClassVar[str] = "linear_drag"
    nonnegative: ClassVar[tuple[str, ...]] = ("k_xy", "k_z")
    channel: ClassVar[str] = "translational"
    typical: ClassVar[dict[str, float]] = {"k_xy": 0.1, "k_z": 0.1}
    coef_units: ClassVar[dict[str, str]] = {"k_xy": "N s/m", "k_z": "N s/m"}
    excited_by: ClassVar[str] = "any flight with horizontal speed (>= 0.5 m/s for k_xy) or " \
                                "climbs and descents (for k_z)"

    def __post_init__(self) -> None:
        if self.k_xy < 0 or self.k_z < 0:
            raise ValueError(f"linear_drag: k_xy, k_z [N s/m] must be >= 0, got "
                             f"{self.k_xy}, {self.k_z}")

    def wrench(self, s: TruthState, rng: np.random.Generator):
        return _drag_force_world(s.R_world_body, s.v_world, self.k_xy, self.k_z), np.zeros(3)

    @classmethod
    def regressors(cls, sig: Signals):
        return {"k_xy": {"accel_world": -_proj_world(sig, _P_XY, sig.v_world) / sig.mass_kg},
                "k_z": {"accel_world": -_proj_world(sig, _P_Z, sig.v_world) / sig.mass_kg}}

    @classmethod
    def bounds(cls, sig):
        # a drag deceleration above 2 m/s^2 per m/s is a parachute, not a rotor's drag
        return {"k_xy": (0.0, 2.0 * sig.mass_kg), "k_z": (0.0, 2.0 * sig.mass_kg)}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(k_xy=max(coef.get("k_xy", 0.0), 0.0), k_z=max(coef.get("k_z", 0.0), 0.0))


@register
@dataclass
class QuadraticDrag(Effect):
    """Parasitic (airframe) drag, quadratic in the air speed.

    ``F_world = -c |v| v`` [N] with ``c = rho C_d A / 2`` [N s^2/m^2]; for an F450 with
    battery and camera, ``A ~ 0.05 m^2``, ``C_d ~ 1`` gives ``c ~ 0.03``. Fitted through
    ``-|v| v / m``. Told apart from :class:`LinearDrag` only where the speed varies.
    """

    c: float = 0.1
    name: ClassVar[str] = "quadratic_drag"
    nonnegative: ClassVar[tuple[str, ...]] = ("c",)
    typical: ClassVar[dict[str, float]] = {"c": 0.05}
    coef_units: ClassVar[dict[str, str]] = {"c": "N s^2/m^2"}
    excited_by: ClassVar[str] = "a flight whose speed varies over >= 1 m/s (a fast circle " \
                                "or cardioid, or accelerating runs)"

    def __post_init__(self) -> None:
        if self.c < 0:
            raise ValueError(f"quadratic_drag: c [N s^2/m^2] must be >= 0, got {self.c}")

    def wrench(self, s, rng):
        v = np.asarray(s.v_world, float)
        return -self.c * np.linalg.norm(v) * v, np.zeros(3)

    @classmethod
    def regressors(cls, sig):
        v = sig.v_world
        return {"c": {"accel_world": -np.linalg.norm(v, axis=1)[:, None] * v / sig.mass_kg}}

    @classmethod
    def bounds(cls, sig):
        # c / m above 1 / m: a deceleration of g at ~3 m/s, far above any airframe's drag
        return {"c": (0.0, 1.0 * sig.mass_kg)}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(c=max(coef.get("c", 0.0), 0.0))


@register
@dataclass
class PolynomialDrag(Effect):
    """Polynomial aerodynamic drag (the paper's Gazebo ingredient, Section V-A).

    ``F_world = -(c1 + c2 |v| + c3 |v|^2) v`` [N]: isotropic drag of first, second and
    third order in the speed. Fitted through ``-|v|^(n-1) v / m``; its first two terms
    overlap :class:`LinearDrag` and :class:`QuadraticDrag`, so it is not in the default
    diagnosis library.
    """

    c1: float = 0.1
    c2: float = 0.05
    c3: float = 0.01
    name: ClassVar[str] = "polynomial_drag"
    nonnegative: ClassVar[tuple[str, ...]] = ("c1", "c2", "c3")
    typical: ClassVar[dict[str, float]] = {"c1": 0.1, "c2": 0.05, "c3": 0.02}
    coef_units: ClassVar[dict[str, str]] = {"c1": "N s/m", "c2": "N s^2/m^2",
                                            "c3": "N s^3/m^3"}
    excited_by: ClassVar[str] = "a flight whose speed varies over >= 1.5 m/s"

    def wrench(self, s, rng):
        v = np.asarray(s.v_world, float)
        sp = np.linalg.norm(v)
        return -(self.c1 + self.c2 * sp + self.c3 * sp ** 2) * v, np.zeros(3)

    @classmethod
    def regressors(cls, sig):
        v = sig.v_world
        sp = np.linalg.norm(v, axis=1)[:, None]
        return {f"c{n}": {"accel_world": -sp ** (n - 1) * v / sig.mass_kg} for n in (1, 2, 3)}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(**{k: coef.get(k, 0.0) for k in ("c1", "c2", "c3")})


@register
@dataclass
class Wind(Effect):
    """A constant wind, acting through the rotor drag on the air-relative velocity.

    ``F_world = -R D R^T (v - w)`` [N] with ``D = diag(k_xy, k_xy, k_z)`` and the wind
    ``w = (vx, vy, vz)`` [m/s], world ENU. Expanding, ``-R D R^T v`` is
    :class:`LinearDrag` (this effect already contains it: do not add both to one flight)
    and ``+R D R^T w`` is the wind's own signature, an almost constant force along the wind.
    The fit sees that part through ``R P_xy R^T e_x / m`` and ``R P_xy R^T e_y / m`` with
    coefficients ``F_x = k_xy vx``, ``F_y = k_xy vy`` [N]; the wind speed follows when the
    same fit finds the drag ``k_xy``, so wind and drag are told apart by their physics
    (drag grows with the velocity, the wind force does not). Vertical wind is injected but
    not fitted (at hover it is indistinguishable from a vertical force).
    """

    vx: float = 2.0
    vy: float = 0.0
    vz: float = 0.0
    k_xy: float = 0.3
    k_z: float = 0.1
    name: ClassVar[str] = "wind"
    typical: ClassVar[dict[str, float]] = {"Fx_N": 0.2, "Fy_N": 0.2}
    coef_units: ClassVar[dict[str, str]] = {"Fx_N": "N", "Fy_N": "N"}
    excited_by: ClassVar[str] = "any flight (the wind force is there at hover)"
    implies: ClassVar[tuple[str, ...]] = ("linear_drag",)
    undetermined_hint: ClassVar[str] = (
        "the drag inside the wind (and so the wind speed) needs a flight whose ground speed "
        "varies -- drag grows with the air-relative velocity, the wind force does not: the "
        "speed sweep, pinnvs.experiments.excite.excitation_flight('drag')")
    #: parameters the fit does not estimate (reported as undetermined, never as 0)
    unfitted: ClassVar[tuple[str, ...]] = ("vz",)

    def wrench(self, s, rng):
        w = np.array([self.vx, self.vy, self.vz])
        return _drag_force_world(s.R_world_body, s.v_world - w, self.k_xy, self.k_z), np.zeros(3)

    @classmethod
    def regressors(cls, sig):
        ex, ey = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
        return {"Fx_N": {"accel_world": _proj_world(sig, _P_XY, ex) / sig.mass_kg},
                "Fy_N": {"accel_world": _proj_world(sig, _P_XY, ey) / sig.mass_kg}}

    @classmethod
    def bounds(cls, sig):
        # a wind force above half the weight is a gale that no multirotor holds position in
        w = 0.5 * sig.mass_kg * sig.g
        return {"Fx_N": (-w, w), "Fy_N": (-w, w)}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        k = (fitted or {}).get("linear_drag", {}).get("k_xy", 0.0)
        if k <= 1e-3:
            raise ValueError("wind: the wind speed needs the drag coefficient k_xy, which the "
                             "fit did not find; only the force F = k_xy w is known")
        return cls(vx=coef.get("Fx_N", 0.0) / k, vy=coef.get("Fy_N", 0.0) / k, k_xy=k,
                   k_z=(fitted or {}).get("linear_drag", {}).get("k_z", 0.0))


def ground_effect_thrust_ratio(height_m, rotor_radius_m: float):
    """Cheeseman-Bennett ground effect: ``T_IGE / T_OGE = 1 / (1 - (R / 4h)^2)``.

    ``height_m`` is clamped to ``>= R / 2`` (the formula's validity ends there: ratio 4/3).
    """
    h = np.maximum(np.asarray(height_m, dtype=float), 0.5 * rotor_radius_m)
    return 1.0 / (1.0 - (rotor_radius_m / (4.0 * h)) ** 2)


@register
@dataclass
class GroundEffect(Effect):
    """More thrust near the ground (Cheeseman & Bennett 1955).

    ``F_world = R e3 T (1 / (1 - (rho / 4h)^2) - 1)`` [N] with the rotor radius ``rho``
    [m] (0.127 m for the F450's 10-inch propellers) and ``h`` the height over the surface
    beneath [m] (the AGV's deck when over it: the simulator casts a ray; the fit reads the
    log's range sensor, :func:`pinnvs.diagnose.data.height_over_surface_m`). To first order in ``(rho / 4h)^2`` the extra acceleration is
    ``rho^2 * R e3 T / (16 h^2 m)``: the fit's regressor, with coefficient ``rho^2`` [m^2].
    At 4 m it is 6e-5 of the thrust: only low hovers and landings excite it.
    """

    rotor_radius_m: float = 0.127
    name: ClassVar[str] = "ground_effect"
    nonnegative: ClassVar[tuple[str, ...]] = ("rho2_m2",)
    typical: ClassVar[dict[str, float]] = {"rho2_m2": 0.127 ** 2}
    coef_units: ClassVar[dict[str, str]] = {"rho2_m2": "m^2"}
    excited_by: ClassVar[str] = "a landing, or a hover below 0.5 m above the ground"

    def wrench(self, s, rng):
        T = float(np.sum(s.rotor_thrust_N))
        gain = ground_effect_thrust_ratio(s.height_agl_m, self.rotor_radius_m) - 1.0
        return s.R_world_body[:, 2] * T * float(gain), np.zeros(3)

    @classmethod
    def regressors(cls, sig):
        h = np.maximum(sig.height_m, 0.05)
        a = sig.thrust_dir_world * (sig.thrust_N / (16.0 * h ** 2 * sig.mass_kg))[:, None]
        return {"rho2_m2": {"accel_world": a}}

    #: the extra thrust is fitted only where the vehicle comes within this many rotor radii of
    #: the surface (beyond 4 R it is < 0.4 % of the thrust: a fit there is another signal)
    DOMAIN_RADII: ClassVar[float] = 4.0
    #: ... on at least this share of the fitted intervals
    DOMAIN_SHARE: ClassVar[float] = 0.05

    @classmethod
    def bounds(cls, sig):
        # a rotor radius cannot exceed the arm length (adjacent rotors would overlap)
        return {"rotor_radius_m": (0.0, float(sig.arm_length_m)),
                "rho2_m2": (0.0, float(sig.arm_length_m) ** 2)}

    @classmethod
    def violations(cls, params, sig):
        out = super().violations(params, sig)
        rho = float(np.sqrt(max(params.get("rho2_m2", 0.0), 0.0)))
        near = float(np.mean(sig.height_m <= cls.DOMAIN_RADII * max(rho, 1e-9))) \
            if len(sig) else 0.0
        if near < cls.DOMAIN_SHARE:
            out.append(f"the flight comes within {cls.DOMAIN_RADII:g} rotor radii "
                       f"({cls.DOMAIN_RADII * rho:.3g} m) of the surface in {100 * near:.1f} % "
                       f"of the fitted samples (needs {100 * cls.DOMAIN_SHARE:g} %): the ground "
                       f"effect acts only there")
        return out

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(rotor_radius_m=float(np.sqrt(max(coef.get("rho2_m2", 0.0), 0.0))))


# =========================================================================================
# actuators
# =========================================================================================
def lagged_mean_command(t_s: np.ndarray, cmd: np.ndarray, tau_s: float) -> np.ndarray:
    """Mean produced value over each log interval of a first-order lag of a held command.

    The command ``cmd[k]`` is held (zero-order hold) over ``[t_k, t_{k+1}]`` and the actuator
    obeys ``tau df/dt = cmd - f`` (``f = cmd[0]`` at the start: a flight in progress at
    rest). Exactly, with ``a_k = exp(-dt_k / tau)``,
    ``f_{k+1} = cmd_k + (f_k - cmd_k) a_k`` and the interval's mean
    ``cmd_k + (f_k - cmd_k) (tau / dt_k) (1 - a_k)``. ``cmd`` is (N,) or (N, m); ``t_s``
    (N + 1,) or (N,) (the last step then repeats). The same recursion, per physics step, is
    :meth:`MotorLag.actuate`.
    """
    cmd = np.asarray(cmd, dtype=float)
    squeeze = cmd.ndim == 1
    c = cmd[:, None] if squeeze else cmd
    n = len(c)
    dt = np.diff(np.asarray(t_s, dtype=float))
    if len(dt) == n - 1:
        dt = np.append(dt, dt[-1] if len(dt) else 1.0)
    dt = dt[:n]
    a = np.exp(-dt / tau_s)
    mean_gain = (tau_s / dt) * (1.0 - a)
    f = c[0].copy()
    out = np.empty_like(c)
    for k in range(n):
        d = f - c[k]
        out[k] = c[k] + d * mean_gain[k]
        f = c[k] + d * a[k]
    return out[:, 0] if squeeze else out


@register
@dataclass
class MotorLag(Effect):
    """First-order thrust response of each rotor (motor and propeller inertia).

    ``tau df_i/dt = f_i,cmd - f_i`` with the time constant ``tau`` [s] (20-80 ms for
    10-inch propellers). Exactly discretised per physics step,
    ``f_i <- f_i + (f_cmd - f_i)(1 - exp(-dt / tau))``. Collective thrust and moments are
    fixed linear combinations of the rotor thrusts, so they lag alike. The fit uses the same
    exact recursion on the log's held commands (:func:`lagged_mean_command`): the regressor
    is *produced minus commanded*, ``R e3 (T_lag - T) / m`` and ``J^-1 (M_lag - M)``, with
    the fixed coefficient 1, and ``tau`` is the *profile parameter* that a 1-D search
    finds (see :mod:`pinnvs.diagnose.explain`). A smooth path barely excites it.
    """

    tau_s: float = 0.05
    name: ClassVar[str] = "motor_lag"
    nonnegative: ClassVar[tuple[str, ...]] = ()
    channel: ClassVar[str] = "actuator"
    typical: ClassVar[dict[str, float]] = {"tau_s": 0.03}
    coef_units: ClassVar[dict[str, str]] = {"tau_s": "s"}
    #: profile parameter -> search range [s]; the regressor's coefficient is fixed (1).
    profile: ClassVar[dict[str, tuple[float, float]]] = {"tau_s": (0.004, 0.3)}
    fixed: ClassVar[dict[str, float]] = {"produced_minus_commanded": 1.0}
    excited_by: ClassVar[str] = "a flight with fast thrust and moment changes (steps of the " \
                                "set point, aggressive landing, attitude doublets)"

    def __post_init__(self) -> None:
        if self.tau_s <= 0:
            raise ValueError(f"motor_lag: tau_s [s] must be > 0, got {self.tau_s}")

    def actuate(self, thrust_cmd_N, thrust_prev_N, dt, s):
        a = 1.0 - np.exp(-dt / self.tau_s)
        return thrust_prev_N + (thrust_cmd_N - thrust_prev_N) * a

    @classmethod
    def regressors(cls, sig, tau_s: float | None = None):
        tau = float(cls.typical["tau_s"] if tau_s is None else tau_s)
        if tau <= 0:
            raise ValueError(f"motor_lag: tau_s [s] must be > 0, got {tau}")
        root, idx = sig.history()
        cmd = np.column_stack([root.thrust_N, root.moments_body])
        t_edges = np.append(root.t - 0.5 * root.dt, root.t[-1] + 0.5 * root.dt[-1])
        d = (lagged_mean_command(t_edges, cmd, tau) - cmd)[idx]
        return {"produced_minus_commanded": {
            "accel_world": sig.thrust_dir_world * (d[:, 0] / sig.mass_kg)[:, None],
            "alpha_body": sig.body_alpha(d[:, 1:])}}

    @classmethod
    def bounds(cls, sig):
        # not on the edge of its search range: a minimum there is a signal of another shape
        lo, hi = cls.profile["tau_s"]
        return {"tau_s": (lo * 1.1, hi / 1.1)}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(tau_s=max(coef.get("tau_s", cls.typical["tau_s"]), 1e-4))


def rotor_speed_lag_step(thrust_cmd_N, thrust_prev_N, dt_s: float, tau_s: float,
                         max_rotor_thrust_N: float | None = None) -> np.ndarray:
    """One exact step of a first-order lag in *rotor speed* with thrust ``f = k w^2``.

    ``tau dw/dt = w_cmd - w`` and ``f = k w^2``, so with ``s = sqrt(f / k)`` (``k`` cancels):
    ``s <- s + (s_cmd - s)(1 - exp(-dt / tau))``, ``s_cmd = sqrt(clip(f_cmd, 0, f_max))`` (a
    motor's speed command cannot be negative or beyond its maximum), ``f = s^2`` [N]. Small
    steps about ``f_0`` behave as a thrust lag of the same ``tau``; large ones do not: the
    thrust rises and falls along ``w^2``, faster up than down from a low speed.
    """
    f_cmd = np.asarray(thrust_cmd_N, dtype=float)
    hi = np.inf if max_rotor_thrust_N is None else float(max_rotor_thrust_N)
    s_cmd = np.sqrt(np.clip(f_cmd, 0.0, hi))
    s = np.sqrt(np.maximum(np.asarray(thrust_prev_N, dtype=float), 0.0))
    s = s + (s_cmd - s) * (1.0 - np.exp(-dt_s / tau_s))
    return s * s


def rotor_speed_lagged_mean(t_s: np.ndarray, f_cmd_N: np.ndarray, tau_s: float,
                            max_rotor_thrust_N: float | None = None) -> np.ndarray:
    """Mean thrust of each rotor over each log interval under a rotor-speed lag
    (:func:`rotor_speed_lag_step`) of held commands ``f_cmd_N`` (N, 4) [N], exactly: with
    ``s = sqrt(f)`` approaching ``s_c = sqrt(clip(f_cmd, 0, f_max))`` as ``s_c + (s_0 - s_c)
    e^(-t / tau)``, the interval's mean of ``s^2`` is ``s_c^2 + 2 s_c (s_0 - s_c) (tau / dt)
    (1 - a) + (s_0 - s_c)^2 (tau / 2 dt) (1 - a^2)``, ``a = e^(-dt / tau)``. ``t_s``: the
    (N + 1) interval edges [s]; the speeds start at the first command's."""
    f = np.asarray(f_cmd_N, dtype=float)
    hi = np.inf if max_rotor_thrust_N is None else float(max_rotor_thrust_N)
    s_c = np.sqrt(np.clip(f, 0.0, hi))
    dt = np.diff(np.asarray(t_s, dtype=float))[:len(f)]
    a = np.exp(-dt / tau_s)
    g1 = (tau_s / dt) * (1.0 - a)
    g2 = (tau_s / (2.0 * dt)) * (1.0 - a * a)
    out = np.empty_like(f)
    s0 = s_c[0].copy()
    for k in range(len(f)):
        e = s0 - s_c[k]
        out[k] = s_c[k] ** 2 + 2.0 * s_c[k] * e * g1[k] + e * e * g2[k]
        s0 = s_c[k] + e * a[k]
    return out


@register
@dataclass
class MotorSpeedLag(Effect):
    """First-order lag of each rotor's *speed*, thrust ``~ w^2`` (a motor and its propeller's
    inertia, with the ESC taking a speed command): ``tau dw_i/dt = w_i,cmd - w_i``, ``f_i = k
    w_i^2`` (:func:`rotor_speed_lag_step`, exact per physics step). The speed command is
    clipped to ``[0, w_max]``: a motor cannot spin backwards, so a commanded negative rotor
    thrust (a saturating manoeuvre) produces none. For small signals about hover this is
    :class:`MotorLag` with the same ``tau``; for large ones the ``w^2`` shape differs.
    Fitted like :class:`MotorLag` (produced minus commanded, ``tau`` profiled) on the
    logged wrench mixed into rotor thrusts; not in the default library itself: the diagnosis
    tries it as the alternative to a motor lag it found and keeps the one the data prefer
    (:mod:`pinnvs.diagnose.explain`).
    """

    tau_s: float = 0.03
    name: ClassVar[str] = "motor_speed_lag"
    channel: ClassVar[str] = "actuator"
    typical: ClassVar[dict[str, float]] = {"tau_s": 0.03}
    coef_units: ClassVar[dict[str, str]] = {"tau_s": "s"}
    profile: ClassVar[dict[str, tuple[float, float]]] = {"tau_s": (0.004, 0.3)}
    fixed: ClassVar[dict[str, float]] = {"produced_minus_commanded": 1.0}
    excited_by: ClassVar[str] = MotorLag.excited_by + "; apart from a thrust lag only with " \
                                                      "large rotor-speed swings"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.tau_s) and self.tau_s > 0):
            raise ValueError(f"motor_speed_lag: tau_s [s] must be > 0, got {self.tau_s}")

    def actuate(self, thrust_cmd_N, thrust_prev_N, dt, s):
        return rotor_speed_lag_step(thrust_cmd_N, thrust_prev_N, dt, self.tau_s)

    @classmethod
    def bounds(cls, sig):
        return MotorLag.bounds(sig)

    @classmethod
    def regressors(cls, sig, tau_s: float | None = None):
        """*Produced minus commanded* wrench of the rotor-speed lag, as :class:`MotorLag`'s
        (fixed coefficient 1, ``tau`` the profile parameter): the logged wrench mixed into
        rotor thrusts, each rotor's speed lagged exactly over the held command
        (:func:`rotor_speed_lagged_mean`), the interval's mean thrust mixed back."""
        tau = float(cls.typical["tau_s"] if tau_s is None else tau_s)
        if tau <= 0:
            raise ValueError(f"motor_speed_lag: tau_s [s] must be > 0, got {tau}")
        root, idx = sig.history()
        f_cmd = root.rotor_thrust_N
        t_edges = np.append(root.t - 0.5 * root.dt, root.t[-1] + 0.5 * root.dt[-1])
        f_max = getattr(root, "max_rotor_thrust_N", None)
        f_prod = rotor_speed_lagged_mean(t_edges, f_cmd, tau, f_max)
        A = allocation_matrix(root.arm_length_m, root.yaw_moment_coeff_m)
        d = ((f_prod - f_cmd) @ A.T)[idx]
        return {"produced_minus_commanded": {
            "accel_world": sig.thrust_dir_world * (d[:, 0] / sig.mass_kg)[:, None],
            "alpha_body": sig.body_alpha(d[:, 1:])}}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(tau_s=max(coef.get("tau_s", cls.typical["tau_s"]), 1e-4))


@register
@dataclass
class ThrustScale(Effect):
    """All rotors push ``scale`` times what the mixer asks (thrust coefficient error).

    ``f_i = scale * f_i,cmd``. Equivalent, in the translational dynamics, to a mass
    mismatch ``m_true = m / scale``. Fitted through ``R e3 T / m`` and ``J^-1 M`` (the
    moments scale too), coefficient ``delta = scale - 1``. At a steady hover ``R e3 T / m``
    equals ``g e3``, so it competes with :class:`VerticalForce`; thrust changes (climbs,
    descents, tilted accelerations) tell them apart.
    """

    scale: float = 0.9
    name: ClassVar[str] = "thrust_scale"
    channel: ClassVar[str] = "actuator"
    typical: ClassVar[dict[str, float]] = {"delta": 0.05}
    coef_units: ClassVar[dict[str, str]] = {"delta": "-"}
    excited_by: ClassVar[str] = "any flight; apart from a vertical force only with thrust " \
                                "changes (climbs, descents, a landing)"

    def __post_init__(self) -> None:
        if self.scale <= 0:
            raise ValueError(f"thrust_scale: scale [-] must be > 0, got {self.scale}")

    def actuate(self, thrust_cmd_N, thrust_prev_N, dt, s):
        return self.scale * np.asarray(thrust_cmd_N, float)

    @classmethod
    def regressors(cls, sig):
        return {"delta": {"accel_world": sig.thrust_dir_world
                          * (sig.thrust_N / sig.mass_kg)[:, None],
                          "alpha_body": sig.body_alpha(sig.moments_body)}}

    #: the band of a thrust-coefficient error: more than 30 % off is a wrong vehicle in the
    #: sidecar (mass, motors), or commands the rotors did not achieve, not an actuator effect
    BAND: ClassVar[float] = 0.3

    @classmethod
    def bounds(cls, sig):
        return {"delta": (-cls.BAND, cls.BAND)}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(scale=1.0 + coef.get("delta", 0.0))


def _rotor_channels(sig: Signals, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-rotor thrusts ``f`` (N, 4) -> (accel_world (N, 4, 3), alpha_body (N, 4, 3))."""
    A = allocation_matrix(sig.arm_length_m, sig.yaw_moment_coeff_m)  # (4, 4)
    acc = sig.thrust_dir_world[:, None, :] * (f / sig.mass_kg)[:, :, None]
    torque = f[:, :, None] * A[1:].T[None, :, :]  # (N, 4 rotors, 3)
    return acc, torque / np.asarray(sig.inertia_kgm2)


@register
@dataclass
class PropellerAsymmetry(Effect):
    """Unequal rotors (asymmetric propeller voltages, Section V-A): ``f_i = (1 + d_i) f_i,cmd``.

    The reaction yaw torque follows the produced thrust. Fitted per rotor through the
    rotor's own force and moments (``d_1 .. d_4``). At a steady hover its signature is that
    of :class:`ThrustScale` plus :class:`TorqueBias` plus a yaw torque, so it is not in the
    default diagnosis library (ask for it by name).
    """

    d1: float = 0.03
    d2: float = -0.03
    d3: float = 0.0
    d4: float = 0.0
    name: ClassVar[str] = "propeller_asymmetry"
    channel: ClassVar[str] = "actuator"
    typical: ClassVar[dict[str, float]] = {f"d{i}": 0.02 for i in range(1, 5)}
    coef_units: ClassVar[dict[str, str]] = {f"d{i}": "-" for i in range(1, 5)}
    excited_by: ClassVar[str] = "any flight (yaw torque); apart from thrust_scale and " \
                                "torque_bias only with large differential thrust"

    def actuate(self, thrust_cmd_N, thrust_prev_N, dt, s):
        return np.asarray(thrust_cmd_N, float) * (1.0 + np.array([self.d1, self.d2, self.d3,
                                                                  self.d4]))

    @classmethod
    def regressors(cls, sig):
        acc, alpha = _rotor_channels(sig, sig.rotor_thrust_N)
        return {f"d{i + 1}": {"accel_world": acc[:, i], "alpha_body": alpha[:, i]}
                for i in range(4)}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(**{f"d{i}": coef.get(f"d{i}", 0.0) for i in range(1, 5)})


@register
@dataclass
class PropellerElasticity(Effect):
    """Flexible blades twist under load (Section V-A's "propeller elasticity").

    The blade's pitch, hence its thrust coefficient, falls with the load: to first order
    ``f_i = f_i,cmd - e f_i,cmd^2`` with ``e`` [1/N] (a few per cent of thrust lost at the
    rotor's maximum). An assumption of ours: the paper names the effect without a formula.
    Fitted through ``-f_i^2`` in force and moments (one coefficient ``e``).
    """

    e_per_N: float = 0.01
    name: ClassVar[str] = "propeller_elasticity"
    channel: ClassVar[str] = "actuator"
    typical: ClassVar[dict[str, float]] = {"e_per_N": 0.005}
    coef_units: ClassVar[dict[str, str]] = {"e_per_N": "1/N"}
    excited_by: ClassVar[str] = "thrust changes (climbs, landings); at hover it is a " \
                                "thrust scale"

    def actuate(self, thrust_cmd_N, thrust_prev_N, dt, s):
        f = np.maximum(np.asarray(thrust_cmd_N, float), 0.0)
        return f - self.e_per_N * f ** 2

    @classmethod
    def regressors(cls, sig):
        acc, alpha = _rotor_channels(sig, np.maximum(sig.rotor_thrust_N, 0.0) ** 2)
        return {"e_per_N": {"accel_world": -acc.sum(axis=1), "alpha_body": -alpha.sum(axis=1)}}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(e_per_N=coef.get("e_per_N", 0.0))


# =========================================================================================
# rigid body
# =========================================================================================
@register
@dataclass
class TorqueBias(Effect):
    """Centre of mass displaced by ``(com_x_m, com_y_m)`` [m] (body FLU) from the rotors' centre.

    The thrust then acts off the centre of mass: ``tau_body = -r x (T e3) =
    (-r_y T, r_x T, 0)`` [N m] (a CoM forward of centre pitches the nose down). Fitted
    through ``J^-1 (0, T, 0)`` (coefficient ``com_x_m``) and ``J^-1 (-T, 0, 0)``
    (``com_y_m``).
    """

    com_x_m: float = 0.01
    com_y_m: float = 0.0
    name: ClassVar[str] = "torque_bias"
    channel: ClassVar[str] = "rotational"
    typical: ClassVar[dict[str, float]] = {"com_x_m": 0.003, "com_y_m": 0.003}
    coef_units: ClassVar[dict[str, str]] = {"com_x_m": "m", "com_y_m": "m"}
    excited_by: ClassVar[str] = "any flight (the torque is there at hover)"

    def wrench(self, s, rng):
        T = float(np.sum(s.rotor_thrust_N))
        return np.zeros(3), np.array([-self.com_y_m * T, self.com_x_m * T, 0.0])

    @classmethod
    def regressors(cls, sig):
        z = np.zeros(len(sig))
        T = sig.thrust_N
        return {"com_x_m": {"alpha_body": sig.body_alpha(np.column_stack([z, T, z]))},
                "com_y_m": {"alpha_body": sig.body_alpha(np.column_stack([-T, z, z]))}}

    @classmethod
    def bounds(cls, sig):
        # a centre of mass a quarter of the arm off the rotors' centre could not be trimmed
        r = 0.25 * float(sig.arm_length_m)
        return {"com_x_m": (-r, r), "com_y_m": (-r, r)}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(com_x_m=coef.get("com_x_m", 0.0), com_y_m=coef.get("com_y_m", 0.0))


@register
@dataclass
class VerticalForce(Effect):
    """A constant vertical force ``F_world = (0, 0, force_z_N)`` [N].

    An unmodelled payload's weight, a tether, or a wrong ``g`` in the model. Fitted through
    ``e3 / m``. Competes with :class:`ThrustScale` at hover (see there).
    """

    force_z_N: float = -1.0
    name: ClassVar[str] = "vertical_force"
    typical: ClassVar[dict[str, float]] = {"force_z_N": 0.5}
    coef_units: ClassVar[dict[str, str]] = {"force_z_N": "N"}
    excited_by: ClassVar[str] = "any flight"

    def wrench(self, s, rng):
        return np.array([0.0, 0.0, self.force_z_N]), np.zeros(3)

    @classmethod
    def regressors(cls, sig):
        a = np.zeros((len(sig), 3))
        a[:, 2] = 1.0 / sig.mass_kg
        return {"force_z_N": {"accel_world": a}}

    @classmethod
    def bounds(cls, sig):
        # half the weight: beyond it the sidecar's mass (or g) is wrong, not a force missing
        w = 0.5 * sig.mass_kg * sig.g
        return {"force_z_N": (-w, w)}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(force_z_N=coef.get("force_z_N", 0.0))


@register
@dataclass
class GaussianDisturbance(Effect):
    """Random force and torque, ``N(0, sigma^2)`` per axis (the paper's N(0, 1), Section V-A).

    A new value is drawn every ``hold_s`` [s] and held (band-limited: white noise at the
    physics rate would average away). Force in the world frame [N], torque in the body frame
    [N m]. Not fittable: it has no regressor, it raises the noise floor.
    """

    sigma_force_N: float = 1.0
    sigma_torque_Nm: float = 0.0
    hold_s: float = 0.02
    name: ClassVar[str] = "gaussian_disturbance"

    def __post_init__(self) -> None:
        if self.hold_s <= 0 or self.sigma_force_N < 0 or self.sigma_torque_Nm < 0:
            raise ValueError("gaussian_disturbance: sigma_force_N [N], sigma_torque_Nm [N m] "
                             "must be >= 0 and hold_s [s] > 0")
        self._next_t = -np.inf
        self._value = (np.zeros(3), np.zeros(3))

    def reset(self, rng):
        self._next_t = -np.inf

    def wrench(self, s, rng):
        if s.t >= self._next_t:
            self._value = (rng.normal(0.0, self.sigma_force_N, 3),
                           rng.normal(0.0, self.sigma_torque_Nm, 3))
            self._next_t = s.t + self.hold_s
        return self._value[0].copy(), self._value[1].copy()


# =========================================================================================
# camera
# =========================================================================================
@register
@dataclass
class CameraFocal(Effect):
    """The camera's true focal length is ``scale`` times the nominal one (uncalibrated camera).

    ``u = scale f X_c / Z_c`` [px]. Fitted (coefficient ``delta = scale - 1``) on the marker
    centre's pixel through the nominal projection ``f X_c / Z_c``, and on the corners' pixel
    accelerations through the derivative of their Eq. 6 prediction with respect to ``delta``
    (:func:`pinnvs.effects.image_motion.feature_accel_derivative`: the features scale, and so
    do the depths back-projected from them); needs image and target columns.
    """

    scale: float = 1.1
    name: ClassVar[str] = "camera_focal"
    channel: ClassVar[str] = "camera"
    typical: ClassVar[dict[str, float]] = {"delta": 0.03}
    coef_units: ClassVar[dict[str, str]] = {"delta": "-"}
    requires: ClassVar[tuple[str, ...]] = ("image", "target")
    excited_by: ClassVar[str] = "a flight where the marker moves away from the image centre"

    def __post_init__(self) -> None:
        if self.scale <= 0:
            raise ValueError(f"camera_focal: scale [-] must be > 0, got {self.scale}")

    def camera(self, cam: CameraTruth) -> CameraTruth:
        return CameraTruth(cam.f_px * self.scale, cam.R_body_cam, cam.t_body_cam_m)

    @classmethod
    def regressors(cls, sig):
        out = {"pixel": project(sig.p_cam_m, sig.f_px)}
        if sig.has_corners:
            out["pixel_accel"] = feature_accel_derivative(sig, focal_scale=True)
        return {"delta": out}

    @classmethod
    def bounds(cls, sig):
        # a focal length off by half is not a calibration error (scale > 0 in any case)
        return {"delta": (-0.5, 0.5)}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(scale=1.0 + coef.get("delta", 0.0))


@register
@dataclass
class CameraTilt(Effect):
    """The camera is mounted rotated by ``roll, pitch, yaw`` [rad] about its own x, y, z axes.

    ``R_body_cam,true = R_body_cam,nominal Rx(roll) Ry(pitch) Rz(yaw)``, so a point seen at
    ``p`` by the nominal camera is at ``R_delta^T p`` in the true one. Fitted on the marker
    centre's pixel through the derivative of the projection with respect to each angle at
    zero (small angles): ``d p / d a_i = p x e_i``; and on the corners' pixel accelerations
    through the derivative of their Eq. 6 prediction with respect to each angle (the tilted
    camera sees the twist rotated, and the corners at other depths:
    :func:`pinnvs.effects.image_motion.feature_accel_derivative`).
    """

    roll_rad: float = 0.03
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    name: ClassVar[str] = "camera_tilt"
    channel: ClassVar[str] = "camera"
    typical: ClassVar[dict[str, float]] = {"roll_rad": 0.01, "pitch_rad": 0.01,
                                           "yaw_rad": 0.01}
    coef_units: ClassVar[dict[str, str]] = {"roll_rad": "rad", "pitch_rad": "rad",
                                            "yaw_rad": "rad"}
    requires: ClassVar[tuple[str, ...]] = ("image", "target")
    excited_by: ClassVar[str] = "any flight with the marker in view (yaw: the marker off " \
                                "the image centre)"

    def camera(self, cam: CameraTruth) -> CameraTruth:
        R = cam.R_body_cam @ rotation_xyz(self.roll_rad, self.pitch_rad, self.yaw_rad)
        return CameraTruth(cam.f_px, R, cam.t_body_cam_m)

    @classmethod
    def regressors(cls, sig):
        p = sig.p_cam_m
        f = sig.f_px
        out = {}
        for name, e in zip(("roll_rad", "pitch_rad", "yaw_rad"), np.eye(3)):
            dp = np.cross(p, e)
            z = p[:, 2:3]
            out[name] = {"pixel": f * (dp[:, :2] / z - p[:, :2] * dp[:, 2:3] / z ** 2)}
            if sig.has_corners:
                out[name]["pixel_accel"] = feature_accel_derivative(sig, axis=int(np.argmax(e)))
        return out

    @classmethod
    def bounds(cls, sig):
        # 20 degrees: beyond it the small-angle regressor does not hold, nor does the mount
        a = float(np.radians(20.0))
        return {k: (-a, a) for k in ("roll_rad", "pitch_rad", "yaw_rad")}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(**{k: coef.get(k, 0.0) for k in ("roll_rad", "pitch_rad", "yaw_rad")})


@register
@dataclass
class PrincipalPoint(Effect):
    """The principal point is off the image centre by ``(cx_px, cy_px)`` [px] (partly
    calibrated camera): measured pixels are shifted by that offset. Near the image centre
    it is indistinguishable from a small :class:`CameraTilt`, so it is not in the default
    diagnosis library."""

    cx_px: float = 3.0
    cy_px: float = -2.0
    name: ClassVar[str] = "principal_point"
    channel: ClassVar[str] = "camera"
    typical: ClassVar[dict[str, float]] = {"cx_px": 2.0, "cy_px": 2.0}
    coef_units: ClassVar[dict[str, str]] = {"cx_px": "px", "cy_px": "px"}
    requires: ClassVar[tuple[str, ...]] = ("image", "target")
    excited_by: ClassVar[str] = "the marker far off the image centre (to tell it from tilt)"

    def corrupt_pixels(self, uv_px, t, rng):
        return np.asarray(uv_px, float) + np.array([self.cx_px, self.cy_px])

    @classmethod
    def regressors(cls, sig):
        n = len(sig)
        return {"cx_px": {"pixel": np.column_stack([np.ones(n), np.zeros(n)])},
                "cy_px": {"pixel": np.column_stack([np.zeros(n), np.ones(n)])}}

    @classmethod
    def from_fit(cls, coef, fitted=None):
        return cls(cx_px=coef.get("cx_px", 0.0), cy_px=coef.get("cy_px", 0.0))


@register
@dataclass
class PixelNoise(Effect):
    """Corner detection noise ``N(0, sigma_px^2)`` [px] per coordinate, and frame dropouts
    with probability ``dropout`` [-]. Not fittable (it is the image channel's noise floor)."""

    sigma_px: float = 0.5
    dropout: float = 0.0
    name: ClassVar[str] = "pixel_noise"
    channel: ClassVar[str] = "camera"

    def __post_init__(self) -> None:
        if self.sigma_px < 0 or not 0 <= self.dropout < 1:
            raise ValueError("pixel_noise: sigma_px [px] must be >= 0 and dropout [-] in [0, 1)")

    def corrupt_pixels(self, uv_px, t, rng):
        if self.dropout > 0 and rng.random() < self.dropout:
            return None
        uv = np.asarray(uv_px, float)
        return uv + rng.normal(0.0, self.sigma_px, uv.shape)


@register
@dataclass
class PixelLatency(Effect):
    """Image latency: the features measured at ``t`` are those of ``t - delay_s`` [s].

    Frames older than the delay are kept in a buffer; until the first delayed frame exists
    nothing is measured. Not fitted by the diagnosis.
    """

    delay_s: float = 0.05
    name: ClassVar[str] = "pixel_latency"
    channel: ClassVar[str] = "camera"

    def __post_init__(self) -> None:
        if self.delay_s < 0:
            raise ValueError(f"pixel_latency: delay_s [s] must be >= 0, got {self.delay_s}")
        self._buf: deque = deque()

    def reset(self, rng):
        self._buf = deque()

    def corrupt_pixels(self, uv_px, t, rng):
        self._buf.append((t, np.array(uv_px, float)))
        out = None
        while self._buf and self._buf[0][0] <= t - self.delay_s + 1e-9:
            out = self._buf.popleft()[1]
        if out is not None:
            # keep the frame just delivered as the newest candidate for the next call
            self._buf.appendleft((t - self.delay_s, out))
        return out
