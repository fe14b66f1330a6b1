"""Controllers: the plug-in interface, the inner loops (attitude, rate) and the PID outer loops.

* :mod:`pinnvs.control.base` -- :class:`Observation` in, :class:`Command` out, :class:`Controller`;
* :mod:`pinnvs.control.attitude` -- the 250 Hz inner loop (PX4-like P on attitude, PI on rate);
* :mod:`pinnvs.control.pid` -- image-based PID tracking and landing (the paper's data flights);
* :mod:`pinnvs.control.design` -- the loops linearised and checked with python-control.
"""
from .base import Command, Controller, Observation
from .attitude import AttitudeController, AttitudeGains, RateController

__all__ = ["Command", "Controller", "Observation", "AttitudeController", "AttitudeGains",
           "RateController"]
