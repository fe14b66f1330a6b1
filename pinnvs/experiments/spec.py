"""One experiment as a frozen, hashable spec with a stable key.

An :class:`ExperimentSpec` names everything that decides a result of Section VI: the AGV's path
(trajectory, radius, speed), the flight (altitude, duration, camera, effects preset, the
camera's focal error, seed), the controller and the model it uses, and the model's data set
(skewness ``epsilon = N_r / N_p``, ``N_p + N_r``, the Gazebo share of ``D``). Its
:meth:`~ExperimentSpec.key` is the SHA-256 of its canonical JSON together with a hash of the
``pinnvs`` source (:func:`code_hash`): a result is reused only for the same spec *and* the same
code (the modules that only read results, :data:`NOT_IN_RESULTS`, are not part of it).

The spec also names its **reference** (``"pid"`` or ``"nmpc"``): the run whose DTW the %DTW
divides by. The reference of a spec is the same flight (path, effects, camera, seed) flown by
that controller on the *nominal* model (:meth:`ExperimentSpec.reference_spec`): Table II
divides by the image PID, Tables IV-VII by the NMPC on the nominal model, as the paper says.

>>> s = ExperimentSpec(trajectory="circle", radius_m=2.0, controller="nmpc", model="pinn",
...                    reference="nmpc")
>>> s.reference_spec().model, s.reference_spec().controller
('nominal', 'nmpc')
>>> s == ExperimentSpec.from_dict(s.to_dict()) and hash(s) == hash(s.replace())
True
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from ..effects.presets import REAL_VEHICLE

__all__ = ["ExperimentSpec", "SpecError", "CONTROLLERS", "MODELS", "LEARNED_MODELS",
           "ESTIMATORS", "CAMERAS", "code_hash", "package_hash", "NOT_IN_RESULTS"]

#: controllers a spec may name: the image PID (``pinnvs.control.pid``) and the NMPC
CONTROLLERS = ("pid", "nmpc")
#: models: the nominal ADVS model and the learned ones (``pinnvs.learn``)
LEARNED_MODELS = ("pinn", "knode", "gp", "datadriven")
MODELS = ("nominal",) + LEARNED_MODELS
#: the state estimator in the loop: perfect, white errors, or EKF-like wandering errors
#: (:class:`pinnvs.sim.plant.EstimatorNoise`)
ESTIMATORS = ("perfect", "typical", "ekf_like")
CAMERAS = ("projected", "rendered")


class SpecError(ValueError):
    """An experiment spec with an invalid field (the message names it and its unit)."""


def _effects_presets() -> tuple[str, ...]:
    from ..effects.presets import PRESETS
    return ("none",) + tuple(sorted(PRESETS))


#: modules of ``pinnvs`` that read results and never make one (the command line, the tables
#: from the store): left out of :func:`code_hash`, so that a change to how a table is judged
#: keeps the hours of flights it judges. ``tests/test_experiments_spec.py`` checks that a
#: flight, a sweep and Fig. 7's search import none of them.
NOT_IN_RESULTS = ("__main__.py", "cli.py", "experiments/cli.py", "experiments/results.py")


@functools.lru_cache(maxsize=1)
def code_hash() -> str:
    """SHA-256 over every ``*.py`` file of the ``pinnvs`` package (paths and bytes, sorted)
    but those of :data:`NOT_IN_RESULTS` (:func:`package_hash` of this package).

    Computed once per process: a result is cached for the code that made it.
    """
    return package_hash(Path(__file__).resolve().parents[1])


def package_hash(root: Path) -> str:
    """SHA-256 over the ``*.py`` files under ``root`` (a copy of the ``pinnvs`` package):
    each file's path relative to ``root`` and its bytes, in sorted order, leaving out
    :data:`NOT_IN_RESULTS` and ``__pycache__``."""
    root = Path(root)
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        if "__pycache__" in p.parts or p.relative_to(root).as_posix() in NOT_IN_RESULTS:
            continue
        h.update(p.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


@dataclass(frozen=True)
class ExperimentSpec:
    """Everything that decides one result (see the module docstring).

    Attributes:
        trajectory: the AGV's path, ``circle``, ``cardioid`` or ``lemniscate``.
        radius_m: the path's radius [m] (> 0).
        speed_mps: the AGV's constant path speed [m/s] (> 0).
        altitude_m: the tracking altitude [m] (> 0; the paper's 4 m).
        duration_s: flight length [s] (> 0).
        controller: ``"pid"`` (the image PID) or ``"nmpc"`` (the monotonically weighted NMPC).
        model: ``"nominal"`` or a learned model (``pinn``, ``knode``, ``gp``, ``datadriven``);
            the PID uses no model (``nominal`` only).
        epsilon: data skewness ``N_r / N_p`` in (0, 1] (learned models only).
        n_total: ``N_p + N_r`` (learned models only; >= 2).
        gazebo_fraction: share of the real-data set ``D`` flown with the ``gazebo`` preset,
            ``N_r,Gazebo / (N_r,Gazebo + N_r,Exp)`` in [0, 1] (Table VII's 10/90 is 0.1; the
            paper's standard configuration).
        focal_scale: the flight camera's true focal length over the nominal one (> 0;
            1 = calibrated). Added as a ``camera_focal`` effect on top of ``effects``.
        effects: the effects preset of the flight (``none``, ``real``, ``gazebo``).
        vehicle: the preset's airframe: its properties drawn from this vehicle seed
            (:func:`pinnvs.effects.presets.preset`; default
            :data:`~pinnvs.effects.presets.REAL_VEHICLE`, the vehicle whose flights make the
            learned models' D), only the wind drawn from ``seed``; None: every flight its own
            vehicle, drawn from ``seed``.
        estimator: ``perfect``, ``typical`` (white errors) or ``ekf_like`` (wandering errors).
        camera: ``projected`` (the pinhole model) or ``rendered`` (MuJoCo + ArUco).
        reference: the controller of the reference run, on the nominal model (``pid``/``nmpc``).
        seed: seeds the flight (effects' draws, noise) and the model's training (>= 0).
        quick: quick-mode model and data sizes (CI); full size when False.
    """

    trajectory: str = "lemniscate"
    radius_m: float = 1.0
    speed_mps: float = 0.5
    altitude_m: float = 4.0
    duration_s: float = 30.0
    controller: str = "pid"
    model: str = "nominal"
    epsilon: float = 1.0
    n_total: int = 4000
    gazebo_fraction: float = 0.1
    focal_scale: float = 1.0
    effects: str = "real"
    vehicle: int | None = REAL_VEHICLE
    estimator: str = "ekf_like"
    camera: str = "projected"
    reference: str = "pid"
    seed: int = 0
    quick: bool = False

    def __post_init__(self) -> None:
        from ..sim.trajectories import TRAJECTORIES

        def bad(name: str, what: str) -> SpecError:
            return SpecError(f"experiment spec: {name} {what}, got {getattr(self, name)!r}")

        def number(name: str) -> float:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise bad(name, "must be a finite number")
            object.__setattr__(self, name, float(v))
            return float(v)

        if self.trajectory not in TRAJECTORIES:
            raise bad("trajectory", f"must be one of {', '.join(TRAJECTORIES)}")
        for name, unit in (("radius_m", "m"), ("speed_mps", "m/s"), ("altitude_m", "m"),
                           ("duration_s", "s"), ("focal_scale", "-")):
            if not number(name) > 0:
                raise bad(name, f"[{unit}] must be > 0")
        if self.controller not in CONTROLLERS:
            raise bad("controller", f"must be one of {', '.join(CONTROLLERS)}")
        if self.model not in MODELS:
            raise bad("model", f"must be one of {', '.join(MODELS)}")
        if self.controller == "pid" and self.model != "nominal":
            raise bad("model", "must be 'nominal' with the PID controller (it uses no model)")
        if not 0.0 < number("epsilon") <= 1.0:
            raise bad("epsilon", "(N_r / N_p) must be in (0, 1]")
        if isinstance(self.n_total, bool) or not isinstance(self.n_total, int) \
                or self.n_total < 2:
            raise bad("n_total", "(N_p + N_r) must be an integer >= 2")
        if not 0.0 <= number("gazebo_fraction") <= 1.0:
            raise bad("gazebo_fraction", "(N_r,Gazebo / N_r) must be in [0, 1]")
        presets = _effects_presets()
        if self.effects not in presets:
            raise bad("effects", f"must be one of {', '.join(presets)}")
        if self.vehicle is not None and (isinstance(self.vehicle, bool) or not isinstance(
                self.vehicle, int) or self.vehicle < 0):
            raise bad("vehicle", "must be None or an integer >= 0 (a vehicle's seed)")
        if self.estimator not in ESTIMATORS:
            raise bad("estimator", f"must be one of {', '.join(ESTIMATORS)}")
        if self.camera not in CAMERAS:
            raise bad("camera", f"must be one of {', '.join(CAMERAS)}")
        if self.reference not in CONTROLLERS:
            raise bad("reference", f"must be one of {', '.join(CONTROLLERS)}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise bad("seed", "must be an integer >= 0")
        if not isinstance(self.quick, bool):
            raise bad("quick", "must be True or False")
        if self.model == "nominal":
            # the data-set fields mean nothing without a learned model: one canonical value,
            # so that equal flights have equal keys
            for f in ("epsilon", "n_total", "gazebo_fraction"):
                object.__setattr__(self, f, _DEFAULTS[f])

    # -- identity ------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ExperimentSpec":
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise SpecError(f"experiment spec: unknown field(s) {', '.join(sorted(unknown))}")
        return cls(**d)

    def canonical_json(self) -> str:
        """Sorted keys, no spaces, floats in Python's shortest round-trip form."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))

    def spec_hash(self) -> str:
        """SHA-256 of :meth:`canonical_json` (the spec alone, without the code)."""
        return hashlib.sha256(self.canonical_json().encode()).hexdigest()

    def key(self, code: str | None = None) -> str:
        """The store's key: SHA-256 of the canonical JSON and the code hash (hex, 64 chars)."""
        code = code_hash() if code is None else code
        return hashlib.sha256((self.canonical_json() + "\n" + code).encode()).hexdigest()

    def replace(self, **changes) -> "ExperimentSpec":
        return dataclasses.replace(self, **changes)

    def reference_spec(self) -> "ExperimentSpec":
        """The run this spec's %DTW divides by: the same flight, ``reference`` controller,
        nominal model (its own reference is itself)."""
        return self.replace(controller=self.reference, model="nominal")

    @property
    def is_reference(self) -> bool:
        return self.reference_spec() == self

    def label(self) -> str:
        """A short human-readable name (progress bars, tables)."""
        m = self.controller if self.model == "nominal" else f"{self.model}-{self.controller}"
        extra = "" if self.model == "nominal" else f" eps={self.epsilon:g} N={self.n_total}"
        return (f"{m} {self.trajectory} r={self.radius_m:g} v={self.speed_mps:g}{extra} "
                f"f*{self.focal_scale:g} seed={self.seed}")


_DEFAULTS = {f.name: f.default for f in fields(ExperimentSpec)}
