"""Closed-loop simulation speed: PID tracking flight, projected and rendered camera.

Prints the ratio of simulated to wall-clock time (target: >= 200x projected, >= 3x rendered,
ROADMAP, issue 4) for the default set-up (physics 500 Hz; projected frames at 50 Hz, rendered
at the webcam's 30 frames/s), side by side with the same flights flown by the simulator and
controllers as they were before the last speed work (``pinnvs/sim`` and ``pinnvs/control`` at git
revision :data:`BASELINE_REV`, the rest of the package as it is now), and the speed-up between
them; then the rendering + detection time per frame. Each figure is the best of a few runs,
each run in a fresh interpreter, "now" and "before" alternating (the machine is shared).
Without git (or that revision) only "now" is printed. Run: ``python -m benchmarks``.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

#: "before": the simulator and controllers as this session (F3, issue 4) found them
BASELINE_REV = "0e0ef38"
_ROOT = Path(__file__).resolve().parents[1]
_OWN = ("pinnvs/sim", "pinnvs/control")

#: (label, simulated seconds, runs, fly() keywords, target ratio)
ROWS = [
    ("projected, no effects", 20.0, 3, dict(camera="projected"), 200.0),
    ("projected, 'real' preset", 20.0, 2, dict(camera="projected", effects="real"), None),
    ("rendered, no effects", 4.0, 2, dict(camera="rendered"), 3.0),
]


def _ratio(duration_s: float, repeat: int = 3, **kw) -> float:
    """Simulated / wall-clock time of ``fly(duration_s, **kw)``, best of ``repeat``."""
    from pinnvs.sim.runner import fly

    fly(duration_s=0.2, **kw)    # imports, model cache, renderer start-up
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fly(duration_s=duration_s, **kw)
        best = min(best, time.perf_counter() - t0)
    return duration_s / best


def _baseline_tree(rev: str) -> Path | None:
    """A copy of ``pinnvs`` with :data:`_OWN` as at ``rev`` (None without git or ``rev``)."""
    git = shutil.which("git")
    if git is None or not (_ROOT / ".git").exists():
        return None

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([git, *args], cwd=_ROOT, capture_output=True)

    if run("cat-file", "-e", f"{rev}^{{commit}}").returncode != 0:
        return None
    tmp = Path(tempfile.mkdtemp(prefix="pinnvs-baseline-"))
    shutil.copytree(_ROOT / "pinnvs", tmp / "pinnvs",
                    ignore=shutil.ignore_patterns("__pycache__"))
    for own in _OWN:
        shutil.rmtree(tmp / own)
        listing = run("ls-tree", "-r", "--name-only", rev, "--", own)
        for path in listing.stdout.decode().split():
            out = tmp / path
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_bytes(run("show", f"{rev}:{path}").stdout)
    return tmp


def _ratio_in(tree: Path, row: int) -> float:
    """:func:`_ratio` of ``ROWS[row]`` in a fresh interpreter importing ``pinnvs`` from ``tree``."""
    code = ("import sys; sys.path.insert(0, sys.argv[1]); "
            "from benchmarks.bench_closed_loop import ROWS, _ratio; "
            "_, T, rep, kw, _ = ROWS[int(sys.argv[2])]; print(_ratio(T, rep, **kw))")
    out = subprocess.run([sys.executable, "-c", code, str(tree), str(row)], cwd=_ROOT,
                         capture_output=True, text=True, env={**os.environ, "PYTHONPATH": ""})
    if out.returncode != 0:
        raise RuntimeError(f"benchmark run in {tree} failed:\n{out.stderr[-2000:]}")
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    from pinnvs.sim.plant import Plant
    from pinnvs.sim.trajectories import make_trajectory
    from pinnvs.sim.vision import RenderedCamera

    base = _baseline_tree(BASELINE_REV)
    try:
        print(f"   {'closed loop (PID, lemniscate)':32s} {'now':>9s} {'before':>9s} "
              f"{'speed-up':>8s}  target")
        for i, (name, _, _, _, target) in enumerate(ROWS):
            r_now, r_base = 0.0, 0.0
            for _ in range(2):      # alternate: a busy spell hits both alike
                r_now = max(r_now, _ratio_in(_ROOT, i))
                if base is not None:
                    r_base = max(r_base, _ratio_in(base, i))
            tgt = f">= {target:g}x" if target else ""
            if base is not None:
                print(f"   {name:32s} {r_now:8.1f}x {r_base:8.1f}x {r_now / r_base:7.2f}x  {tgt}",
                      flush=True)
            else:
                print(f"   {name:32s} {r_now:8.1f}x {'-':>9s} {'-':>8s}  {tgt}", flush=True)
    finally:
        if base is not None:
            shutil.rmtree(base, ignore_errors=True)
    print("   (physics 500 Hz, projected frames 50 Hz, rendered 30 frames/s; ratios = simulated "
          f"/ wall-clock time; before = pinnvs/sim, pinnvs/control at {BASELINE_REV}"
          + ("" if base is not None else ": not available here (no git)") + ")")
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
