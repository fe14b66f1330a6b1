"""Ground-vehicle (AGV) paths: circle, cardioid, lemniscate, at a constant path speed.

Every path has the same small interface (as RotorPy's trajectories do)::

    path.position(t)  -> (x, y) [m], world ENU, on the ground
    path.velocity(t)  -> (vx, vy) [m/s]
    path.heading(t)   -> yaw of the path tangent [rad] (the AGV's heading)

A path is a closed plane curve ``c(theta)``, ``theta`` in ``[0, 2 pi)``, scaled by ``radius_m``
and re-parametrised by arc length so that the vehicle moves at ``speed_mps`` along it
(Section VI-B: "a lemniscate trajectory with a radius of 1 m and a constant speed of 0.5 m/s").
The paper gives no formula for the curves; ours:

* ``circle``:     ``c = R (cos th, sin th)`` around the origin;
* ``cardioid``:   ``r = R (1 - cos th)`` in polar form (cusp at the origin, extent ~2.25 R along
  x, 2.6 R along y);
* ``lemniscate``: Bernoulli's, ``c = R (cos th, sin th cos th) / (1 + sin^2 th)`` (half-width
  R, crossing at the origin).

>>> p = make_trajectory("circle", radius_m=2.0, speed_mps=0.5)
>>> round(p.length_m, 4) == round(4 * 3.141592653589793, 4)
True
"""
from __future__ import annotations

import bisect
import math

import numpy as np

__all__ = ["Trajectory", "Circle", "Cardioid", "Lemniscate", "TRAJECTORIES", "make_trajectory"]

_N_TABLE = 8192


