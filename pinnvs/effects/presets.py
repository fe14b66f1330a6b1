"""Presets: the two data sources of the paper's data set D (Section V-A), both simulated here.

The paper gathered D half in Gazebo and half on the real quadrotor. We have neither, so both
halves are flown in our MuJoCo simulator with different effects and magnitudes:

* ``"gazebo"``: what the paper says its Gazebo runs injected: a Gaussian disturbance N(0, 1)
  [N], a polynomial aerodynamic drag, propeller elasticity, asymmetric propeller voltages,
  and an uncalibrated camera (focal length error), plus a little corner noise;
* ``"real"``: what a real F450 would add on top of a clean model: rotor drag, parasitic
  drag, a light wind, motor lag, a thrust-coefficient error, a centre-of-mass offset,
  unequal rotors, a partly calibrated camera (focal error, mounting tilt, principal point),
  detection noise and image latency.

:func:`preset` draws each magnitude (and the wind's direction) from the ranges below with the
caller's generator, so that every flight of a data set sees a slightly different vehicle.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .base import Effect
from .catalog import (CameraFocal, CameraTilt, GaussianDisturbance, MotorLag,
                      PixelLatency, PixelNoise, PolynomialDrag, PrincipalPoint,
                      PropellerAsymmetry, PropellerElasticity, QuadraticDrag, ThrustScale,
                      TorqueBias, Wind)

__all__ = ["PRESETS", "preset"]


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _signed(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.choice([-1.0, 1.0]) * rng.uniform(lo, hi))


def _gazebo(rng: np.random.Generator) -> list[Effect]:
    return [
        GaussianDisturbance(sigma_force_N=1.0, sigma_torque_Nm=0.0, hold_s=0.02),
        PolynomialDrag(c1=_u(rng, 0.1, 0.3), c2=_u(rng, 0.02, 0.08), c3=_u(rng, 0.0, 0.02)),
        PropellerElasticity(e_per_N=_u(rng, 0.002, 0.008)),
        PropellerAsymmetry(*(float(d) for d in rng.uniform(-0.03, 0.03, 4))),
        CameraFocal(scale=_u(rng, 0.85, 1.15)),
        PixelNoise(sigma_px=0.3),
    ]


def _real(rng: np.random.Generator) -> list[Effect]:
    heading = _u(rng, -np.pi, np.pi)
    speed = _u(rng, 0.5, 2.0)
    k_xy = _u(rng, 0.2, 0.4)
    return [
        Wind(vx=speed * np.cos(heading), vy=speed * np.sin(heading), vz=0.0,
             k_xy=k_xy, k_z=_u(rng, 0.05, 0.15)),       # contains the rotor drag k_xy
        QuadraticDrag(c=_u(rng, 0.02, 0.06)),
        MotorLag(tau_s=_u(rng, 0.02, 0.05)),
        ThrustScale(scale=_u(rng, 0.93, 1.03)),
        TorqueBias(com_x_m=_signed(rng, 0.002, 0.008), com_y_m=_signed(rng, 0.0, 0.005)),
        PropellerAsymmetry(*(float(d) for d in rng.uniform(-0.02, 0.02, 4))),
        CameraFocal(scale=_u(rng, 0.95, 1.05)),
        CameraTilt(roll_rad=_signed(rng, 0.005, 0.03), pitch_rad=_signed(rng, 0.005, 0.03)),
        PrincipalPoint(cx_px=_signed(rng, 0.0, 3.0), cy_px=_signed(rng, 0.0, 3.0)),
        PixelNoise(sigma_px=_u(rng, 0.3, 1.0), dropout=0.02),
        PixelLatency(delay_s=_u(rng, 0.02, 0.06)),
    ]


#: preset name -> builder ``rng -> list[Effect]``.
PRESETS: dict[str, Callable[[np.random.Generator], list[Effect]]] = {
    "gazebo": _gazebo, "real": _real}


def preset(name: str, rng: np.random.Generator | int | None = 0) -> list[Effect]:
    """The effects of preset ``name`` with magnitudes drawn from ``rng`` (a seed or Generator).

    >>> [e.name for e in preset("gazebo", 0)][:2]
    ['gaussian_disturbance', 'polynomial_drag']
    """
    if name not in PRESETS:
        raise KeyError(f"unknown preset '{name}'; presets: {', '.join(sorted(PRESETS))}")
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    return PRESETS[name](rng)
