"""Flights with hidden effects: draw an effect and its magnitude (seeded), fly, log, forget.

The tests and chapter 10 share this generator. :func:`draw_effect` draws a magnitude from the
effect's range in :data:`HIDDEN_RANGES`; :func:`hidden_flight` draws the effect itself from a
pool (by default the whole excitable catalog, :data:`HIDDEN_RANGES`), and with ``excite=True``
flies the flight that excites it (:data:`EXCITING_FLIGHT`: the speed sweep for the drags,
altitude steps for the motor lag, a low hover for the ground effect, a hover above the
ground vehicle's path for the camera effects, the lemniscate for the rest). It flies our MuJoCo simulator (:func:`pinnvs.sim.runner.fly`, projected camera) with
``record_effects=False``, so that the sidecar does not name the answer.

The noise of a real log is *in the loop*, not added afterwards: the controller flies on a
noisy state estimate (:class:`pinnvs.sim.plant.EstimatorNoise`, by default
:meth:`~pinnvs.sim.plant.EstimatorNoise.typical`) and noisy corners
(:class:`pinnvs.effects.catalog.PixelNoise`), so the noise reaches the commands as it does
on a real vehicle (an errors-in-variables problem for the diagnosis, not a cosmetic one).

The target columns (``tx ty tz tvx tvy``) are what the AGV reports, its odometry with
errors: the runner's :class:`~pinnvs.sim.plant.TargetOdometryNoise` of :data:`HIDDEN_NOISE`
``target_p_m`` / ``target_v_mps`` (2 cm, 2 cm/s white: a wheel-odometry-plus-IMU AGV over a
20 s flight; our assumption).

Every hidden flight also keeps its **truth** (:attr:`HiddenFlight.truth`: the same log with
the simulator's exact states and target, ``fly(truth=True)``), which the diagnosis never
sees. The tests judge with it whether a model's error fell: the noise of a log is in its
error before and after alike, and on the held-out 6 s the realised noise power scatters by
~25 % about its expectation (the smoothed residual is correlated over its 0.4 s window), so
an effect near the noise floor cannot show its fall in the noisy error alone.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..effects.base import Effect
from ..effects.catalog import (CameraFocal, CameraTilt, GroundEffect, LinearDrag, MotorLag,
                               PixelNoise, QuadraticDrag, ThrustScale, TorqueBias,
                               VerticalForce, Wind)
from ..logs import FlightLog

__all__ = ["HIDDEN_RANGES", "HIDDEN_NOISE", "EXACT", "EKF_LIKE", "AFFECTED_CHANNEL", "EXCITING_FLIGHT", "draw_effect",
           "estimator_noise", "target_noise", "exciting_flight", "HiddenFlight", "ErrorFall",
           "error_fall",
           "hidden_flight"]


def _signed(rng, lo, hi):
    return float(rng.choice([-1.0, 1.0]) * rng.uniform(lo, hi))


def _wind(rng):
    speed, heading = rng.uniform(1.5, 3.0), rng.uniform(-np.pi, np.pi)
    return Wind(vx=float(speed * np.cos(heading)), vy=float(speed * np.sin(heading)),
                k_xy=float(rng.uniform(0.2, 0.4)), k_z=0.1)


#: effect name -> draw(rng) -> the effect with a random magnitude (a realistic, detectable one).
HIDDEN_RANGES: dict[str, Callable[[np.random.Generator], Effect]] = {
    "linear_drag": lambda r: LinearDrag(k_xy=float(r.uniform(0.25, 0.5)),
                                        k_z=float(r.uniform(0.1, 0.3))),
    "quadratic_drag": lambda r: QuadraticDrag(c=float(r.uniform(0.3, 0.6))),
    "wind": _wind,
    "motor_lag": lambda r: MotorLag(tau_s=float(r.uniform(0.04, 0.08))),
    "thrust_scale": lambda r: ThrustScale(scale=1.0 + _signed(r, 0.05, 0.15)),
    "vertical_force": lambda r: VerticalForce(force_z_N=_signed(r, 0.7, 1.5)),
    "ground_effect": lambda r: GroundEffect(rotor_radius_m=float(r.uniform(0.11, 0.15))),
    "torque_bias": lambda r: TorqueBias(com_x_m=_signed(r, 0.004, 0.01),
                                        com_y_m=_signed(r, 0.004, 0.01)),
    "camera_focal": lambda r: CameraFocal(scale=1.0 + _signed(r, 0.05, 0.15)),
    "camera_tilt": lambda r: CameraTilt(roll_rad=_signed(r, 0.015, 0.04),
                                        pitch_rad=_signed(r, 0.015, 0.04)),
}

#: effect name -> the held-out error channel it shows in (``Diagnosis.error_before`` keys):
#: where the hidden-effect tests ask for the error to halve.
AFFECTED_CHANNEL: dict[str, str] = {
    "linear_drag": "translational", "quadratic_drag": "translational", "wind": "translational",
    "thrust_scale": "translational", "vertical_force": "translational",
    "motor_lag": "translational", "ground_effect": "translational",
    "torque_bias": "rotational", "camera_focal": "pixel", "camera_tilt": "pixel"}

#: effect name -> the excitation flight (:func:`pinnvs.experiments.excite.excitation_flight`
#: kind) that tells it apart; an effect not listed is excited by the default lemniscate.
EXCITING_FLIGHT: dict[str, str] = {"linear_drag": "drag", "quadratic_drag": "drag",
                                   "thrust_scale": "motor_lag", "vertical_force": "motor_lag",
                                   "motor_lag": "motor_lag", "ground_effect": "ground_effect",
                                   "camera_focal": "camera", "camera_tilt": "camera"}

#: noise of a hidden flight, standard deviations: the state estimate's (in the loop,
#: :meth:`pinnvs.sim.plant.EstimatorNoise.typical`: 2 cm, 2 cm/s, 0.005 rad, 0.005 rad/s,
#: 2 cm range; white unless ``correlation_s`` [s] > 0 makes the position, velocity and
#: attitude errors Gauss-Markov, :data:`EKF_LIKE`), the corner detector's (``px``, in the loop
#: through :class:`~pinnvs.effects.catalog.PixelNoise`) and the AGV odometry's
#: (:func:`target_noise`, white).
HIDDEN_NOISE = {"p_m": 0.02, "v_mps": 0.02, "att_rad": 0.005, "w_radps": 0.005,
                "range_m": 0.02, "px": 0.3, "target_p_m": 0.02, "target_v_mps": 0.02,
                "correlation_s": 0.0}

#: the estimator's errors as an EKF's output (:meth:`~pinnvs.sim.plant.EstimatorNoise.ekf_like`:
#: the same magnitudes, correlated over 0.5 s, rates and range white): ``noise=EKF_LIKE``.
EKF_LIKE = {"correlation_s": 0.5}

#: a noise-free hidden flight (``noise=EXACT``): exact estimate, corners and odometry.
EXACT = {k: 0.0 for k in HIDDEN_NOISE}


def draw_effect(name: str, rng: np.random.Generator | int) -> Effect:
    """The effect ``name`` with a magnitude drawn from :data:`HIDDEN_RANGES`."""
    if name not in HIDDEN_RANGES:
        raise KeyError(f"no hidden-effect range for '{name}'; have: {', '.join(HIDDEN_RANGES)}")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    return HIDDEN_RANGES[name](rng)


def _noise(noise: dict | None) -> dict:
    bad = set(noise or {}) - set(HIDDEN_NOISE)
    if bad:
        raise KeyError(f"unknown noise key(s) {sorted(bad)}; have: {', '.join(HIDDEN_NOISE)}")
    nz = {**HIDDEN_NOISE, **(noise or {})}
    for k, v in nz.items():
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"noise '{k}' must be a finite standard deviation >= 0, got {v!r}")
    return nz


def estimator_noise(noise: dict | None = None):
    """The :class:`~pinnvs.sim.plant.EstimatorNoise` of ``noise`` (keys of
    :data:`HIDDEN_NOISE`; defaults there)."""
    from ..sim.plant import EstimatorNoise
    nz = _noise(noise)
    return EstimatorNoise(sigma_p_m=nz["p_m"], sigma_v_mps=nz["v_mps"],
                          sigma_att_rad=nz["att_rad"], sigma_w_radps=nz["w_radps"],
                          sigma_range_m=nz["range_m"], correlation_s=nz["correlation_s"])


def target_noise(noise: dict | None = None):
    """The AGV odometry's :class:`~pinnvs.sim.plant.TargetOdometryNoise` of ``noise`` (keys
    of :data:`HIDDEN_NOISE`; defaults there): white, ``target_p_m`` [m], ``target_v_mps``
    [m/s]."""
    from ..sim.plant import TargetOdometryNoise
    nz = _noise(noise)
    return TargetOdometryNoise(sigma_p_m=nz["target_p_m"], sigma_v_mps=nz["target_v_mps"])


def exciting_flight(name: str, duration_s: float, seed: int) -> dict:
    """``fly()`` keyword arguments of the flight that excites effect ``name``
    (:data:`EXCITING_FLIGHT`; ``{}``, the default lemniscate, for the others)."""
    from .excite import excitation_flight
    kind = EXCITING_FLIGHT.get(name)
    return {} if kind is None else excitation_flight(kind, duration_s, seed)


@dataclass
class HiddenFlight:
    """A flight whose effects the diagnosis is not told (``effects`` is the answer)."""

    log: FlightLog
    effects: list[Effect]
    flight: dict = field(default_factory=dict)
    #: the same flight with the simulator's exact states and target (never for the model)
    truth: FlightLog | None = None

    @property
    def names(self) -> list[str]:
        return [e.name for e in self.effects]


def hidden_flight(seed: int, names: Sequence[str] | None = None, n_effects: int = 1,
                  pool: Sequence[str] | None = None, duration_s: float = 20.0,
                  noise: dict | None = None, settle_s: float = 2.0,
                  effects: Sequence[Effect] | None = None, excite: bool = False,
                  **fly_kwargs) -> HiddenFlight:
    """Draw ``n_effects`` effects from ``pool`` (or take ``names``), magnitudes from
    :data:`HIDDEN_RANGES`, all from ``seed``; fly them hidden, with the noise of a real log.

    ``fly_kwargs`` go to :func:`pinnvs.sim.runner.fly` (trajectory, controller, speed ...).
    ``excite=True`` flies, for one drawn effect, the flight that excites it
    (:func:`exciting_flight`) unless ``fly_kwargs`` names a controller. ``noise`` overrides
    standard deviations of :data:`HIDDEN_NOISE` (``EXACT`` turns all off). An empty
    ``names=[]`` gives a clean flight; ``effects`` flies these effect objects instead of
    drawn ones (a user-defined effect, say). The first ``settle_s`` seconds are flown but not
    logged (the flight is ``duration_s`` long after them): a simulated flight starts in
    mid-air, at rest, beside the target, and its first second is an attitude transient
    (moments of +-0.1 N m at ~3 Hz) that no log of a real flight in progress has; there a
    40-80 ms motor lag is far outside the first-order regime its regressor assumes.
    """
    from ..sim.runner import fly  # the simulator is heavy: import it only when flying

    nz = _noise(noise)
    rng = np.random.default_rng(seed)
    if names is None:
        pool = list(pool or HIDDEN_RANGES)
        names = [str(n) for n in rng.choice(pool, size=n_effects, replace=False)]
    drawn = [draw_effect(n, rng) for n in names]
    effects = list(effects) if effects is not None else drawn
    if excite and "controller" not in fly_kwargs:
        if len(effects) != 1:
            raise ValueError(f"excite=True needs exactly one effect, got {len(effects)}")
        fly_kwargs = {**exciting_flight(effects[0].name, duration_s, seed), **fly_kwargs}
    flight = {"trajectory": "lemniscate", "radius_m": 1.0, "speed_mps": 0.5,
              "altitude_m": 4.0, **fly_kwargs}
    flown = list(effects)
    if nz["px"] > 0:
        flown.append(PixelNoise(sigma_px=nz["px"]))   # the corner detector, in the loop
    log = fly(duration_s=duration_s + settle_s, effects=flown, seed=seed,
              record_effects=False, camera="projected", estimator_noise=estimator_noise(nz),
              target_noise=target_noise(nz), truth=True, **flight)
    truth = log.truth
    if settle_s > 0:
        def trim(lg):
            df = lg.data
            df = df[df["t"] >= df["t"].iloc[0] + settle_s].reset_index(drop=True)
            return FlightLog(df, dict(lg.meta))
        log, truth = trim(log), trim(truth)
    return HiddenFlight(log=log, effects=effects,
                        flight={"duration_s": duration_s, "settle_s": settle_s,
                                "noise": nz, **flight}, truth=truth)


@dataclass
class ErrorFall:
    """How the held-out RMS one-step error of one channel changed when the effects were added
    (:func:`error_fall`), in the channel's unit: as the log shows it (``raw``), beyond the
    log's noise floor (``beyond``), and against the simulator's exact states (``true``)."""

    channel: str
    raw_before: float
    raw_after: float
    floor: float
    beyond_before: float
    beyond_after: float
    true_before: float
    true_after: float

    @property
    def true_fall(self) -> float:
        """Share of the error against the truth that adding the effects removed."""
        return 1.0 - self.true_after / self.true_before if self.true_before > 0 else 0.0

    @property
    def beyond_fall(self) -> float:
        return 1.0 - self.beyond_after / self.beyond_before if self.beyond_before > 0 else 0.0

    @property
    def halved(self) -> bool:
        """Issue 5's criterion, "the held-out error falls by >= 50 %": the error against the
        truth at least halves, the log's raw error falls, and -- where the effect stands
        above the noise floor (``beyond_before >= floor``), so that the log alone can show it
        -- the error beyond noise at least halves too."""
        return (self.true_after <= 0.5 * self.true_before and self.raw_after < self.raw_before
                and (self.beyond_before < self.floor
                     or self.beyond_after <= 0.5 * self.beyond_before))

    def __str__(self) -> str:
        return (f"{self.channel}: raw {self.raw_before:.4g} -> {self.raw_after:.4g}, floor "
                f"{self.floor:.4g}, beyond noise {self.beyond_before:.4g} -> "
                f"{self.beyond_after:.4g} ({100 * self.beyond_fall:.0f} %), against the truth "
                f"{self.true_before:.4g} -> {self.true_after:.4g} ({100 * self.true_fall:.0f} %)")


def error_fall(d, hf: HiddenFlight, channel: str) -> ErrorFall:
    """The held-out error of ``channel`` (``translational``, ``rotational``, ``pixel``)
    before and after diagnosis ``d`` added its effects, on the log and on ``hf.truth``."""
    tb, ta = d.errors_on(hf.truth)
    return ErrorFall(channel, d.error_before[channel], d.error_after[channel],
                     d.heldout_floor[channel], d.error_beyond_noise_before[channel],
                     d.error_beyond_noise_after[channel], tb[channel], ta[channel])