class Trajectory:
    """A closed plane curve traversed at constant path speed (see the module docstring).

    Subclasses give the unit curve once, as ``_curve(th, sin, cos) -> (x, y)`` and its
    derivative ``_tangent(th, sin, cos) -> (dx/dth, dy/dth)``, written so that they work with
    ``math`` (one time, fast) and ``numpy`` (the arc-length table).

    Args:
        radius_m: the curve's scale R [m].
        speed_mps: constant path speed [m/s] (>= 0).
        center_m: offset of the curve's origin in the world (x, y) [m].
        phase: where on the curve the vehicle is at t = 0, as a fraction of the length (0..1).
    """

    name = "trajectory"

    def __init__(self, radius_m: float = 1.0, speed_mps: float = 0.5,
                 center_m=(0.0, 0.0), phase: float = 0.0):
        if not (radius_m > 0 and math.isfinite(radius_m)):
            raise ValueError(f"radius_m must be a positive number [m], got {radius_m!r}")
        if not (speed_mps >= 0 and math.isfinite(speed_mps)):
            raise ValueError(f"speed_mps must be a non-negative number [m/s], got {speed_mps!r}")
        self.radius_m = float(radius_m)
        self.speed_mps = float(speed_mps)
        self.center_m = np.asarray(center_m, dtype=float).reshape(2)
        self._cx, self._cy = float(self.center_m[0]), float(self.center_m[1])
        self.phase = float(phase)
        th = np.linspace(0.0, 2.0 * np.pi, _N_TABLE + 1)
        x, y = self._curve(th, np.sin, np.cos)
        seg = self.radius_m * np.hypot(np.diff(x), np.diff(y))
        s = np.concatenate([[0.0], np.cumsum(seg)])   # arc length at th [m]
        self.length_m = float(s[-1])
        self._s, self._th = s.tolist(), th.tolist()

    # -- the unit curve (subclasses) -----------------------------------------------------
    @staticmethod
    def _curve(th, sin, cos):
        raise NotImplementedError

    @staticmethod
    def _tangent(th, sin, cos):
        raise NotImplementedError

    # -- interface -----------------------------------------------------------------------
    def _theta(self, t: float) -> float:
        s = (self.phase * self.length_m + self.speed_mps * t) % self.length_m
        i = min(max(bisect.bisect_right(self._s, s) - 1, 0), _N_TABLE - 1)
        s0, s1 = self._s[i], self._s[i + 1]
        w = (s - s0) / (s1 - s0) if s1 > s0 else 0.0
        return self._th[i] + w * (self._th[i + 1] - self._th[i])

    def state(self, t: float) -> tuple[float, float, float, float, float]:
        """``(x [m], y [m], vx [m/s], vy [m/s], heading [rad])`` at time t [s] (floats)."""
        th = self._theta(t)
        x, y = self._curve(th, math.sin, math.cos)
        dx, dy = self._tangent(th, math.sin, math.cos)
        n = math.hypot(dx, dy)
        if n < 1e-12:   # the cardioid's cusp: take the direction just after it
            dx, dy = self._tangent(th + 1e-6, math.sin, math.cos)
            n = math.hypot(dx, dy)
        ux, uy = dx / n, dy / n
        R = self.radius_m
        return (self._cx + R * x, self._cy + R * y, self.speed_mps * ux, self.speed_mps * uy,
                math.atan2(uy, ux))

    def position(self, t: float) -> np.ndarray:
        """AGV position (x, y) [m] at time t [s], world ENU."""
        return np.array(self.state(t)[:2])

    def tangent(self, t: float) -> np.ndarray:
        """Unit tangent (x, y) of the path at time t."""
        h = self.state(t)[4]
        return np.array([math.cos(h), math.sin(h)])

    def velocity(self, t: float) -> np.ndarray:
        """AGV velocity (vx, vy) [m/s] at time t [s]."""
        return np.array(self.state(t)[2:4])

    def heading(self, t: float) -> float:
        """Yaw of the direction of travel [rad] (ENU, from +x towards +y)."""
        return self.state(t)[4]

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Positions (N, 2) [m] at times t (N,) [s] (for plots)."""
        return np.array([self.state(ti)[:2] for ti in np.ravel(t)])

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(radius_m={self.radius_m:g}, speed_mps={self.speed_mps:g}, "
                f"center_m=({self.center_m[0]:g}, {self.center_m[1]:g}), phase={self.phase:g})")


class Circle(Trajectory):
    """``c(th) = (cos th, sin th)``, scaled by R."""

    name = "circle"

    @staticmethod
    def _curve(th, sin, cos):
        return cos(th), sin(th)

    @staticmethod
    def _tangent(th, sin, cos):
        return -sin(th), cos(th)


class Cardioid(Trajectory):
    """Polar ``r(th) = 1 - cos th``, scaled by R (cusp at the origin)."""

    name = "cardioid"

    @staticmethod
    def _curve(th, sin, cos):
        r = 1.0 - cos(th)
        return r * cos(th), r * sin(th)

    @staticmethod
    def _tangent(th, sin, cos):
        r, dr = 1.0 - cos(th), sin(th)
        return dr * cos(th) - r * sin(th), dr * sin(th) + r * cos(th)


class Lemniscate(Trajectory):
    """Bernoulli's lemniscate ``(cos th, sin th cos th) / (1 + sin^2 th)``, scaled by R."""

    name = "lemniscate"

    @staticmethod
    def _curve(th, sin, cos):
        s, c = sin(th), cos(th)
        d = 1.0 + s * s
        return c / d, s * c / d

    @staticmethod
    def _tangent(th, sin, cos):
        s, c = sin(th), cos(th)
        d = 1.0 + s * s
        dd = 2.0 * s * c
        dx = (-s * d - c * dd) / (d * d)
        dy = ((c * c - s * s) * d - s * c * dd) / (d * d)
        return dx, dy


#: name -> class
TRAJECTORIES: dict[str, type[Trajectory]] = {c.name: c for c in (Circle, Cardioid, Lemniscate)}


def make_trajectory(name: str, radius_m: float = 1.0, speed_mps: float = 0.5, **kw) -> Trajectory:
    """A path by name (``circle``, ``cardioid``, ``lemniscate``)."""
    if isinstance(name, Trajectory):
        return name
    try:
        cls = TRAJECTORIES[name]
    except KeyError:
        raise ValueError(f"unknown trajectory '{name}'; choose one of "
                         f"{', '.join(TRAJECTORIES)}") from None
    return cls(radius_m=radius_m, speed_mps=speed_mps, **kw)
