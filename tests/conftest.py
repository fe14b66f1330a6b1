"""Shared pytest configuration: headless MuJoCo, quick mode, fixed seeds."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("PINNVS_QUICK", "1")
