"""Model against measurement: compare, see where it fails, name the missing effect, add it.

* :func:`prepare` (:mod:`.data`): a log -> interval signals, measured accelerations, noise floors;
* :mod:`.compare`: one- and multi-step errors, per phase and per regime;
* :func:`diagnose` (:mod:`.explain`): explain the residual with the effects catalog, add the
  significant effects, errors before and after on the held-out last 30 % (in named phases,
  see its docstring; the selection's machinery in :mod:`.selection`);
* :mod:`.models`: the model interface (:class:`Model`), :class:`NominalModel`,
  :class:`AugmentedModel`;
* :mod:`.achievable`: were the logged commands achievable (rotor thrusts in [0, f_max])?
* :mod:`.verdict`: explained, partly unexplained, or not explained by the catalog.

The simulated flights with hidden effects that the tests and chapter 10 diagnose are
experiments, not diagnosis: :mod:`pinnvs.experiments.hidden` and
:mod:`pinnvs.experiments.excite`.

Logs from elsewhere: a PX4 ULog is read by :mod:`pinnvs.px4.ulog` (``diagnose flight.ulg``).
"""
from .compare import error_by_phase, error_by_regime, residuals, rollout_errors  # noqa: F401
from .data import LogData, prepare  # noqa: F401
from .explain import DEFAULT_LIBRARY, Diagnosis, Finding, diagnose  # noqa: F401
from .models import AugmentedModel, FittedEffect, Model, NominalModel  # noqa: F401

__all__ = ["prepare", "LogData", "diagnose", "Diagnosis", "Finding", "DEFAULT_LIBRARY",
           "residuals", "error_by_phase", "error_by_regime", "rollout_errors", "Model",
           "NominalModel", "AugmentedModel", "FittedEffect"]
