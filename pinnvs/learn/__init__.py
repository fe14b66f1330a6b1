"""Learned discrete-time ADVS models (Sections II, III-B, V): one contract, trained in torch,
evaluated unchanged in CasADi. See :mod:`pinnvs.learn.base` for the contract."""
from .base import DiscreteModel, NominalADVSModel

__all__ = ["DiscreteModel", "NominalADVSModel"]
