"""The MuJoCo simulator: a quadrotor following an ArUco-marked ground vehicle.

* :mod:`pinnvs.sim.mixer` -- quad-X geometry and mixing (PX4 order);
* :mod:`pinnvs.sim.trajectories` -- ground-vehicle paths (circle, cardioid, lemniscate);
* :mod:`pinnvs.sim.scene` -- the MJCF model (written here) and the marker texture;
* :mod:`pinnvs.sim.plant` -- :class:`~pinnvs.sim.plant.Plant`, the physics with the effect hooks;
* :mod:`pinnvs.sim.vision` -- projected and rendered (ArUco-detected) camera;
* :mod:`pinnvs.sim.runner` -- :func:`~pinnvs.sim.runner.fly`, the closed loop, writing a log;
* :mod:`pinnvs.sim.cli` -- ``python -m pinnvs simulate``.

Submodules are imported on use (MuJoCo rendering needs ``MUJOCO_GL`` set before import).
"""
