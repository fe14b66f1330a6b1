"""Were the logged commands achievable? The logged wrench mixed into rotor thrusts.

A log's ``thrust`` and ``mx my mz`` are what the controller *asked* for. Mixed into the four
rotor thrusts through the vehicle's allocation (:func:`pinnvs.rotors.allocation_matrix_inverse`,
the sidecar's ``arm_length`` and ``yaw_moment_coeff``, else Table I's), a command may ask a
rotor for a negative thrust or for more than its maximum ``f_max`` (the sidecar's
``max_rotor_thrust``, else :data:`DEFAULT_THRUST_TO_WEIGHT` times the weight over four
rotors: a stated default). No rotor produces that: the wrench applied differs from the one
logged, by an amount no effect of the catalog models, and every effect fitted there would
fit the shortfall (the issue this module exists for: a ground effect of a 2.4 m rotor and a
38 % thrust loss "found" on a log whose commands saturated in 7.5 % of the samples).

The diagnosis does not fit saturation as an effect: it leaves the saturated intervals out of
the fit and of the held-out test, with a margin of half a smoothing window before each (the
smoothed residual spreads a sample over the window) and half a window plus
:data:`SATURATION_SETTLE_S` after it (the rotors' speeds recover from a saturation within a
few motor time constants), and says so.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..effects.signals import Signals

__all__ = ["DEFAULT_THRUST_TO_WEIGHT", "SATURATION_SETTLE_S", "SATURATION_TOL", "Commands",
           "check_commands"]

#: f_max when the sidecar has no ``max_rotor_thrust``: thrust-to-weight 2 (a typical
#: multirotor's 1.8-2.5), i.e. ``f_max = 2 m g / 4`` [N]
DEFAULT_THRUST_TO_WEIGHT = 2.0
#: time after a saturated sample that is also left out [s]: five time constants of a 60 ms
#: motor (the rotor speeds recover from a saturation), the issue's 0.3 s after each edge
SATURATION_SETTLE_S = 0.3
#: a rotor is saturated below ``-tol`` or above ``f_max + tol``, ``tol`` this share of the
#: hover thrust per rotor (logged moments are means over the log interval)
SATURATION_TOL = 0.01


@dataclass
class Commands:
    """What the logged commands ask of the rotors, per log interval.

    Attributes:
        rotor_thrust_N: the logged wrench mixed into rotor thrusts [N], (N, 4).
        saturated: intervals with a rotor outside ``[0, f_max]``, (N,) bool.
        excluded: intervals left out of fit and test (saturated, with margins), (N,) bool.
        f_max_N: the rotor thrust limit used [N]; ``f_max_source``: ``"sidecar"`` or
            ``"default"`` (:data:`DEFAULT_THRUST_TO_WEIGHT`).
        settle_s: :data:`SATURATION_SETTLE_S`.
    """

    rotor_thrust_N: np.ndarray
    saturated: np.ndarray
    excluded: np.ndarray
    f_max_N: float
    f_max_source: str
    settle_s: float = SATURATION_SETTLE_S

    @property
    def saturated_share(self) -> float:
        return float(np.mean(self.saturated)) if len(self.saturated) else 0.0

    @property
    def excluded_share(self) -> float:
        return float(np.mean(self.excluded)) if len(self.excluded) else 0.0

    def summary(self) -> str:
        """One sentence for the report."""
        f = self.rotor_thrust_N
        src = ("the sidecar's max_rotor_thrust" if self.f_max_source == "sidecar" else
               f"a default of thrust-to-weight {DEFAULT_THRUST_TO_WEIGHT:g}: give the "
               f"sidecar's max_rotor_thrust [N]")
        if not self.saturated.any():
            return (f"commands: the logged wrench mixed into rotor thrusts stays within [0, "
                    f"{self.f_max_N:.3g}] N (f_max from {src}; rotors {f.min():.3g} to "
                    f"{f.max():.3g} N)")
        return (f"commands: the logged wrench mixed into rotor thrusts leaves [0, "
                f"{self.f_max_N:.3g}] N in {100 * self.saturated_share:.1f} % of the samples "
                f"(rotors {f.min():.3g} to {f.max():.3g} N; f_max from {src}): those samples "
                f"and {self.settle_s:g} s after each ({100 * self.excluded_share:.1f} % of the "
                f"log) are left out of the fit and the test; saturation is not fitted")

    def to_json(self) -> dict:
        f = self.rotor_thrust_N
        return {"saturated_share": self.saturated_share, "excluded_share": self.excluded_share,
                "f_max_N": float(self.f_max_N), "f_max_source": self.f_max_source,
                "rotor_min_N": float(f.min()) if f.size else None,
                "rotor_max_N": float(f.max()) if f.size else None,
                "settle_s": float(self.settle_s), "treatment": "left out of fit and test",
                "message": self.summary()}


def check_commands(sig: Signals, meta: dict, window: int) -> Commands:
    """Mix the logged wrench of every interval into rotor thrusts and flag those outside
    ``[0, f_max]`` (see the module docstring); ``window``: the smoothing window [samples]."""
    f = sig.rotor_thrust_N                                  # (N, 4) [N]
    hover = sig.mass_kg * sig.g / 4.0
    if "max_rotor_thrust" in meta:
        f_max, src = float(meta["max_rotor_thrust"]), "sidecar"
    else:
        f_max, src = DEFAULT_THRUST_TO_WEIGHT * hover, "default"
    tol = SATURATION_TOL * hover
    sat = np.any((f < -tol) | (f > f_max + tol), axis=1)
    n = len(sat)
    dt = float(np.median(sig.dt)) if n else 1.0
    before = window // 2
    after = window // 2 + int(np.ceil(SATURATION_SETTLE_S / dt))
    excl = np.zeros(n, dtype=bool)
    for k in np.flatnonzero(sat):
        excl[max(k - before, 0):k + after + 1] = True
    return Commands(rotor_thrust_N=f, saturated=sat, excluded=excl, f_max_N=f_max,
                    f_max_source=src)
