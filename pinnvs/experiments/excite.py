"""Flights that excite what a smooth tracking flight cannot: altitude steps, low hovers.

When diagnosis answers "cannot tell" for an effect, the flight did not excite it. The two
effects a tracking flight at 4 m leaves unexcited are

* ``motor_lag``: a first-order thrust lag ``tau`` shows only where the commanded thrust
  changes fast (``tau dT/dt`` beside ``T``); a smooth path has almost no thrust-rate content;
* ``ground_effect``: the extra thrust ``~ rho^2 T / (16 h^2)`` is 6e-5 of the thrust at 4 m and
  about 1 % at 0.3 m.

A third flight tells apart two effects that a constant-speed path confuses: linear drag
(``~ v``) and quadratic drag (``~ |v| v``) are proportional to each other when ``|v|`` is
constant. :class:`SpeedSweepController` flies a Lissajous figure about its start point,
``x = A sin(w t)``, ``y = (A / 2) sin(2 w t)``, whose speed sweeps from ~0 to its peak twice a
period: over that range ``|v| v`` and ``v`` differ in shape, not only in scale.

:class:`StepHoldController` flies both: it holds its horizontal start position (no target
tracking, so that a low hover stays clear of the ground vehicle) and follows a piecewise
constant altitude schedule, so that each step of the set point is a step of the commanded
thrust. It is the cascaded PID of :class:`pinnvs.control.pid.ImagePID` with the target fixed
and the altitude set point scheduled; it reads only the state estimate, like any controller.
:func:`altitude_steps` draws a seeded schedule whose steps land in the fitted and in the
held-out part of the flight alike.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..control.base import Command, Observation
from ..control.pid import ImagePID

__all__ = ["StepHoldController", "SpeedSweepController", "DoubletController", "altitude_steps",
           "MOTOR_LAG_FLIGHT", "GROUND_EFFECT_FLIGHT", "DRAG_FLIGHT",
           "CAMERA_FLIGHT", "DOUBLET_FLIGHT", "excitation_flight"]


def altitude_steps(duration_s: float, levels_m: Sequence[float], step_s: float,
                   seed: int = 0) -> np.ndarray:
    """A seeded altitude schedule ``(K, 2)`` of ``[t_start [s], z_set [m]]`` rows.

    A step every ``step_s`` seconds to a level drawn from ``levels_m`` (never the current one),
    so that the steps cover the whole flight evenly, its held-out last 30 % included.
    """
    rng = np.random.default_rng(seed)
    levels = [float(x) for x in levels_m]
    if len(levels) < 2:
        raise ValueError("altitude_steps needs at least two levels [m]")
    rows, z = [[0.0, levels[0]]], levels[0]
    t = step_s
    while t < duration_s:
        z = float(rng.choice([x for x in levels if x != z]))
        rows.append([t, z])
        t += step_s
    return np.array(rows)


class StepHoldController(ImagePID):
    """Hold the horizontal start position; follow an altitude schedule (see module doc).

    Args:
        schedule: ``(K, 2)`` rows ``[t_start [s], z_set [m]]``, ``t_start`` increasing from 0.
        **pid_kwargs: passed to :class:`~pinnvs.control.pid.ImagePID` (gains, rate_hz).
    """

    name = "step-hold"

    def __init__(self, schedule, **pid_kwargs):
        sched = np.asarray(schedule, dtype=float)
        if sched.ndim != 2 or sched.shape[1] != 2 or sched[0, 0] != 0.0 \
                or np.any(np.diff(sched[:, 0]) <= 0):
            raise ValueError("schedule must be (K, 2) rows [t_start s, z_set m] with t_start "
                             "increasing from 0")
        self.schedule = sched
        super().__init__(altitude_m=float(sched[0, 1]), task="track", **pid_kwargs)

    def z_set(self, t: float) -> float:
        """The altitude set point [m] at time ``t`` [s]."""
        i = int(np.searchsorted(self.schedule[:, 0], t, side="right")) - 1
        return float(self.schedule[max(i, 0), 1])

    def _update_target(self, obs: Observation, *_args) -> None:
        if self._pt is None:            # the "target" is the start position, held
            self._pt = np.asarray(obs.p_world[:2], dtype=float).copy()
            self._vt = np.zeros(2)
        self._last_seen = obs.t         # always "in sight": never the PID's search climb

    def update(self, obs: Observation) -> Command:
        if self._z_ref is not None:
            self._z_ref = self.z_set(obs.t)
        return super().update(obs)


class SpeedSweepController(ImagePID):
    """Hold the altitude; follow a Lissajous figure about the start point (see module doc).

    The set point ``x = A sin(w t)``, ``y = (A / 2) sin(2 w t)`` (start-relative, world
    [m]) and its velocity feed the PID as its "target" (no marker needed); the speed of the
    set point sweeps between 0 and ``A w sqrt(2)`` [m/s].

    Args:
        amplitude_m: ``A`` [m].
        period_s: ``2 pi / w`` [s].
        altitude_m: the altitude held [m].
        **pid_kwargs: passed to :class:`~pinnvs.control.pid.ImagePID`.
    """

    name = "speed-sweep"

    def __init__(self, amplitude_m: float = 3.0, period_s: float = 8.0,
                 altitude_m: float = 4.0, **pid_kwargs):
        if amplitude_m <= 0 or period_s <= 0:
            raise ValueError(f"amplitude_m [m] and period_s [s] must be > 0, got "
                             f"{amplitude_m}, {period_s}")
        self.amplitude_m, self.period_s = float(amplitude_m), float(period_s)
        self._origin: np.ndarray | None = None
        super().__init__(altitude_m=altitude_m, task="track", **pid_kwargs)

    def set_point(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Start-relative set point (x, y) [m] and its velocity [m/s] at ``t`` [s]."""
        A, w = self.amplitude_m, 2.0 * np.pi / self.period_s
        p = np.array([A * np.sin(w * t), 0.5 * A * np.sin(2 * w * t)])
        v = np.array([A * w * np.cos(w * t), A * w * np.cos(2 * w * t)])
        return p, v

    def _update_target(self, obs: Observation, *_args) -> None:
        if self._origin is None:
            self._origin = np.asarray(obs.p_world[:2], dtype=float).copy()
        p, v = self.set_point(obs.t)
        self._pt, self._vt = self._origin + p, v
        self._last_seen = obs.t         # always "in sight": never the PID's search climb


