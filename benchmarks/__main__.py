"""``python -m benchmarks``: run every ``benchmarks/bench_*.py`` (its ``main()``), in name order."""
from __future__ import annotations

import importlib
import pkgutil
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    only = set(argv if argv is not None else sys.argv[1:])
    here = Path(__file__).parent
    failed = 0
    for mod in sorted(m.name for m in pkgutil.iter_modules([str(here)])):
        if not mod.startswith("bench_") or (only and mod not in only):
            continue
        print(f"== {mod}", flush=True)
        try:
            importlib.import_module(f"benchmarks.{mod}").main()
        except Exception as exc:  # report and go on with the others
            failed += 1
            print(f"   FAILED: {type(exc).__name__}: {exc}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
