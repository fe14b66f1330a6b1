"""``python -m pinnvs simulate``: fly the MuJoCo simulator and write a flight log + sidecar.

Example (the issue's done-when run)::

    python -m pinnvs simulate --trajectory lemniscate --radius 1 --speed 0.5 --altitude 4 \
        --duration 20 --controller pid --camera projected --seed 0 --out run.parquet

``--effects`` takes catalog specs ``NAME[:k=v,...]`` (several allowed) or a preset name
(``gazebo``, ``real``). The log's format follows the suffix (``.parquet`` or ``.csv``); the
sidecar is written beside it (``run.json``). A summary (visibility, tracking error) is printed.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

# before anything imports mujoco: headless rendering (the CLI imports every command module)
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from ..logs import sidecar_path

__all__ = ["add_arguments", "run", "summarize", "ENVELOPE", "check_envelope"]

#: the simulator's envelope for the command line: argument -> (low, high, unit). Outside it
#: the flight is not one the simulator and its controller are built for: below 0.5 m the
#: downward camera loses the marker and the ground effect dominates; above 20 m the marker is
#: a few pixels; faster than 3 m/s the AGV outruns the tracking controller's tilt limit; the
#: log rate divides the 50 Hz outer loop.
ENVELOPE = {"duration": (0.1, 600.0, "s"), "altitude": (0.5, 20.0, "m"),
            "speed": (0.0, 3.0, "m/s"), "radius": (0.1, 20.0, "m"),
            "log_hz": (0.5, 50.0, "Hz")}


def check_envelope(args: argparse.Namespace) -> str | None:
    """Why the arguments are outside :data:`ENVELOPE` (``None``: they are inside)."""
    for key, (lo, hi, unit) in ENVELOPE.items():
        v = getattr(args, key)
        flag = "--" + key.replace("_", "-")
        if not (isinstance(v, (int, float)) and np.isfinite(v) and lo <= v <= hi):
            return f"{flag} must be a finite number in [{lo:g}, {hi:g}] {unit}, got {v!r}"
    n = 50.0 / args.log_hz
    if abs(n - round(n)) > 1e-9:
        return (f"--log-hz {args.log_hz:g} must divide the 50 Hz outer loop (50, 25, 10, 5, 2, "
                f"1, 0.5 Hz ...)")
    return None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trajectory", choices=("circle", "cardioid", "lemniscate"),
                   default="lemniscate", help="AGV path (default: lemniscate)")
    p.add_argument("--radius", type=float, default=1.0, help="path radius [m] (default 1)")
    p.add_argument("--speed", type=float, default=0.5, help="AGV path speed [m/s] (default 0.5)")
    p.add_argument("--altitude", type=float, default=4.0, help="tracking altitude [m] (default 4)")
    p.add_argument("--duration", type=float, default=20.0, help="flight length [s] (default 20)")
    p.add_argument("--controller", choices=("pid",), default="pid", help="controller (pid)")
    p.add_argument("--task", choices=("track", "land"), default="track",
                   help="track the AGV, or land on it (default track)")
    p.add_argument("--camera", choices=("projected", "rendered"), default="projected",
                   help="camera mode (default projected)")
    p.add_argument("--effects", nargs="*", default=[], metavar="NAME[:k=v,...]|PRESET",
                   help="physical effects to switch on, or a preset (gazebo, real)")
    p.add_argument("--record-effects", action="store_true",
                   help="list the effects and their parameters in the sidecar (provenance); "
                        "by default the sidecar says only that they are hidden")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--log-hz", type=float, default=50.0, help="log rate [Hz] (default 50)")
    p.add_argument("--out", required=True, help="log file, .parquet or .csv")
    p.add_argument("--force", action="store_true",
                   help="overwrite an existing log and sidecar (default: refuse)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def summarize(log) -> dict:
    """Visibility and horizontal tracking error after the first 5 s."""
    d = log.data
    e = np.hypot(d["x"] - d["tx"], d["y"] - d["ty"]).to_numpy()
    late = d["t"].to_numpy() >= 5.0
    rms = float(np.sqrt(np.mean(e[late] ** 2))) if late.any() else float("nan")
    return {"samples": len(d), "visible_fraction": float(d["visible"].mean()),
            "horizontal_rms_after_5s_m": rms, "status": log.meta.get("status", "?")}


def run(args: argparse.Namespace) -> int:
    from .runner import fly

    if not str(args.out).lower().endswith((".parquet", ".csv")):
        print(f"error: --out must end in .parquet or .csv, got {args.out}", file=sys.stderr)
        return 2
    why = check_envelope(args)
    if why:
        print(f"error: {why}; nothing was flown", file=sys.stderr)
        return 2
    out = Path(args.out)
    sidecar = sidecar_path(out)
    existing = [p for p in (out, sidecar) if p.exists()]
    if existing and not args.force:
        print(f"error: {', '.join(map(str, existing))} exists; nothing was flown or overwritten "
              f"(use --force to replace it)", file=sys.stderr)
        return 2
    try:   # fail before a long flight, not after it
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out.parent, prefix=".pinnvs-write-test-"):
            pass
    except OSError as exc:
        print(f"error: cannot write to {out.parent}: {exc}", file=sys.stderr)
        return 2
    try:
        log = fly(trajectory=args.trajectory, radius_m=args.radius, speed_mps=args.speed,
                  altitude_m=args.altitude, duration_s=args.duration, controller=args.controller,
                  camera=args.camera, effects=args.effects, seed=args.seed, task=args.task,
                  log_hz=args.log_hz, progress=not args.no_progress,
                  record_effects=args.record_effects)
    except (ValueError, KeyError, TypeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    path = log.save(args.out)
    s = summarize(log)
    print(f"wrote {path} and {path.with_suffix('.json')}: {s['samples']} samples, marker visible "
          f"{100 * s['visible_fraction']:.1f} %, horizontal RMS after 5 s "
          f"{s['horizontal_rms_after_5s_m']:.3f} m, status {s['status']}")
    return 0
