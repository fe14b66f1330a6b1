"""``python -m pinnvs reproduce``: run the paper's grids (Section VI) on Dask into the store.

Every item of :data:`pinnvs.experiments.paper.ITEMS` (or those named with ``--only``) is
expanded into its specs (:func:`pinnvs.experiments.paper.grid`), the specs this build cannot
run are listed with the reason (a learned model or the NMPC not in the package yet), and the
rest go to :func:`pinnvs.experiments.sweep.run_sweep`: a local cluster of two worker processes,
or ``--scheduler tcp://host:8786``. Interrupt it and run it again: only what is missing is
computed. Chapter 9 reads the results from the same store.
"""
from __future__ import annotations

import argparse
import os
import sys

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    from .paper import ITEMS

    size = p.add_mutually_exclusive_group()
    size.add_argument("--quick", dest="quick", action="store_true", default=None,
                      help="the small grids (as the book's quick mode)")
    size.add_argument("--full", dest="quick", action="store_false",
                      help="the paper's full grids (default unless PINNVS_QUICK is set)")
    p.add_argument("--only", default="", metavar="ITEM[,ITEM...]",
                   help=f"items to run (default all): {', '.join(ITEMS)}")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a Dask scheduler (tcp://host:8786); default: a local cluster")
    p.add_argument("--workers", type=int, default=2,
                   help="worker processes of the local cluster (default 2)")
    p.add_argument("--store", default=None, metavar="DIR",
                   help="result store folder (default $PINNVS_STORE or build/experiments)")
    p.add_argument("--list", action="store_true", help="list the items and their sizes, run "
                                                      "nothing")
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from ..quick import quick_mode
    from .paper import ITEMS, grid
    from .store import ResultStore
    from .sweep import plan, run_sweep

    quick = quick_mode() if args.quick is None else bool(args.quick)
    items = [s.strip() for s in args.only.split(",") if s.strip()] or list(ITEMS)
    unknown = [i for i in items if i not in ITEMS]
    if unknown:
        print(f"reproduce: unknown item(s) {', '.join(unknown)}; items: {', '.join(ITEMS)}",
              file=sys.stderr)
        return 2
    if args.workers < 1:
        print("reproduce: --workers must be >= 1", file=sys.stderr)
        return 2
    if args.store:     # also where the learned models are kept (workers inherit it)
        os.environ["PINNVS_STORE"] = os.path.abspath(args.store)
    store = ResultStore(args.store)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    print(f"reproduce ({'quick' if quick else 'full'} grids) into {store.root}")
    runnable = []
    for item in items:
        specs = grid(item, quick)
        todo, cached, skipped = plan(specs, store)
        reasons = sorted(set(skipped.values()))
        n = len(todo) + len(cached) + len(skipped)
        print(f"  {item:14s} {n:4d} runs with their references: {len(todo)} to run, "
              f"{len(cached)} cached, {len(skipped)} not available")
        for r in reasons:
            print(f"  {'':14s} not available: {r}")
        if item != "fig7":        # Fig. 7's sizes come from its bisection, below
            runnable.extend(todo)
    if args.list:
        return 0
    rep = run_sweep(runnable, store, scheduler=args.scheduler, n_workers=args.workers,
                    progress=args.progress)
    if "fig7" in items:
        from .fig7 import fig7_factors
        from .runner import availability
        why = availability(grid("fig7", quick)[0])
        if why:
            print(f"  fig7: not available: {why}")
        else:
            try:
                fig7_factors(store, quick, scheduler=args.scheduler, progress=args.progress)
                print("  fig7: data factors written")
            except RuntimeError as exc:
                print(f"  fig7 FAILED: {exc}", file=sys.stderr)
                return 1
    print(f"reproduce: {rep.summary()}")
    for w in sorted(rep.per_worker):
        print(f"  worker {w}: {rep.per_worker[w]} runs, {rep.busy_s[w]:.1f} s busy")
    for spec, err in rep.failed.items():
        print(f"  FAILED {spec.label()}: {err.splitlines()[0]}", file=sys.stderr)
    return 1 if rep.failed else 0
