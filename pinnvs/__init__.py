"""pinnvs: PINN augmented-dynamics visual servoing of multirotors, reproduced.

Subpackages and modules, in the order of the book: ``params`` (Table I), ``frames``,
``nominal`` (Eq. 4), ``camera`` (Eqs. 5-7), ``augmented`` (Eqs. 8-15), ``effects`` (physical
effects), ``sim`` (MuJoCo simulator), ``control``, ``logs`` (flight-log schema),
``diagnose`` (model against measurement), ``px4`` (PX4 interface stub).
"""
import os as _os

# MuJoCo picks its GL backend when first imported: headless EGL unless the user chose one.
_os.environ.setdefault("MUJOCO_GL", "egl")
_os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

__version__ = "0.1.0"
