"""The paper's tables beside ours, read from the result store (nothing is computed here).

Each item's table (:func:`item_table`) has the paper's number, ours as mean ± 95 % confidence
half-width over the seeds that are in the store (Student's t; ``n = 1``: no interval), a
verdict and its reason. A cell's verdict (:func:`verdict`):

* *not checkable yet*: no run of the cell is in the store (the reason names what this build
  lacks, from :func:`~pinnvs.experiments.runner.availability`);
* *not checkable*: the marker was lost in more than half of the cell's runs. A run whose
  flight, or whose reference flight, had the marker in view for less than :data:`MIN_IN_VIEW`
  of its samples is left out of the cell's mean, and counted (:attr:`Cell.lost`). Visual
  servoing is judged while it servos: a vehicle that has lost the marker flies on its
  estimate's drift, and the DTW of that flight, or a %DTW divided by it, measures the loss,
  not the controller (Table IV's camera 70 % off, chapter 9). A cell judged with runs left
  out says how many in its reason;
* *reproduced*: ``|ours - paper| <= tol``, with ``tol = max(tol_points, CI half-width)``, where
  the chapter sets ``tol_points`` from the measured seed-to-seed spread of %DTW;
* *differs*: otherwise.
"""
from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
import pandas as pd

from .paper import PRINTED, SPEEDS_MPS, TRAJS, grid
from .runner import availability, lookup
from .spec import ExperimentSpec
from .store import ResultStore

__all__ = ["Cell", "cell_stats", "verdict", "collect", "item_table", "heatmap_cells",
           "short_reason",
           "summarise_verdicts", "NAMES", "MIN_IN_VIEW"]

#: the least share of a flight's samples with the marker in view for its %DTW to be judged
MIN_IN_VIEW = 0.9

#: how the book names the methods
NAMES = {"pinn": "PINN-NMPC", "knode": "KNODE-MPC", "gp": "GP-MPC",
         "datadriven": "data-driven NMPC", "pid": "image PID", "nominal": "nominal NMPC"}


@dataclass(frozen=True)
class Cell:
    """Our value of one table cell: %DTW over seeds (and flights, for averaged cells).

    Attributes:
        values: the %DTW of each run in the cell [%].
        mean: their mean [%] (NaN when empty).
        ci95: 95 % confidence half-width of the mean [%] (NaN for n < 2).
        missing: why the cell's runs are absent (``None`` when all are there).
        in_view: the least share of samples with the marker in view over the flights behind
            ``values`` and their reference flights (NaN: not recorded).
        lost: runs of the cell left out of ``values`` because the marker was lost (their
            flight's or their reference's in-view share under :data:`MIN_IN_VIEW`).
    """

    values: tuple[float, ...] = ()
    mean: float = math.nan
    ci95: float = math.nan
    missing: str | None = None
    in_view: float = math.nan
    lost: int = 0

    @property
    def n(self) -> int:
        return len(self.values)

    @property
    def mostly_lost(self) -> bool:
        """More than half of the cell's runs lost the marker."""
        return self.lost > self.n

    def text(self, fmt: str = ".1f") -> str:
        if self.n == 0:
            return f"— ({self.lost} lost the marker)" if self.lost else "—"
        lost = f", {self.lost} lost the marker" if self.lost else ""
        if self.n == 1 or not math.isfinite(self.ci95):
            return f"{self.mean:{fmt}} (n = 1{lost})"
        return f"{self.mean:{fmt}} ± {self.ci95:{fmt}} (n = {self.n}{lost})"


def cell_stats(values, missing: str | None = None, in_view: float = math.nan,
               lost: int = 0) -> Cell:
    """Mean and Student-t 95 % half-width of ``values``; ``in_view`` the least in-view share
    of the flights behind them, ``lost`` the runs left out because the marker was lost."""
    v = tuple(float(x) for x in values)
    if not v:
        return Cell(missing=missing, in_view=float(in_view), lost=int(lost))
    mean = float(np.mean(v))
    ci = math.nan
    if len(v) > 1:
        from scipy import stats
        ci = float(stats.t.ppf(0.975, len(v) - 1) * np.std(v, ddof=1) / math.sqrt(len(v)))
    return Cell(v, mean, ci, missing, float(in_view), int(lost))


