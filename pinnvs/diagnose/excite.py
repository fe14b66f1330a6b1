"""Flights that excite what a smooth tracking flight cannot: altitude steps, low hovers.

When diagnosis answers "cannot tell" for an effect, the flight did not excite it. The two
effects a tracking flight at 4 m leaves unexcited are

* ``motor_lag``: a first-order thrust lag ``tau`` shows only where the commanded thrust
  changes fast (``tau dT/dt`` beside ``T``); a smooth path has almost no thrust-rate content;
* ``ground_effect``: the extra thrust ``~ rho^2 T / (16 h^2)`` is 6e-5 of the thrust at 4 m and
  about 1 % at 0.3 m.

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

__all__ = ["StepHoldController", "altitude_steps", "MOTOR_LAG_FLIGHT", "GROUND_EFFECT_FLIGHT",
           "excitation_flight"]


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


#: altitude steps of +-0.5..1 m every 1.5 s at 2.5-4 m: thrust steps for the motor lag.
MOTOR_LAG_FLIGHT = {"levels_m": (2.5, 3.0, 3.5, 4.0), "step_s": 1.5}
#: a low hover stepping between 0.25 and 0.6 m every 2 s: the ground effect, in both parts.
GROUND_EFFECT_FLIGHT = {"levels_m": (0.25, 0.35, 0.45, 0.6), "step_s": 2.0}


def excitation_flight(kind: str, duration_s: float, seed: int = 0) -> dict:
    """``fly()`` keyword arguments (schedule 5 s longer than ``duration_s``, for a settling
    start) for a flight that excites ``kind`` (``"motor_lag"`` or
    ``"ground_effect"``): a :class:`StepHoldController`, its start altitude, and a start
    3 m beside the ground vehicle's path (which the vehicle then never crosses)."""
    spec = {"motor_lag": MOTOR_LAG_FLIGHT, "ground_effect": GROUND_EFFECT_FLIGHT}.get(kind)
    if spec is None:
        raise KeyError(f"no excitation flight for '{kind}'; have: motor_lag, ground_effect")
    sched = altitude_steps(duration_s + 5.0, spec["levels_m"], spec["step_s"], seed)
    return {"controller": StepHoldController(sched), "altitude_m": float(sched[0, 1]),
            "start_offset_m": (3.0, 0.0)}
