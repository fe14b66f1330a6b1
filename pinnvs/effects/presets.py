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
caller's generator, so that every flight of a data set sees a slightly different vehicle; or,
given ``vehicle=K``, the vehicle's own properties (drag, motor lag, thrust and torque errors,
propellers, camera, detection noise and latency) from the vehicle's seed ``K`` and only the
flight's environment (the wind's speed and heading, the Gazebo runs' disturbance) from the
caller's generator: one airframe flown many times, as the paper flew one F450. The spec
``"real:vehicle=0"`` names it (:func:`parse_preset_spec`).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .base import Effect
from .catalog import (CameraFocal, CameraTilt, GaussianDisturbance, MotorLag,
                      PixelLatency, PixelNoise, PolynomialDrag, PrincipalPoint,
                      PropellerAsymmetry, PropellerElasticity, QuadraticDrag, ThrustScale,
                      TorqueBias, Wind)

__all__ = ["PRESETS", "preset", "parse_preset_spec", "vehicle_rng", "REAL_VEHICLE"]

#: the seed of "the" real vehicle: the one airframe (and camera) that the learned models' data
#: set D flies and that the experiments fly (:class:`pinnvs.learn.data.TransitionConfig`,
#: :class:`pinnvs.experiments.spec.ExperimentSpec`), as the paper trained on and flew one F450
REAL_VEHICLE = 0


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _signed(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.choice([-1.0, 1.0]) * rng.uniform(lo, hi))


def _gazebo(rng: np.random.Generator, veh: np.random.Generator) -> list[Effect]:
    return [
        GaussianDisturbance(sigma_force_N=1.0, sigma_torque_Nm=0.0, hold_s=0.02),
        PolynomialDrag(c1=_u(veh, 0.1, 0.3), c2=_u(veh, 0.02, 0.08), c3=_u(veh, 0.0, 0.02)),
        PropellerElasticity(e_per_N=_u(veh, 0.002, 0.008)),
        PropellerAsymmetry(*(float(d) for d in veh.uniform(-0.03, 0.03, 4))),
        CameraFocal(scale=_u(veh, 0.85, 1.15)),
        PixelNoise(sigma_px=0.3),
    ]


def _real(rng: np.random.Generator, veh: np.random.Generator) -> list[Effect]:
    heading = _u(rng, -np.pi, np.pi)                    # the flight's wind
    speed = _u(rng, 0.5, 2.0)
    k_xy = _u(veh, 0.2, 0.4)                            # the vehicle from here on
    return [
        Wind(vx=speed * np.cos(heading), vy=speed * np.sin(heading), vz=0.0,
             k_xy=k_xy, k_z=_u(veh, 0.05, 0.15)),       # contains the rotor drag k_xy
        QuadraticDrag(c=_u(veh, 0.02, 0.06)),
        MotorLag(tau_s=_u(veh, 0.02, 0.05)),
        ThrustScale(scale=_u(veh, 0.93, 1.03)),
        TorqueBias(com_x_m=_signed(veh, 0.002, 0.008), com_y_m=_signed(veh, 0.0, 0.005)),
        PropellerAsymmetry(*(float(d) for d in veh.uniform(-0.02, 0.02, 4))),
        CameraFocal(scale=_u(veh, 0.95, 1.05)),
        CameraTilt(roll_rad=_signed(veh, 0.005, 0.03), pitch_rad=_signed(veh, 0.005, 0.03)),
        PrincipalPoint(cx_px=_signed(veh, 0.0, 3.0), cy_px=_signed(veh, 0.0, 3.0)),
        PixelNoise(sigma_px=_u(veh, 0.3, 1.0), dropout=0.02),
        PixelLatency(delay_s=_u(veh, 0.02, 0.06)),
    ]


#: preset name -> builder ``(rng, vehicle_rng) -> list[Effect]`` (the flight's environment
#: from ``rng``, the vehicle's properties from ``vehicle_rng``).
PRESETS: dict[str, Callable[[np.random.Generator, np.random.Generator], list[Effect]]] = {
    "gazebo": _gazebo, "real": _real}


def vehicle_rng(vehicle: int) -> np.random.Generator:
    """The generator of vehicle ``vehicle``'s properties (a seed >= 0)."""
    if isinstance(vehicle, bool) or not isinstance(vehicle, (int, np.integer)) or vehicle < 0:
        raise ValueError(f"vehicle must be an int >= 0 (a vehicle's seed), got {vehicle!r}")
    return np.random.default_rng([int(vehicle), 0x5645])          # "VE"


def preset(name: str, rng: np.random.Generator | int | None = 0,
           vehicle: int | None = None) -> list[Effect]:
    """The effects of preset ``name`` with magnitudes drawn from ``rng`` (a seed or Generator).

    Args:
        vehicle: None (every magnitude from ``rng``: each call its own vehicle), or a
            vehicle's seed: its properties from :func:`vehicle_rng`, the same on every call,
            and only the environment (wind, disturbance) from ``rng``.

    >>> [e.name for e in preset("gazebo", 0)][:2]
    ['gaussian_disturbance', 'polynomial_drag']
    >>> a, b = preset("real", 1, vehicle=0), preset("real", 2, vehicle=0)
    >>> a[0] == b[0], a[1:] == b[1:]     # another wind, the same airframe and camera
    (False, True)
    """
    if name not in PRESETS:
        raise KeyError(f"unknown preset '{name}'; presets: {', '.join(sorted(PRESETS))}")
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    return PRESETS[name](rng, rng if vehicle is None else vehicle_rng(vehicle))


def parse_preset_spec(spec: str) -> tuple[str, int | None] | None:
    """``"real"`` -> ``("real", None)``, ``"real:vehicle=3"`` -> ``("real", 3)``; None where
    ``spec`` does not name a preset. A preset's only option is ``vehicle``: anything else
    is an error that names it."""
    name, sep, rest = spec.partition(":")
    name = name.strip()
    if name not in PRESETS:
        return None
    if not sep:
        return name, None
    key, eq, val = rest.partition("=")
    if key.strip() != "vehicle" or not eq:
        raise ValueError(f"preset spec '{spec}': a preset takes only 'vehicle=K' "
                         f"(a vehicle's seed), got '{rest}'")
    try:
        k = int(val.strip())
    except ValueError:
        raise ValueError(f"preset spec '{spec}': vehicle must be an int >= 0, got "
                         f"'{val.strip()}'") from None
    vehicle_rng(k)
    return name, k
