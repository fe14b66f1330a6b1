"""Closed-loop simulation speed: PID tracking flight, projected and rendered camera.

Prints the ratio of simulated to wall-clock time (target: >= 200x projected, >= 3x rendered,
ROADMAP) for the default set-up (physics 500 Hz; projected frames at 50 Hz, rendered at the
webcam's 30 frames/s) beside the first round's baseline (physics 1 kHz, frames at 50 Hz), the
speed-up between them, and the rendering + detection time per frame. Best of a few runs (the
machine is shared). Run: ``python -m benchmarks``.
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

    rows = [
        ("projected, no effects", 20.0, 3, dict(camera="projected"),
         dict(camera="projected", physics_hz=1000.0), 200.0),
        ("projected, 'real' preset", 20.0, 2, dict(camera="projected", effects="real"),
         dict(camera="projected", effects="real", physics_hz=1000.0), None),
        ("rendered, no effects", 4.0, 2, dict(camera="rendered"),
         dict(camera="rendered", physics_hz=1000.0, camera_hz=50.0), 3.0),
    ]
    print(f"   {'closed loop (PID, lemniscate)':32s} {'now':>9s} {'baseline':>9s} "
          f"{'speed-up':>8s}  target")
    for name, T, rep, now_kw, base_kw, target in rows:
        r_now = _ratio(T, rep, **now_kw)
        r_base = _ratio(T, rep, **base_kw)
        tgt = f">= {target:g}x" if target else ""
        print(f"   {name:32s} {r_now:8.1f}x {r_base:8.1f}x {r_now / r_base:7.2f}x  {tgt}",
              flush=True)
    print("   (now: physics 500 Hz, projected frames 50 Hz, rendered 30 frames/s; baseline: "
          "physics 1 kHz, frames 50 Hz; ratios = simulated / wall-clock time)")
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
