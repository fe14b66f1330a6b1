"""Closed-loop simulation speed: PID tracking flight, projected and rendered camera.

Prints the ratio of simulated to wall-clock time (target: >= 200x projected, >= 3x rendered,
ROADMAP) and the rendering + detection time per frame. Run: ``python -m benchmarks``.
"""
from __future__ import annotations

import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")


def _ratio(duration_s: float, repeat: int = 3, **kw) -> float:
    from pinnvs.sim.runner import fly

    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fly(duration_s=duration_s, **kw)
        best = min(best, time.perf_counter() - t0)
    return duration_s / best


def main() -> None:
    from pinnvs.sim.plant import Plant
    from pinnvs.sim.trajectories import make_trajectory
    from pinnvs.sim.vision import RenderedCamera

    for hz in (1000.0, 500.0):
        r = _ratio(20.0, camera="projected", physics_hz=hz)
        print(f"   projected camera, physics {hz:.0f} Hz: {r:7.1f}x real time (target 200x)")
    r = _ratio(4.0, repeat=2, camera="rendered")
    print(f"   rendered camera (50 Hz frames), physics 1000 Hz: {r:5.2f}x real time (target 3x)")
    r = _ratio(4.0, repeat=2, camera="rendered", camera_hz=25.0)
    print(f"   rendered camera (25 Hz frames), physics 1000 Hz: {r:5.2f}x real time")
    p = Plant(agv_trajectory=make_trajectory("lemniscate"))
    cam = RenderedCamera(p)
    x, y = p.agv_trajectory.position(0.0)
    p.reset(p_world=(x, y, 4.0))
    cam.observe()
    n = 100
    t0 = time.perf_counter()
    for _ in range(n):
        p.render()
    t_render = (time.perf_counter() - t0) / n
    img = p.render()
    t0 = time.perf_counter()
    for _ in range(n):
        cam.detect(img)
    t_detect = (time.perf_counter() - t0) / n
    cam.close()
    print(f"   render {1e3 * t_render:.2f} ms/frame, ArUco detection {1e3 * t_detect:.2f} ms/frame "
          f"(320x240, EGL on the CPU, no shadows)")


if __name__ == "__main__":
    main()
