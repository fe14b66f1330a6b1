"""``python -m pinnvs diagnose LOG [--meta LOG.json] [--json OUT.json] [--report DIR]``."""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

from ..logs import LogError, load_log, write_text_atomic

#: accepted Savitzky-Golay window [s]: wide enough for five samples of a 100 Hz log's noise,
#: short enough not to smooth away a motor's or a manoeuvre's dynamics
SMOOTH_RANGE_S = (0.05, 2.0)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="flight log (.parquet, .csv, or a PX4 .ulg)")
    p.add_argument("--meta", help="sidecar JSON (default: LOG.json beside the log)")
    p.add_argument("--json", dest="json_out", help="write the ranked result as JSON here")
    p.add_argument("--report", metavar="DIR",
                   help="write DIR/index.html: one self-contained page (opens offline) with "
                        "the verdict, the ranked effects, the errors and the figures")
    p.add_argument("--effects", nargs="+", default=None,
                   help="effects to try (default: the catalog's diagnosis library)")
    p.add_argument("--smooth", type=float, default=0.4,
                   help="Savitzky-Golay window for derivatives [s] (default 0.4)")
    from ..px4.ulog import add_vehicle_arguments
    add_vehicle_arguments(p)      # --mass, --inertia: what a PX4 .ulg does not hold


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and a.samefile(b))
    except OSError:
        return False


def check_outputs(args: argparse.Namespace) -> str | None:
    """Why ``--json`` / ``--report`` cannot be written (``None``: they can), checked before the
    analysis: never the log or its sidecar (nor any input), a ``--json`` that is a folder, a
    ``--report`` that is a file, a folder that cannot be made or written to."""
    from ..logs import sidecar_path
    inputs = [Path(args.log), sidecar_path(args.log)] + ([Path(args.meta)] if args.meta else [])
    for out, kind in ((args.json_out, "json"), (args.report, "report")):
        if not out:
            continue
        o = Path(out)
        for inp in inputs:
            if _same_file(o, inp):
                return f"--{kind} {out} is an input of this run ({inp}): refusing to overwrite it"
        folder = o if kind == "report" else o.parent
        if kind == "json" and o.is_dir():
            return f"--json {out} is a folder, not a file"
        if kind == "report" and o.exists() and not o.is_dir():
            return f"--report {out} exists and is not a folder"
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=folder, prefix=".pinnvs-write-test-"):
                pass
        except OSError as exc:
            return f"cannot write {out}: {exc}"
    return None


def run(args: argparse.Namespace) -> int:
    from .explain import diagnose
    if not (math.isfinite(args.smooth) and SMOOTH_RANGE_S[0] <= args.smooth <= SMOOTH_RANGE_S[1]):
        print(f"diagnose: --smooth must be a window in [{SMOOTH_RANGE_S[0]:g}, "
              f"{SMOOTH_RANGE_S[1]:g}] s, got {args.smooth!r}", file=sys.stderr)
        return 2
    why = check_outputs(args)            # fail before the analysis
    if why:
        print(f"diagnose: {why}; nothing was analysed or written", file=sys.stderr)
        return 2
    try:
        from ..px4.ulog import vehicle_meta
        given = vehicle_meta(args)
        if given and not str(args.log).lower().endswith(".ulg"):
            raise LogError("--mass and --inertia are for a PX4 .ulg log; a .csv or .parquet "
                           "log has them in its sidecar")
        log = load_log(args.log, given if given and args.meta is None else args.meta)
        if log.meta.get("airborne", True) is False:
            return _not_airborne(args, log)
        for what in log.meta.get("assumed", []):
            print(f"note: the log does not give the vehicle's {what}: "
                  + ("forces are per unit mass (pass --mass [kg])" if what == "mass" else
                     "an inertia was assumed, the rotational magnitudes are not physical "
                     "(pass --inertia JX JY JZ [kg m^2])"))
        d = diagnose(log, library=args.effects, smooth_s=args.smooth)
    except (LogError, KeyError, ValueError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        kept = [o for o in (args.json_out,) if o and Path(o).exists()]
        note = (f" ({', '.join(kept)} is left as it was: it is from an earlier run)"
                if kept else "")
        print(f"diagnose: {msg}{note}", file=sys.stderr)
        return 2
    print(d.table())
    if args.json_out:
        doc = d.to_json()
        doc["input"] = _provenance(args)
        write_text_atomic(args.json_out, json.dumps(doc, indent=2))
    if args.report:
        from .report import write_report
        print(f"wrote {write_report(d, args.report, log_name=Path(args.log).name)}")
    return 0


def _not_airborne(args: argparse.Namespace, log) -> int:
    """A log on the ground: say so, report no physics (and a JSON that says the same)."""
    msg = (f"{args.log}: the vehicle is never airborne in this log (landed throughout, or no "
           f"positive thrust): nothing to diagnose, no physics reported")
    print(msg)
    if args.json_out:
        doc = {"effects": [], "verdict": {"verdict": "not airborne", "reasons": [msg],
                                          "channels": {}}, "input": _provenance(args)}
        write_text_atomic(args.json_out, json.dumps(doc, indent=2))
    if args.report:
        from .report import write_notice
        print(f"wrote {write_notice(args.report, Path(args.log).name, 'not airborne', [msg], log)}")
    return 0


def _provenance(args: argparse.Namespace) -> dict:
    """What the result was computed from: the log and sidecar paths and their SHA-256, so
    that a result file can be matched with (or told apart from) its inputs."""
    import hashlib
    from ..logs import sidecar_path
    out = {}
    meta = Path(args.meta) if args.meta else sidecar_path(args.log)
    for key, p in (("log", Path(args.log)), ("sidecar", meta)):
        if p.is_file():
            out[key] = str(p)
            out[f"{key}_sha256"] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out
