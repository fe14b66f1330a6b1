"""The model interface of the diagnosis, the nominal model, and a model with effects added.

A diagnosis model maps :class:`~pinnvs.effects.signals.Signals` (state + held command, over
``N`` intervals) to the translational acceleration (world ENU, [m/s^2]) and the angular
acceleration (body FLU, [rad/s^2]), and optionally to the marker-centre pixel [px]. Anything
with that :meth:`Model.predict` plugs into :func:`pinnvs.diagnose.compare` and
:func:`pinnvs.diagnose.add` -- the learned models of later chapters (PINN, KNODE, GP) too.

:class:`NominalModel`'s rigid body is :func:`pinnvs.nominal.rigid_body_accelerations` (the
body-rate form of Eq. 4), with the nominal mass, inertia and g of the log's sidecar.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ..camera import project
from ..effects.base import REGISTRY, Effect
from ..effects.image_motion import predict_feature_accel
from ..effects.signals import Signals
from ..nominal import rigid_body_accelerations

__all__ = ["Model", "NominalModel", "AugmentedModel", "FittedEffect", "nominal_pixel"]


@runtime_checkable
class Model(Protocol):
    """What diagnosis needs of a model."""

    name: str

    def predict(self, sig: Signals) -> dict[str, np.ndarray]:
        """``{"accel_world": (N, 3), "alpha_body": (N, 3)[, "pixel": (N, 2)]}``."""
        ...


def rigid_body_accel(sig: Signals) -> tuple[np.ndarray, np.ndarray]:
    """The nominal rigid body on a log's intervals: ``a_world`` [m/s^2], ``alpha_body``
    [rad/s^2] by :func:`pinnvs.nominal.rigid_body_accelerations` (Eq. 4, body-rate form)."""
    return rigid_body_accelerations(sig.R_wb, sig.thrust_N, sig.moments_body, sig.w_body,
                                    mass_kg=sig.mass_kg, inertia_kgm2=sig.inertia_kgm2,
                                    g_mps2=sig.g)


def nominal_pixel(sig: Signals) -> np.ndarray | None:
    """Pinhole projection (:func:`pinnvs.camera.project`) of the target with the nominal
    camera, ``f (X/Z, Y/Z)`` [px] (N, 2)."""
    if sig.p_cam_m is None or sig.f_px is None:
        return None
    return project(sig.p_cam_m, sig.f_px)


class NominalModel:
    """The nominal model the sidecar describes (Eq. 4 and the nominal pinhole camera)."""

    name = "nominal"

    def predict(self, sig: Signals) -> dict[str, np.ndarray]:
        a, alpha = rigid_body_accel(sig)
        out = {"accel_world": a, "alpha_body": alpha}
        px = nominal_pixel(sig)
        if px is not None:
            out["pixel"] = px
        if sig.has_corners:
            out["pixel_accel"] = predict_feature_accel(sig)
        return out


@dataclass
class FittedEffect:
    """An effect's fitted coefficients, their bootstrap standard deviations and units."""

    name: str
    coef: dict[str, float]
    std: dict[str, float] = field(default_factory=dict)

    @property
    def cls(self) -> type[Effect]:
        return REGISTRY[self.name]

    def contribution(self, sig: Signals) -> dict[str, np.ndarray]:
        """What the effect adds in each channel, ``sum_c coef_c * regressor_c`` (profile
        parameters, such as a motor lag's ``tau_s``, go into the regressors; fixed terms keep
        their fixed coefficient)."""
        out: dict[str, np.ndarray] = {}
        cls = self.cls
        prof = {k: self.coef[k] for k in cls.profile if k in self.coef}
        for term, chans in cls.regressors(sig, **prof).items():
            c = cls.fixed[term] if term in cls.fixed else self.coef.get(term, 0.0)
            for ch, x in chans.items():
                out[ch] = out.get(ch, 0.0) + c * np.nan_to_num(x)
        return out


class AugmentedModel:
    """A base model with fitted effects added (the "add" step of diagnosis).

    >>> from pinnvs.diagnose.models import AugmentedModel, NominalModel, FittedEffect
    >>> m = AugmentedModel(NominalModel(), [FittedEffect("linear_drag", {"k_xy": 0.3})])
    >>> m.name
    'nominal + linear_drag'
    """

    def __init__(self, base: Model, effects: list[FittedEffect]):
        self.base = base
        self.effects = list(effects)
        self.name = " + ".join([base.name] + [e.name for e in self.effects])

    def predict(self, sig: Signals) -> dict[str, np.ndarray]:
        out = {k: np.array(v, dtype=float, copy=True) for k, v in self.base.predict(sig).items()}
        for fe in self.effects:
            for ch, x in fe.contribution(sig).items():
                if ch in out:
                    out[ch] = out[ch] + x
        return out
