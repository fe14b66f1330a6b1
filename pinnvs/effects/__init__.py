"""Physical effects: each one named object that the simulator injects and the diagnosis fits.

See :mod:`pinnvs.effects.base` for the contract, :mod:`pinnvs.effects.catalog` for every
effect's formula and units, :mod:`pinnvs.effects.presets` for the ``gazebo`` and ``real``
presets (both simulated).
"""
from .base import (REGISTRY, CameraTruth, Effect, TruthState, make_effect,  # noqa: F401
                   parse_effect_spec, register)
from .catalog import *  # noqa: F401,F403
from .catalog import __all__ as _catalog_all
from .presets import PRESETS, parse_preset_spec, preset  # noqa: F401
from .signals import CHANNELS, Signals  # noqa: F401

__all__ = ["REGISTRY", "CameraTruth", "Effect", "TruthState", "make_effect",
           "parse_effect_spec", "register", "PRESETS", "preset", "Signals", "CHANNELS",
           "effects_from_specs", *_catalog_all]


def effects_from_specs(specs, rng=0) -> list[Effect]:
    """Command-line effect specs (``"wind:vx=2"``, or a preset name) -> effects."""
    import numpy as np
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    out: list[Effect] = []
    for spec in specs or ():
        if isinstance(spec, Effect):
            out.append(spec)
        elif parse_preset_spec(spec) is not None:
            name, vehicle = parse_preset_spec(spec)
            out.extend(preset(name, gen, vehicle=vehicle))
        else:
            out.append(parse_effect_spec(spec))
    return out
