"""Flights with hidden effects: draw an effect and its magnitude (seeded), fly, log, forget.

The tests and chapter 10 share this generator. :func:`draw_effect` draws a magnitude from the
effect's range in :data:`HIDDEN_RANGES`; :func:`hidden_flight` flies our MuJoCo simulator
(:func:`pinnvs.sim.runner.fly`, projected camera) with ``record_effects=False`` so that the
sidecar does not name the answer, then adds the measurement noise of a real state estimator
to the logged state (:func:`add_estimator_noise`): the simulator's measurements are exact,
and a diagnosis that only works on exact data would be worthless on a real log.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..effects.base import Effect
from ..effects.catalog import (CameraFocal, CameraTilt, GroundEffect, LinearDrag, MotorLag,
                               QuadraticDrag, ThrustScale, TorqueBias, VerticalForce, Wind)
from ..frames import quat_multiply, quat_normalize
from ..logs import FlightLog

__all__ = ["HIDDEN_RANGES", "ESTIMATOR_NOISE", "draw_effect", "add_estimator_noise",
           "HiddenFlight", "hidden_flight"]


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

#: standard deviations of the estimator noise added to a logged state.
#: (white, per axis; a good EKF's velocity error is smaller at high frequency than its
#: absolute error, and only the high-frequency part matters to a derivative).
ESTIMATOR_NOISE = {"p_m": 0.005, "v_mps": 0.005, "att_rad": 0.001, "w_radps": 0.002,
                   "px": 0.3}


def draw_effect(name: str, rng: np.random.Generator | int) -> Effect:
    """The effect ``name`` with a magnitude drawn from :data:`HIDDEN_RANGES`."""
    if name not in HIDDEN_RANGES:
        raise KeyError(f"no hidden-effect range for '{name}'; have: {', '.join(HIDDEN_RANGES)}")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    return HIDDEN_RANGES[name](rng)


def add_estimator_noise(log: FlightLog, rng: np.random.Generator, noise: dict | None = None
                        ) -> FlightLog:
    """A copy of ``log`` with white noise on position, velocity, attitude (a small random
    rotation), body rates and (visible) pixels, of the standard deviations ``noise``."""
    nz = {**ESTIMATOR_NOISE, **(noise or {})}
    df = log.data.copy()
    n = len(df)
    for cols, s in ((("x", "y", "z"), nz["p_m"]), (("vx", "vy", "vz"), nz["v_mps"]),
                    (("wx", "wy", "wz"), nz["w_radps"])):
        df.loc[:, list(cols)] = df.loc[:, list(cols)].to_numpy() + rng.normal(0, s, (n, 3))
    if nz["att_rad"] > 0:
        e = rng.normal(0, nz["att_rad"], (n, 3))
        dq = quat_normalize(np.column_stack([np.ones(n), e / 2]))
        q = df.loc[:, ["qw", "qx", "qy", "qz"]].to_numpy()
        df.loc[:, ["qw", "qx", "qy", "qz"]] = quat_normalize(quat_multiply(q, dq))
    if log.has_image and nz["px"] > 0:
        cols = [c for c in df.columns if c[0] in "uv" and c[1:].isdigit()]
        df.loc[:, cols] = df.loc[:, cols].to_numpy() + rng.normal(0, nz["px"], (n, len(cols)))
    return FlightLog(df, dict(log.meta))


@dataclass
class HiddenFlight:
    """A flight whose effects the diagnosis is not told (``effects`` is the answer)."""

    log: FlightLog
    effects: list[Effect]
    flight: dict = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return [e.name for e in self.effects]


def hidden_flight(seed: int, names: Sequence[str] | None = None, n_effects: int = 1,
                  pool: Sequence[str] | None = None, duration_s: float = 20.0,
                  noise: dict | None = None, settle_s: float = 2.0,
                  effects: Sequence[Effect] | None = None, **fly_kwargs
                  ) -> HiddenFlight:
    """Draw ``n_effects`` effects from ``pool`` (or take ``names``), magnitudes from
    :data:`HIDDEN_RANGES`, all from ``seed``; fly them hidden; add estimator noise.

    ``fly_kwargs`` go to :func:`pinnvs.sim.runner.fly` (trajectory, task, speed ...). An empty
    ``names=[]`` gives a clean flight; ``effects`` flies these effect objects instead of
    drawn ones (a user-defined effect, say). The first ``settle_s`` seconds are flown but not logged
    (the flight is ``duration_s`` long after them): a simulated flight starts in mid-air, at
    rest, beside the target, and its first second is an attitude transient (moments of
    +-0.1 N m at ~3 Hz) that no log of a real flight in progress has; there a 40-80 ms motor
    lag is far outside the first-order regime its regressor assumes.
    """
    from ..sim.runner import fly  # the simulator is heavy: import it only when flying

    rng = np.random.default_rng(seed)
    if names is None:
        pool = list(pool or HIDDEN_RANGES)
        names = list(rng.choice(pool, size=n_effects, replace=False))
    drawn = [draw_effect(n, rng) for n in names]
    effects = list(effects) if effects is not None else drawn
    flight = {"trajectory": "lemniscate", "radius_m": 1.0, "speed_mps": 0.5,
              "altitude_m": 4.0, **fly_kwargs}
    log = fly(duration_s=duration_s + settle_s, effects=effects, seed=seed,
              record_effects=False, camera="projected", **flight)
    if settle_s > 0:
        df = log.data
        df = df[df["t"] >= df["t"].iloc[0] + settle_s].reset_index(drop=True)
        log = FlightLog(df, dict(log.meta))
    log = add_estimator_noise(log, rng, noise)
    return HiddenFlight(log=log, effects=effects, flight={"duration_s": duration_s, "settle_s": settle_s, **flight})