class DoubletController(ImagePID):
    """Hold the altitude; square-wave position doublets along world x about the start point.

    The horizontal set point jumps between ``-amplitude_m`` and ``+amplitude_m`` (start-
    relative) every ``half_period_s`` [s]: each edge is a step of the position error, so the
    cascade asks for its largest tilt at once, and the attitude loop for its largest moments
    (at a few metres the mixed rotor thrusts leave ``[0, f_max]`` for a few tenths of a
    second: commands the vehicle cannot achieve).

    Args:
        amplitude_m: half the doublet's swing [m].
        half_period_s: time between edges [s].
        altitude_m: the altitude held [m].
        **pid_kwargs: passed to :class:`~pinnvs.control.pid.ImagePID`.
    """

    name = "doublets"

    def __init__(self, amplitude_m: float = 1.5, half_period_s: float = 2.0,
                 altitude_m: float = 3.0, **pid_kwargs):
        if not (amplitude_m > 0 and half_period_s > 0):
            raise ValueError(f"amplitude_m [m] and half_period_s [s] must be > 0, got "
                             f"{amplitude_m}, {half_period_s}")
        self.amplitude_m, self.half_period_s = float(amplitude_m), float(half_period_s)
        self._origin: np.ndarray | None = None
        super().__init__(altitude_m=altitude_m, task="track", **pid_kwargs)

    def set_point(self, t: float) -> np.ndarray:
        """Start-relative set point (x, y) [m] at ``t`` [s]."""
        k = int(np.floor(t / self.half_period_s))
        return np.array([self.amplitude_m * (1.0 if k % 2 else -1.0), 0.0])

    def _update_target(self, obs: Observation, *_args) -> None:
        if self._origin is None:
            self._origin = np.asarray(obs.p_world[:2], dtype=float).copy()
        self._pt, self._vt = self._origin + self.set_point(obs.t), np.zeros(2)
        self._last_seen = obs.t         # always "in sight": never the PID's search climb


