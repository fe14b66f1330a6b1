"""Fig. 7 computed: the data factor K of every cell of the speed-radius grid, on Dask.

For each cell (path, speed, radius) of Fig. 6's grid: the target is the PINN-NMPC's mean %DTW
at ``N_p + N_r = 4000`` over the seeds; a :class:`~pinnvs.experiments.datafactor.DataFactorSearch`
per cell proposes the data-driven network's next size; every round flies the proposed sizes of
all unfinished cells in one sweep (:func:`~pinnvs.experiments.sweep.run_sweep`, cached and
resumable like every other result), tells each search its mean %DTW, until all are done. The
factors are written to ``<store>/fig7-<quick|full>-<code>.json`` (atomically) for the chapter,
each with ``in_view_min``: the least share of samples with the marker in view over every
flight (and reference flight) the cell's search used, which the chapter's verdict judges
(:data:`~pinnvs.experiments.results.MIN_IN_VIEW`).

**The search stops where D does** (``n_max`` of each entry): a size whose ``N_r`` rows D's
pool cannot give with the spec's Gazebo share would train on the pool's largest such subset,
the same rows as the size before (:func:`~pinnvs.experiments.models.data_capacity`). Measured
at full size (stop 19, before this bound): with the 70 % camera the pool holds 5019 rows, of
which 1648 keep Fig. 6's 10 % Gazebo share (fewer than N = 4000's N_r = 2000), and the
data-driven net's %DTW was the same to every digit at N = 4000 ... 64000 in every cell. A cell not reached by then says so (``n_max_by``:
``"D's pool"``); more data needs a larger D, not a larger N.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .datafactor import DataFactorSearch
from .models import data_capacity
from .paper import grid
from .runner import lookup
from .store import ResultStore, _write_atomic
from .sweep import run_sweep

__all__ = ["fig7_factors", "fig7_path", "read_fig7"]


def fig7_path(store: ResultStore, quick: bool) -> Path:
    return store.root / f"fig7-{'quick' if quick else 'full'}-{store.code[:16]}.json"


def _cell(s):
    return (s.trajectory, s.speed_mps, s.radius_m)


def fig7_factors(store: ResultStore, quick: bool, scheduler: str | None = None,
                 n_max: int = 64000, rel_tol: float = 0.05, progress: bool = True) -> dict:
    """``{(path, speed, radius): DataFactor}`` (module docstring); also written to the store."""
    pinn = [s for s in grid("fig6", quick) if s.model == "pinn"]
    rep = run_sweep(pinn, store, scheduler=scheduler, progress=progress)
    if rep.failed or rep.skipped:
        raise RuntimeError(f"Fig. 7 needs the PINN runs of Fig. 6: {rep.summary()}")
    by_cell: dict = {}
    for s in pinn:
        by_cell.setdefault(_cell(s), []).append(s)
    in_view: dict = {}

    def outcomes(c, ss):
        got = [lookup(s, store) for s in ss]
        in_view[c] = min([in_view.get(c, math.inf)]
                         + [min(o.visible_fraction, o.reference_visible_fraction)
                            for o in got])
        return float(np.mean([o.percent_dtw for o in got]))

    s0 = pinn[0]
    cap = data_capacity("datadriven", epsilon=s0.epsilon, gazebo_fraction=s0.gazebo_fraction,
                        quick=quick, focal_scale=s0.focal_scale)
    n_top = max(s0.n_total, min(int(n_max), cap))
    searches = {c: DataFactorSearch(outcomes(c, ss), n0=ss[0].n_total, n_max=n_top,
                                    rel_tol=rel_tol)
                for c, ss in by_cell.items()}
    while True:
        todo = {c: srch.next_n() for c, srch in searches.items() if srch.next_n() is not None}
        if not todo:
            break
        specs = {c: [s.replace(model="datadriven", n_total=n) for s in by_cell[c]]
                 for c, n in todo.items()}
        rep = run_sweep([s for ss in specs.values() for s in ss], store, scheduler=scheduler,
                        progress=progress)
        if rep.failed or rep.skipped:
            raise RuntimeError(f"Fig. 7's data-driven runs: {rep.summary()}")
        for c, n in todo.items():
            searches[c].tell(n, outcomes(c, specs[c]))
    out = {c: srch.result() for c, srch in searches.items()}
    doc = [{"trajectory": c[0], "speed_mps": c[1], "radius_m": c[2],
            "K_percent": r.K_percent if math.isfinite(r.K_percent) else None,
            "n_star": r.n_star, "evaluations": r.evaluations,
            "in_view_min": in_view[c] if math.isfinite(in_view[c]) else None,
            "n_max": n_top, "n_max_by": "D's pool" if cap < int(n_max) else "n_max"}
           for c, r in out.items()]
    path = fig7_path(store, quick)
    _write_atomic(path, lambda p: Path(p).write_text(json.dumps(doc, indent=1)))
    return out


def read_fig7(store: ResultStore, quick: bool) -> list[dict] | None:
    """The factors written by :func:`fig7_factors` for this code, or None."""
    path = fig7_path(store, quick)
    return json.loads(path.read_text()) if path.exists() else None