def verdict(paper: float, cell: Cell, tol_points: float) -> tuple[str, str]:
    """``(verdict, reason)`` of one cell (see the module docstring)."""
    if cell.n == 0 and cell.lost == 0:
        return "not checkable yet", (cell.missing or "no run in the store")
    if cell.mostly_lost:
        return "not checkable", (f"marker lost (in view under {100 * MIN_IN_VIEW:.0f} %) in "
                                 f"{cell.lost} of {cell.lost + cell.n} runs")
    if cell.in_view < MIN_IN_VIEW:
        return "not checkable", (f"marker in view only {100 * cell.in_view:.0f} % of a flight "
                                 f"(judged from {100 * MIN_IN_VIEW:.0f} %)")
    tol = max(tol_points, cell.ci95 if math.isfinite(cell.ci95) else 0.0)
    diff = cell.mean - paper
    left = (f"; {cell.lost} of {cell.lost + cell.n} runs left out (marker lost)"
            if cell.lost else "")
    if abs(diff) <= tol:
        return "reproduced", f"within {tol:.1f} points{left}"
    return "differs", f"{diff:+.1f} points (tolerance {tol:.1f}){left}"


def collect(specs: list[ExperimentSpec], store: ResultStore, key) -> dict:
    """``key(spec) -> cell id``; returns ``{cell id: Cell}`` of the %DTW in the store.

    A run whose flight or reference flight had the marker in view under :data:`MIN_IN_VIEW`
    of the time is counted in the cell's ``lost``, not in its values (module docstring).
    """
    vals: dict = defaultdict(list)
    why: dict = {}
    seen: dict = {}
    lost: dict = defaultdict(int)
    for s in specs:
        o = lookup(s, store)
        k = key(s)
        vals.setdefault(k, [])
        if o is None:
            why.setdefault(k, availability(s) or availability(s.reference_spec())
                           or "not yet run (make reproduce)")
            continue
        share = min(o.visible_fraction, o.reference_visible_fraction)
        if share < MIN_IN_VIEW:
            lost[k] += 1
            continue
        vals[k].append(o.percent_dtw)
        seen[k] = min(seen.get(k, math.inf), share)
    seen = {k: (v if math.isfinite(v) else math.nan) for k, v in seen.items()}
    return {k: cell_stats(v, why.get(k), seen.get(k, math.nan), lost.get(k, 0))
            for k, v in vals.items()}


def short_reason(why: str | None) -> str:
    """A table-width version of an :func:`~pinnvs.experiments.runner.availability` reason."""
    if not why:
        return ""
    if "pinnvs.learn" in why and "pinnvs.control.mpc" in why:
        return "learned models and NMPC not in the package yet"
    if "pinnvs.learn" in why:
        return "learned models not in the package yet"
    if "pinnvs.control.mpc" in why:
        return "NMPC not in the package yet"
    return why


def _rows(cells: dict, paper: dict, tol_points: float, label, quick: bool) -> pd.DataFrame:
    rows = []
    for k, p in paper.items():
        c = cells.get(k, Cell(missing="not in the quick grid" if quick else "not in the grid"))
        v, r = verdict(p, c, tol_points)
        rows.append({**label(k), "paper [%]": p, "here [%]": c.text(), "verdict": v,
                     "reason": short_reason(r)})
    return pd.DataFrame(rows)