#: square-wave position doublets of +-1.5 m every 2 s at 3 m: saturating commands.
DOUBLET_FLIGHT = {"amplitude_m": 1.5, "half_period_s": 2.0, "altitude_m": 3.0}

#: hover above the centre of a 1.2 m lemniscate that the ground vehicle drives at 0.8 m/s:
#: the marker sweeps the image to ~75 px (along v) from its centre instead of staying near it.
CAMERA_FLIGHT = {"radius_m": 1.2, "speed_mps": 0.8, "altitude_m": 4.0}
#: altitude steps of +-0.5..1 m every 1.5 s at 2.5-4 m: thrust steps for the motor lag.
MOTOR_LAG_FLIGHT = {"levels_m": (2.5, 3.0, 3.5, 4.0), "step_s": 1.5}
#: a low hover stepping between 0.25 and 0.6 m every 2 s: the ground effect, in both parts.
GROUND_EFFECT_FLIGHT = {"levels_m": (0.25, 0.35, 0.45, 0.6), "step_s": 2.0}
#: a Lissajous figure of 3 m amplitude in 8 s at 4 m: set-point speeds from 0 to 3.3 m/s.
DRAG_FLIGHT = {"amplitude_m": 3.0, "period_s": 8.0, "altitude_m": 4.0}


def excitation_flight(kind: str, duration_s: float, seed: int = 0) -> dict:
    """``fly()`` keyword arguments for a flight that excites ``kind``:

    * ``"motor_lag"``, ``"ground_effect"``: a :class:`StepHoldController` (schedule 5 s
      longer than ``duration_s``, for a settling start), its start altitude, and a start
      3 m beside the ground vehicle's path (which the vehicle then never crosses);
    * ``"drag"``: a :class:`SpeedSweepController` (:data:`DRAG_FLIGHT`), started 3 m beside
      the ground vehicle's path (the marker is not needed);
    * ``"camera"``: a :class:`StepHoldController` with one level, holding its start above the
      centre of the ground vehicle's lemniscate (:data:`CAMERA_FLIGHT`), so that the marker
      moves across the image: a tracking flight keeps it near the centre, where a focal-length
      error (``~ (s - 1) u``) and a mount tilt's off-centre terms are smallest.
    """
    if kind == "camera":
        c = CAMERA_FLIGHT
        return {"controller": StepHoldController(np.array([[0.0, c["altitude_m"]]])),
                "trajectory": "lemniscate", "radius_m": c["radius_m"],
                "speed_mps": c["speed_mps"], "altitude_m": c["altitude_m"],
                "start_offset_m": (-c["radius_m"], 0.0)}
    if kind == "doublets":
        return {"controller": DoubletController(**DOUBLET_FLIGHT),
                "altitude_m": DOUBLET_FLIGHT["altitude_m"], "start_offset_m": (3.0, 0.0)}
    if kind == "drag":
        return {"controller": SpeedSweepController(**DRAG_FLIGHT),
                "altitude_m": DRAG_FLIGHT["altitude_m"], "start_offset_m": (3.0, 0.0)}
    spec = {"motor_lag": MOTOR_LAG_FLIGHT, "ground_effect": GROUND_EFFECT_FLIGHT}.get(kind)
    if spec is None:
        raise KeyError(f"no excitation flight for '{kind}'; have: motor_lag, ground_effect, "
                       f"drag, camera, doublets")
    sched = altitude_steps(duration_s + 5.0, spec["levels_m"], spec["step_s"], seed)
    return {"controller": StepHoldController(sched), "altitude_m": float(sched[0, 1]),
            "start_offset_m": (3.0, 0.0)}
