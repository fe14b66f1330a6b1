"""The contract every physical effect follows: injected by the simulator, fitted by diagnosis.

An effect is one named physical term with documented physics, units and parameters. The
simulator (``pinnvs.sim``) calls the *injection* hooks below during the physics (see each
hook) or at each camera frame; the diagnosis (``pinnvs.diagnose``) calls the *fitting* side,
which sees only what a flight log holds. The simulator passes an effect the truth state; a controller or a model never
sees an effect object or its parameters (only what a real vehicle could measure crosses).

Injection hooks (defaults do nothing, so an effect overrides only what it touches):

* :meth:`Effect.wrench` -> ``(force_world [N], torque_body [N m])`` added to the rigid body,
  evaluated on the truth at the start of each *effect hold* (the 250 Hz inner-loop period,
  4 ms; ``Plant.effect_hold_s``) and held over it (zero-order hold: drag, wind, disturbances
  change far slower than that);
* :meth:`Effect.actuate` -> the rotor thrusts actually produced from the commanded ones
  (motor lag, thrust scale, propeller asymmetry ...), called every physics step (``dt``) so
  that actuator dynamics stay exactly discretised. Effects chain in order: each gets the
  previous effect's output as its command, and as ``thrust_prev_N`` *its own* output of the
  previous step (its state; hover thrust at the start), not the chain's final thrust. The
  truth ``s`` it gets is that of the start of the hold;
* :meth:`Effect.camera` -> the true camera (focal length, mounting rotation) that the
  simulator projects with, while the log's sidecar keeps the nominal one;
* :meth:`Effect.corrupt_pixels` -> measured pixels from true ones (noise, latency, dropouts).

Fitting side (see ``pinnvs.diagnose``): :meth:`Effect.regressors` returns named physical
regressors computed from a log, and :meth:`Effect.from_fit` builds the effect back from
fitted coefficients, so that "add the effect to the model" uses the same formula that the
simulator injected.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

__all__ = ["TruthState", "CameraTruth", "Effect", "REGISTRY", "register", "make_effect",
           "parse_effect_spec"]


@dataclass
class TruthState:
    """What the simulator knows at one physics step (world ENU, body FLU, SI units).

    Attributes:
        t: time [s].
        p_world: position [m], (3,).
        v_world: velocity [m/s], (3,).
        R_world_body: rotation body->world, (3, 3).
        w_body: angular rate [rad/s], (3,).
        rotor_thrust_N: thrust each rotor currently produces [N], (4,).
        thrust_cmd_N: collective thrust commanded [N].
        height_agl_m: height of the body origin above the surface straight beneath it (the
            ground, or the AGV's deck when over it) [m].
        dt: physics step [s].
    """

    t: float
    p_world: np.ndarray
    v_world: np.ndarray
    R_world_body: np.ndarray
    w_body: np.ndarray
    rotor_thrust_N: np.ndarray
    thrust_cmd_N: float
    height_agl_m: float
    dt: float

    @property
    def v_body(self) -> np.ndarray:
        """Velocity in the body frame [m/s]."""
        return self.R_world_body.T @ self.v_world


@dataclass
class CameraTruth:
    """The camera the simulator really projects with.

    Attributes:
        f_px: focal length [px].
        R_body_cam: rotation camera->body, (3, 3) (nominal: looking down, image x along
            body -y ... as defined by ``pinnvs.camera``).
        t_body_cam_m: camera position in the body frame [m], (3,).
    """

    f_px: float
    R_body_cam: np.ndarray
    t_body_cam_m: np.ndarray = field(default_factory=lambda: np.zeros(3))


class Effect:
    """Base class of every physical effect (see the module docstring for the contract).

    Subclasses are dataclasses whose fields are the effect's parameters, each with its unit in
    the field's ``metadata={"unit": ...}``; they set ``name`` (the catalog name) and
    ``channel`` ("translational", "rotational", "actuator", "camera").
    """

    name: ClassVar[str] = "effect"
    channel: ClassVar[str] = "translational"
    #: Fitting side (added by the effects catalog; defaults mean "not fittable").
    #: typical magnitude of each fitted coefficient, used to decide whether a flight can
    #: excite the effect at all ("the data cannot tell").
    typical: ClassVar[dict[str, float]] = {}
    #: units of each fitted coefficient.
    coef_units: ClassVar[dict[str, str]] = {}
    #: what a log must hold for the fit: "image" (pixel columns), "target" (tx ty tz).
    requires: ClassVar[tuple[str, ...]] = ()
    #: a flight that would excite the effect, said when the data cannot tell.
    excited_by: ClassVar[str] = ""
    #: fitted coefficients that physics keeps >= 0 (a drag coefficient, a time constant).
    nonnegative: ClassVar[tuple[str, ...]] = ()
    #: other catalog effects that this one produces as a by-product (wind acts through drag).
    implies: ClassVar[tuple[str, ...]] = ()
    #: a flight that would determine the terms this effect shares with those it implies,
    #: said when they are undetermined (default: :attr:`excited_by`).
    undetermined_hint: ClassVar[str] = ""
    #: profile parameters -> (low, high) search range: parameters that enter the regressors
    #: nonlinearly (``regressors(sig, **profile)``), found by a 1-D search in diagnosis
    #: (motor lag's time constant); empty for a linear-in-parameters effect.
    profile: ClassVar[dict[str, tuple[float, float]]] = {}
    #: regressor terms whose coefficient is fixed (not fitted), with their value.
    fixed: ClassVar[dict[str, float]] = {}

    # -- physical bounds of a fit -------------------------------------------------------------
    @classmethod
    def bounds(cls, sig: Any) -> dict[str, tuple[float, float]]:
        """Physical bounds ``name -> (low, high)`` of fitted coefficients and derived
        parameters (in their units), for the vehicle the log's sidecar describes (``sig``: a
        :class:`pinnvs.effects.signals.Signals`: its ``mass_kg``, ``g``, ``arm_length_m``).
        A fit outside them is not a finding of this effect: it is evidence of something the
        catalog lacks. Empty: no bounds declared."""
        return {}

    @classmethod
    def violations(cls, params: dict[str, float], sig: Any) -> list[str]:
        """Why a fit with ``params`` (coefficients and derived parameters) is not this effect
        on the flight ``sig`` (the fitted intervals): each parameter outside
        :meth:`bounds`, and, for effects with a domain (ground effect), a fit whose data lie
        outside it. Empty: the fit is physical."""
        out = []
        for k, (lo, hi) in cls.bounds(sig).items():
            v = params.get(k)
            if v is None:
                continue
            if not (np.isfinite(v) and lo <= v <= hi):
                unit = cls.coef_units.get(k, "")
                out.append(f"{k} = {v:.4g}{(' ' + unit) if unit not in ('', '-') else ''} "
                           f"outside [{lo:.4g}, {hi:.4g}]")
        return out

    # -- injection -------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> None:
        """Called once when a flight starts (draw any random state here, from ``rng``)."""

    def wrench(self, s: TruthState, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Extra force in the world frame [N] and torque in the body frame [N m]."""
        return np.zeros(3), np.zeros(3)

    def actuate(self, thrust_cmd_N: np.ndarray, thrust_prev_N: np.ndarray, dt: float,
                s: TruthState) -> np.ndarray:
        """Rotor thrusts produced [N], (4,), from the commanded ones and the previous ones."""
        return thrust_cmd_N

    def camera(self, cam: CameraTruth) -> CameraTruth:
        """The true camera, given the nominal one."""
        return cam

    def corrupt_pixels(self, uv_px: np.ndarray, t: float, rng: np.random.Generator
                       ) -> np.ndarray | None:
        """Measured pixels (4, 2) [px] from true ones; ``None`` drops the frame."""
        return uv_px

    # -- fitting ------------------------------------------------------------------------
    @classmethod
    def regressors(cls, sig: Any) -> dict[str, dict[str, np.ndarray]]:
        """Physical regressors on a log: coefficient name -> {channel: array}.

        ``sig`` is a :class:`pinnvs.effects.signals.Signals`; each array is what one unit of
        the coefficient adds in that channel (``"accel_world"`` [m/s^2] (N, 3),
        ``"alpha_body"`` [rad/s^2] (N, 3), ``"pixel"`` [px] (N, 2)). Empty: not fittable.
        """
        return {}

    @classmethod
    def from_fit(cls, coef: dict[str, float], fitted: dict[str, dict[str, float]] | None = None
                 ) -> "Effect":
        """The effect with parameters from fitted coefficients (``fitted``: other effects'
        coefficients, for effects whose parameters need them, e.g. wind needs the drag)."""
        raise NotImplementedError(f"effect '{cls.name}' cannot be built from a fit")

    @classmethod
    def fittable(cls) -> bool:
        return cls.regressors.__func__ is not Effect.regressors.__func__  # type: ignore[attr-defined]

    # -- description -----------------------------------------------------------------------
    def params(self) -> dict[str, float]:
        """Parameters by name (floats; vectors are flattened as name_x, name_y, ...)."""
        out: dict[str, float] = {}
        for f in fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if np.ndim(v) == 0:
                out[f.name] = float(v)
            else:
                for axis, vi in zip("xyz", np.ravel(v)):
                    out[f"{f.name}_{axis}"] = float(vi)
        return out

    def units(self) -> dict[str, str]:
        return {f.name: f.metadata.get("unit", "-") for f in fields(self)}  # type: ignore

    def __str__(self) -> str:
        ps = ", ".join(f"{k}={v:g}" for k, v in self.params().items())
        return f"{self.name}({ps})"


