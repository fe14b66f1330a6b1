"""Learned discrete-time ADVS models (Sections II, III-B, V): one contract, trained in torch,
evaluated unchanged in CasADi. See :mod:`pinnvs.learn.base` for the contract.

* :mod:`~pinnvs.learn.base` -- the contract and the nominal flow map;
* :mod:`~pinnvs.learn.mlp` -- the tanh network, written once on the backend shim;
* :mod:`~pinnvs.learn.flow` -- the PINN and the data-driven net of [24];
* :mod:`~pinnvs.learn.knode` -- KNODE [25]; :mod:`~pinnvs.learn.gp` -- the GP residual [26];
* :mod:`~pinnvs.learn.train` -- full-batch L-BFGS; :mod:`~pinnvs.learn.learned` -- save / load
  with hashes; :mod:`~pinnvs.learn.scoring` -- one-step loss and open-loop errors;
* :mod:`~pinnvs.learn.data` -- the data sets P and D; :mod:`~pinnvs.learn.synthetic` -- sets
  with a known truth (tests, benchmarks).
"""
from .base import DiscreteModel, NominalADVSModel
from .flow import PINN, DataDrivenNet, PINNConfig
from .gp import GPConfig, GPModel
from .knode import KNODE, KNODEConfig
from .learned import LearnedModel, StaleModelError

__all__ = ["DiscreteModel", "NominalADVSModel", "LearnedModel", "StaleModelError", "PINN",
           "PINNConfig", "DataDrivenNet", "KNODE", "KNODEConfig", "GPModel", "GPConfig"]
