"""``python -m pinnvs diagnose LOG [--meta LOG.json] [--json OUT.json] [--report DIR]``."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..logs import LogError, load_log


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="flight log (.parquet or .csv)")
    p.add_argument("--meta", help="sidecar JSON (default: LOG.json beside the log)")
    p.add_argument("--json", dest="json_out", help="write the ranked result as JSON here")
    p.add_argument("--report", metavar="DIR",
                   help="write DIR/index.html: one self-contained page (opens offline) with "
                        "the verdict, the ranked effects, the errors and the figures")
    p.add_argument("--effects", nargs="+", default=None,
                   help="effects to try (default: the catalog's diagnosis library)")
    p.add_argument("--smooth", type=float, default=0.4,
                   help="Savitzky-Golay window for derivatives [s] (default 0.4)")


def run(args: argparse.Namespace) -> int:
    from .explain import diagnose
    for out in filter(None, (args.json_out, args.report)):   # fail before the analysis
        try:
            (Path(out) if out == args.report else Path(out).parent).mkdir(parents=True,
                                                                          exist_ok=True)
        except OSError as exc:
            print(f"diagnose: cannot write {out}: {exc}", file=sys.stderr)
            return 2
    try:
        log = load_log(args.log, args.meta)
        d = diagnose(log, library=args.effects, smooth_s=args.smooth)
    except (LogError, KeyError, ValueError) as exc:
        print(f"diagnose: {exc}", file=sys.stderr)
        return 2
    print(d.table())
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(d.to_json(), indent=2))
    if args.report:
        from .report import write_report
        print(f"wrote {write_report(d, args.report, log_name=Path(args.log).name)}")
    return 0