#: catalog name -> effect class (filled by :func:`register`).
REGISTRY: dict[str, type[Effect]] = {}


def register(cls: type[Effect]) -> type[Effect]:
    """Class decorator adding an effect to the catalog under ``cls.name``."""
    if cls.name in REGISTRY and REGISTRY[cls.name] is not cls:
        raise ValueError(f"effect name '{cls.name}' registered twice")
    REGISTRY[cls.name] = cls
    return cls


def make_effect(name: str, **params: Any) -> Effect:
    """An effect from the catalog by name, with parameters (defaults for the rest)."""
    if name not in REGISTRY:
        raise KeyError(f"unknown effect '{name}'; the catalog has: {', '.join(sorted(REGISTRY))}")
    return REGISTRY[name](**params)


def parse_effect_spec(spec: str) -> Effect:
    """``"wind:vx=2,vy=-1"`` -> ``Wind(vx=2.0, vy=-1.0)`` (the command line's syntax)."""
    name, _, rest = spec.partition(":")
    kwargs: dict[str, Any] = {}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            raise ValueError(f"effect parameter '{item}' in '{spec}' must be written key=value")
        try:
            kwargs[key.strip()] = float(value)
        except ValueError:
            raise ValueError(f"effect parameter '{key}' in '{spec}' must be a number, "
                             f"got '{value}'") from None
    return make_effect(name.strip(), **kwargs)