def item_table(item: str, store: ResultStore, quick: bool, tol_points: float = 10.0
               ) -> pd.DataFrame:
    """The paper's numbers of ``item`` beside ours from ``store`` (module docstring).

    ``table7`` is Table VII's layout (paper / ours in each cell); ``table7_cells`` the same
    cells one per row, each with its verdict."""
    P = PRINTED
    specs = grid("table7" if item == "table7_cells" else item, quick)
    if item == "table2":
        cells = collect(specs, store, lambda s: (s.model, s.epsilon))
        paper = {(m, e): P["table2"][m][i] for m in ("pinn", "knode")
                 for i, e in enumerate(P["table2"]["epsilon"])}
        return _rows(cells, paper, tol_points, lambda k: {
            "method": NAMES[k[0]], "ε": _eps(k[1])}, quick)
    if item in ("table4", "table5"):
        cells = collect(specs, store, lambda s: (s.model, s.trajectory))
        paper = {(m, tr): P[item][m][i] for m in ("gp", "knode", "pinn")
                 for i, tr in enumerate(TRAJS)}
        return _rows(cells, paper, tol_points, lambda k: {"method": NAMES[k[0]],
                                                          "path": k[1]}, quick)
    if item == "fig6":
        cells = collect(specs, store, lambda s: (s.model, s.trajectory))
        paper = {(m, tr): math.nan for m in ("datadriven", "pinn") for tr in TRAJS}
        df = _rows(cells, paper, tol_points, lambda k: {"method": NAMES[k[0]],
                                                        "path": k[1]}, quick)
        df["paper [%]"] = "heatmap only"
        df.loc[df["verdict"].isin(["reproduced", "differs"]), "verdict"] = "not comparable"
        return df
    if item == "fig7":
        from .fig7 import read_fig7
        got = read_fig7(store, quick)
        why = availability(specs[0]) or "not yet run (make reproduce)"
        rows = []
        for tr in TRAJS:
            ks = [d["K_percent"] for d in (got or []) if d["trajectory"] == tr]
            paper_k = P["fig7"]["K_mean_percent"][tr]
            if not ks:
                rows.append({"path": tr, "paper K [%]": paper_k, "here K [%]": "—",
                             "verdict": "not checkable yet", "reason": short_reason(why)})
                continue
            finite = [k for k in ks if k is not None]
            seen = [d.get("in_view_min") for d in got if d["trajectory"] == tr]
            seen = [v for v in seen if v is not None]
            c = cell_stats(finite, in_view=min(seen) if seen else math.nan)
            tops = [d for d in got if d["trajectory"] == tr and d.get("n_max")]
            top = (f" by N = {max(d['n_max'] for d in tops)}"
                   + (" (D's pool)" if any(d.get("n_max_by") == "D's pool" for d in tops)
                      else "")) if tops else ""
            text = c.text(".0f") + ("" if len(finite) == len(ks) else
                                    f", {len(ks) - len(finite)} not reached{top}")
            v, r = verdict(paper_k, c, tol_points)
            rows.append({"path": tr, "paper K [%]": paper_k, "here K [%]": text,
                         "verdict": v, "reason": r})
        return pd.DataFrame(rows)
    if item == "table7_cells":      # Table VII's cells one per row, each with its verdict
        cells = collect(specs, store, lambda s: (s.gazebo_fraction, s.speed_mps))
        paper = {(g, v): P["table7"]["pinn"][i][j]
                 for i, g in enumerate(P["table7"]["gazebo_fraction"])
                 for j, v in enumerate(SPEEDS_MPS)}
        return _rows(cells, paper, tol_points, lambda k: {
            "Gazebo / exp.": f"{round(100 * k[0])}/{round(100 * (1 - k[0]))}",
            "speed [m/s]": k[1]}, quick)
    if item == "table7":
        cells = collect(specs, store, lambda s: (s.gazebo_fraction, s.speed_mps))
        paper = {(g, v): P["table7"]["pinn"][i][j]
                 for i, g in enumerate(P["table7"]["gazebo_fraction"])
                 for j, v in enumerate(SPEEDS_MPS)}
        out = []
        for i, g in enumerate(P["table7"]["gazebo_fraction"]):
            row = {"Gazebo / exp.": f"{round(100 * g)}/{round(100 * (1 - g))}"}
            for v in SPEEDS_MPS:
                c = cells.get((g, v), Cell())
                ours = ("—" if c.n == 0 and c.lost == 0 else
                        f"not checkable ({c.lost}/{c.lost + c.n} lost)"
                        if c.mostly_lost else
                        f"{c.mean:.0f} ({c.lost}/{c.lost + c.n} lost)"
                        if c.lost else f"{c.mean:.0f}")
                row[f"{v:g} m/s"] = f"{paper[(g, v)]:g} / {ours}"
            out.append(row)
        return pd.DataFrame(out)
    raise ValueError(f"no paper table for item '{item}'")


def heatmap_cells(item: str, store: ResultStore, quick: bool) -> pd.DataFrame:
    """Fig. 5's (``table5``) or Fig. 6's (``fig6``) heatmaps: one row per method, path, speed
    and radius, with the cell's mean %DTW over the runs that kept the marker (``percent_dtw``,
    NaN where none did or none is in the store), their count ``n``, the runs ``lost`` and
    ``checkable`` (some run kept the marker and no more than half lost it)."""
    if item not in ("table5", "fig6"):
        raise ValueError(f"heatmaps are drawn for table5 (Fig. 5) and fig6, not '{item}'")
    cells = collect(grid(item, quick), store,
                    lambda s: (s.model, s.trajectory, s.speed_mps, s.radius_m))
    rows = [{"model": m, "trajectory": tr, "speed_mps": v, "radius_m": r,
             "percent_dtw": c.mean if c.n and not c.mostly_lost else math.nan,
             "n": c.n, "lost": c.lost, "checkable": bool(c.n and not c.mostly_lost)}
            for (m, tr, v, r), c in sorted(cells.items())]
    return pd.DataFrame(rows, columns=["model", "trajectory", "speed_mps", "radius_m",
                                       "percent_dtw", "n", "lost", "checkable"])


def _eps(e: float) -> str:
    return "1" if e == 1.0 else f"1/{round(1 / e)}"


def summarise_verdicts(df: pd.DataFrame) -> str:
    """One line for a claim: ``not checkable yet`` or the count of each cell verdict."""
    if "verdict" not in df or df.empty:
        return "not checkable yet"
    counts = df["verdict"].value_counts()
    if set(counts.index) == {"not checkable yet"}:
        return "not checkable yet"
    n = int(counts.sum())
    return ", ".join(f"{v} {int(k)}/{n}" for v, k in counts.items())
