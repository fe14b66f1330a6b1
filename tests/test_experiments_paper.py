"""The paper's grids and arithmetic, Fig. 7's data-factor bisection, the reproduce command."""
from __future__ import annotations

import math

import pytest

from pinnvs.cli import main
from pinnvs.experiments.datafactor import data_factor
from pinnvs.experiments.paper import (ITEMS, PRINTED, FOCAL_SCALE_70, arithmetic_checks,
                                      flight_duration_s, grid)


def test_every_grid_is_valid_and_quick_is_smaller():
    for item in ITEMS:
        q, f = grid(item, True), grid(item, False)
        assert 0 < len(q) < len(f) or item == "fig4"
        assert len(set(f)) == len(f)                       # no duplicate specs
        assert all(s.quick for s in q) and not any(s.quick for s in f)
    t2 = grid("table2", False)
    assert {s.epsilon for s in t2} == set(PRINTED["table2"]["epsilon"])
    assert {s.reference for s in t2} == {"pid"}                 # Table II: against the PID
    assert {s.reference for s in grid("table4", False)} == {"nmpc"}
    assert {s.focal_scale for s in grid("table4", False)} == {FOCAL_SCALE_70}
    assert {(s.speed_mps, s.radius_m) for s in grid("table5", False)} == \
        {(v, r) for v in (0.5, 0.75, 1.0, 1.25, 1.5) for r in (1.0, 1.5, 2.0, 2.5)}
    with pytest.raises(ValueError, match="unknown item 'table9'"):
        grid("table9", True)


def test_flights_cover_a_lap_after_the_transient():
    # the cardioid of radius 2.5 m is 8 R = 20 m long: 40 s at 0.5 m/s, plus 2 s
    assert flight_duration_s("cardioid", 2.5, 0.5, quick=False) == pytest.approx(42.0, abs=0.1)
    assert flight_duration_s("circle", 1.0, 1.5, quick=False) == 22.0   # at least 20 s


def test_paper_arithmetic():
    checks = {c.claim: c for c in arithmetic_checks()}
    c = checks["PINN reduces %DTW against KNODE-MPC at eps = 1 by 53.23 %"]
    assert c.recomputed == pytest.approx(100 * (21.88 - 10.28) / 21.88) and not c.holds
    assert checks["42.14 % more accurate than GP-MPC (circle, 70 % camera uncertainty)"].holds
    assert checks["15.85 % more accurate than KNODE-MPC (circle)"].holds
    # contribution 3: the numbers are Table V's circle column, with the names swapped
    assert not checks["43.82 % more accurate than KNODE-MPC (as printed)"].holds
    assert checks["43.82 %: the same figure against GP-MPC"].holds
    assert checks["14.57 %: the same figure against KNODE-MPC"].holds
    means = [c for k, c in checks.items() if k.startswith("Table VII average")]
    assert len(means) == 5 and all(c.holds for c in means)
    assert checks["97 % more data on average (conclusion)"].recomputed == pytest.approx(97.5)
    less = checks["65 % less labelled data (abstract): K = 65 % more data means the PINN "
                  "needs 1 / 1.65 of it"]
    assert less.recomputed == pytest.approx(100 * (1 - 1 / 1.65)) and not less.holds
    assert checks["nearly 10x faster than Tube MPC (means)"].recomputed == \
        pytest.approx(9.53 / 0.637)
    assert not checks["nearly 10x faster than Tube MPC (means)"].holds
    assert checks["nearly 10x: the mean of the two mean ratios"].holds


def test_data_factor_recovers_a_closed_form():
    # %DTW(N) = a + b / N falls with N; the target is met from N* = b / (target - a)
    a, b = 20.0, 2.0e5
    target = a + b / 6600.0                     # N* = 6600: K = 65 %
    calls = []

    def pct(n):
        calls.append(n)
        return a + b / n
    res = data_factor(pct, target, n0=4000, rel_tol=0.01)
    assert 6600 <= res.n_star <= 6600 * 1.01
    assert res.K_percent == pytest.approx(65.0, abs=1.1)
    assert len(calls) <= 1 + 1 + math.ceil(math.log2(math.log(2) / math.log(1.01))) + 1
    assert data_factor(pct, a + b / 3000.0).K_percent == 0.0      # already as good
    never = data_factor(pct, a - 1.0, n_max=32000)
    assert never.K_percent == math.inf and never.n_star is None
    with pytest.raises(ValueError, match="n0 <= n_max"):
        data_factor(pct, target, n0=10, n_max=5)


def test_reproduce_lists_what_it_cannot_run(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PINNVS_STORE", str(tmp_path))     # restored after the test
    assert main(["reproduce", "--quick", "--list", "--store", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for item in ITEMS:
        assert item in out
    assert main(["reproduce", "--only", "table9", "--store", str(tmp_path)]) == 2
    assert "unknown item(s) table9" in capsys.readouterr().err


def test_cell_statistics_and_verdicts():
    from scipy import stats

    from pinnvs.experiments.results import Cell, cell_stats, verdict
    c = cell_stats([40.0, 50.0, 60.0])
    assert c.mean == 50.0
    assert c.ci95 == pytest.approx(stats.t.ppf(0.975, 2) * 10.0 / math.sqrt(3))
    assert verdict(55.0, c, tol_points=5.0)[0] == "reproduced"      # inside the CI (24.8)
    assert verdict(90.0, c, tol_points=5.0)[0] == "differs"
    assert verdict(50.0, Cell(missing="why"), 5.0) == ("not checkable yet", "why")
    one = cell_stats([42.0])
    assert math.isnan(one.ci95) and one.text() == "42.0 (n = 1)"
    assert verdict(49.0, one, tol_points=10.0)[0] == "reproduced"
    assert verdict(53.0, one, tol_points=10.0)[0] == "differs"


def test_a_flight_that_lost_the_marker_is_not_judged(tmp_path):
    """A cell whose flight, or whose reference flight, had the marker in view less than
    MIN_IN_VIEW of the time is *not checkable*: its DTW measures the loss. Table IV's quick
    cells, written by hand into a real store: every run in view throughout except one path's
    reference (the nominal NMPC, which the camera 70 % off costs the marker)."""
    from pinnvs.experiments.paper import grid
    from pinnvs.experiments.results import MIN_IN_VIEW, cell_stats, item_table, verdict
    from pinnvs.experiments.store import ResultStore

    store = ResultStore(tmp_path)
    lost_path = "circle"
    for spec in grid("table4", quick=True):
        for s in {spec, spec.reference_spec()}:
            lost = s.is_reference and s.trajectory == lost_path
            store.put(s, {"dtw_m": 0.3 if s.is_reference else 0.15, "rms_m": 0.2,
                          "status": "ok", "n_fallbacks": 0,
                          "visible_fraction": 0.4 if lost else 1.0})
    df = item_table("table4", store, quick=True)
    flown = df[df["here [%]"] != "—"]
    assert len(flown) > 0
    lost_rows = flown[flown["path"] == lost_path]
    assert len(lost_rows) > 0 and (lost_rows["verdict"] == "not checkable").all()
    assert lost_rows["reason"].str.contains(r"marker lost \(in view under 90 %\) in").all()
    kept = flown[flown["path"] != lost_path]
    assert kept["verdict"].isin(["reproduced", "differs"]).all() and len(kept) > 0
    # the threshold itself, on a bare cell
    assert verdict(50.0, cell_stats([50.0], in_view=MIN_IN_VIEW), 5.0)[0] == "reproduced"
    assert verdict(50.0, cell_stats([50.0], in_view=MIN_IN_VIEW - 0.01), 5.0)[0] \
        == "not checkable"


def test_table7_marks_a_cell_that_lost_the_marker(tmp_path):
    """Table VII's paper / ours cells: a flight that lost the marker shows as not checkable
    with its in-view share instead of a %DTW."""
    from pinnvs.experiments.paper import grid
    from pinnvs.experiments.results import item_table
    from pinnvs.experiments.store import ResultStore

    store = ResultStore(tmp_path)
    specs = grid("table7", quick=True)
    lost = specs[0]
    for spec in specs:
        for s in {spec, spec.reference_spec()}:
            store.put(s, {"dtw_m": 0.3 if s.is_reference else 0.15, "rms_m": 0.2,
                          "status": "ok", "n_fallbacks": 0,
                          "visible_fraction": 0.5 if s == lost else 1.0})
    t7 = item_table("table7", store, quick=True)
    cells = t7.iloc[:, 1:].to_numpy().ravel()
    assert sum("not checkable (1/1 lost)" in c for c in cells) >= 1
    assert any(c.endswith("/ 50") for c in cells)             # 0.15 / 0.3 = 50 %
    # the same cells one per row, each with its verdict
    rows = item_table("table7_cells", store, quick=True)
    assert len(rows) == t7.shape[0] * (t7.shape[1] - 1)
    flown = rows[rows["verdict"] != "not checkable yet"]
    assert len(flown) == len({(s.gazebo_fraction, s.speed_mps) for s in specs})
    assert (flown["verdict"] == "not checkable").sum() == 1
    assert flown["here [%]"].str.startswith("50.0").sum() == len(flown) - 1


def test_a_cell_leaves_out_the_runs_that_lost_the_marker(tmp_path):
    """Of a cell's five seeds, two lose the marker (one in its own flight, one in its
    reference): the cell is judged on the other three, says that two were left out, and its
    mean is theirs; with three of five lost it is not checkable. Fig. 5's heatmap cells
    follow the same rule."""
    from pinnvs.experiments.paper import grid
    from pinnvs.experiments.results import collect, heatmap_cells, item_table, verdict
    from pinnvs.experiments.store import ResultStore

    spec = grid("table4", quick=True)[0]
    runs = [spec.replace(seed=k) for k in range(5)]
    for n_lost, want in ((2, "reproduced"), (3, "not checkable")):
        store = ResultStore(tmp_path / f"lost{n_lost}")
        for k, s in enumerate(runs):
            store.put(s, {"dtw_m": 0.15 if k >= n_lost else 9.0, "rms_m": 0.2, "status": "ok",
                          "n_fallbacks": 0, "visible_fraction": 0.3 if k == 0 else 1.0})
            store.put(s.reference_spec(), {"dtw_m": 0.3, "rms_m": 0.2, "status": "ok",
                                           "n_fallbacks": 0,
                                           "visible_fraction": 0.3 if k == 1 else 1.0})
            if n_lost == 3 and k == 2:      # a third run: its flight saw 89 % only
                store.put(s, {"dtw_m": 9.0, "rms_m": 0.2, "status": "ok", "n_fallbacks": 0,
                              "visible_fraction": 0.89})
        cell = collect(runs, store, lambda s: 0)[0]
        assert (cell.n, cell.lost) == (5 - n_lost, n_lost)
        assert cell.mean == 50.0 and cell.in_view == 1.0         # 0.15 / 0.3, kept runs only
        v, why = verdict(50.0, cell, tol_points=5.0)
        assert v == want
        assert (f"{n_lost} of 5 runs left out" in why) == (n_lost == 2)
        assert cell.text().endswith("lost the marker)")
    df = item_table("table4", ResultStore(tmp_path / "lost2"), quick=True)   # seed 0 only
    assert (df["here [%]"] == "— (1 lost the marker)").sum() == 1
    # Fig. 5's heatmap: one row per cell of its grid; none in the store yet -> NaN, n = 0
    h = heatmap_cells("table5", ResultStore(tmp_path / "empty"), quick=True)
    assert len(h) == len({(s.model, s.trajectory, s.speed_mps, s.radius_m)
                          for s in grid("table5", quick=True)})
    assert h.percent_dtw.isna().all() and (h.n == 0).all() and not h.checkable.any()
    with pytest.raises(ValueError, match="heatmaps are drawn for table5"):
        heatmap_cells("table2", store, quick=True)


def test_fig7_judges_the_in_view_share_of_its_searches(tmp_path):
    """Fig. 7's factors carry the least in-view share of the flights their search used; a
    path whose searches lost the marker is not checkable, the others get a verdict."""
    import json

    from pinnvs.experiments.fig7 import fig7_path
    from pinnvs.experiments.results import item_table
    from pinnvs.experiments.store import ResultStore

    store = ResultStore(tmp_path)
    doc = [{"trajectory": tr, "speed_mps": 0.5, "radius_m": 1.0, "K_percent": 65.0,
            "n_star": 6600, "evaluations": 4,
            "in_view_min": 0.3 if tr == "circle" else 0.97} for tr in ("circle", "cardioid")]
    doc.append({"trajectory": "lemniscate", "speed_mps": 0.5, "radius_m": 1.0,
                "K_percent": 126.0, "n_star": 9040, "evaluations": 4})   # written before
    fig7_path(store, quick=True).write_text(json.dumps(doc))
    df = item_table("fig7", store, quick=True).set_index("path")
    assert df.loc["circle", "verdict"] == "not checkable"
    assert "30 %" in df.loc["circle", "reason"]
    assert df.loc["cardioid", "verdict"] in ("reproduced", "differs")
    assert df.loc["lemniscate", "verdict"] in ("reproduced", "differs")


def test_fig7_search_records_the_least_in_view_share(tmp_path, monkeypatch):
    """fig7_factors' bookkeeping, its flights replaced by a closed form (the sweep and the
    store lookup stubbed; both are tested on real flights elsewhere): the data-driven net
    meets the PINN's %DTW at 1.5x the data, and each cell's in_view_min is the least share
    over every flight its search used, the PINN's, the data-driven net's and the
    references'."""
    import json

    from pinnvs.experiments import fig7
    from pinnvs.experiments.runner import Outcome
    from pinnvs.experiments.store import ResultStore
    from pinnvs.experiments.sweep import SweepReport

    store = ResultStore(tmp_path)
    monkeypatch.setattr(fig7, "run_sweep", lambda specs, store, **kw: SweepReport())

    def lookup(spec, store):
        pct = 50.0 if spec.model == "pinn" else 50.0 * (6000 / spec.n_total) ** 0.5
        lost = spec.trajectory == "circle" and spec.model == "datadriven" and \
            spec.n_total > 6000
        return Outcome(spec, 0.1, 0.1, pct, 0.2, "ok", 0, 0.4 if lost else 0.98, True,
                       0.95)

    monkeypatch.setattr(fig7, "lookup", lookup)
    monkeypatch.setattr(fig7, "data_capacity", lambda *a, **k: 10 ** 9)   # D is no bound
    out = fig7.fig7_factors(store, quick=True, n_max=64000, rel_tol=0.02, progress=False)
    doc = json.loads(fig7.fig7_path(store, quick=True).read_text())
    assert len(doc) == len(out) > 0
    for d in doc:
        assert d["K_percent"] == pytest.approx(50.0, abs=5.0)   # n* = 6000 of 4000
        assert d["in_view_min"] == (0.4 if d["trajectory"] == "circle" else 0.95)
        assert (d["n_max"], d["n_max_by"]) == (64000, "n_max")
    # D's pool gives the rows of N = 5000 at most: the search stops there, not reached
    monkeypatch.setattr(fig7, "data_capacity", lambda *a, **k: 5000)
    fig7.fig7_factors(store, quick=True, n_max=64000, rel_tol=0.02, progress=False)
    doc = json.loads(fig7.fig7_path(store, quick=True).read_text())
    for d in doc:
        assert d["K_percent"] is None and d["n_star"] is None
        assert max(n for n, _ in d["evaluations"]) == 5000
        assert (d["n_max"], d["n_max_by"]) == (5000, "D's pool")
    from pinnvs.experiments.results import item_table
    df = item_table("fig7", store, quick=True)
    assert df["here K [%]"].str.contains(r"not reached by N = 5000 \(D's pool\)").all()


def test_tables_show_nothing_of_ours_without_runs(tmp_path):
    from pinnvs.experiments.results import item_table
    from pinnvs.experiments.store import ResultStore
    store = ResultStore(tmp_path)
    for item in ("table2", "table4", "table5", "fig6", "fig7"):
        df = item_table(item, store, quick=True)
        here = df["here K [%]" if item == "fig7" else "here [%]"]
        assert (here == "—").all() and (df["verdict"] == "not checkable yet").all()
    t2 = item_table("table2", store, quick=False)
    assert list(t2["paper [%]"]) == PRINTED["table2"]["pinn"] + PRINTED["table2"]["knode"]
    t7 = item_table("table7", store, quick=True)
    assert t7.iloc[0, 1] == "43 / —" and t7.shape == (5, 6)


def test_training_plan_follows_the_skewness():
    from pinnvs.experiments.models import training_plan
    p = training_plan("pinn", epsilon=1 / 32, n_total=4000, gazebo_fraction=0.3, seed=2,
                      quick=False)
    assert (p["N_p"], p["N_r"]) == (3879, 121) and p["gazebo_fraction"] == 0.3
    assert p["config"]["seed"] == 2
    k = training_plan("knode", epsilon=1.0, n_total=4000, gazebo_fraction=0.1, seed=0,
                      quick=True)
    assert k["N_p"] == 0 and k["N_r"] == 2000            # KNODE trains on D only
    # the models trained on D alone stop early on D's held-out flights; the PINN does not
    assert k["config"]["patience"] >= 1 and k["config"]["restore_best"] and k["heldout"]
    assert p["heldout"] is None and "patience" not in p["config"]
    assert training_plan("datadriven", epsilon=1.0, n_total=4000, gazebo_fraction=0.1,
                         seed=0, quick=True)["config"]["use_physics"] is False
    with pytest.raises(ValueError, match="unknown learned model"):
        training_plan("resnet", epsilon=1.0, n_total=10, gazebo_fraction=0.1, seed=0,
                      quick=True)


def test_data_factor_stepper_advances_cells_together():
    from pinnvs.experiments.datafactor import DataFactorSearch

    curves = {"a": (20.0, 2.0e5, 6600.0), "b": (10.0, 1.0e5, 12000.0)}   # a + b / N
    searches = {c: DataFactorSearch(a + b / n_star, rel_tol=0.01)
                for c, (a, b, n_star) in curves.items()}
    rounds = 0
    while any(s.next_n() is not None for s in searches.values()):
        rounds += 1
        for c, s in searches.items():
            n = s.next_n()
            if n is not None:
                a, b, _ = curves[c]
                s.tell(n, a + b / n)
    for c, (a, b, n_star) in curves.items():
        r = searches[c].result()
        assert n_star <= r.n_star <= 1.01 * n_star
        assert r == data_factor(lambda n: a + b / n, a + b / n_star, rel_tol=0.01)
    assert rounds <= 12
    s = DataFactorSearch(30.0)
    with pytest.raises(ValueError, match="expected a result for N = 4000"):
        s.tell(8000, 10.0)


def test_the_70_percent_camera_is_the_camera_of_d_too():
    """Section VI-D's uncertainty is the model's: D's real flights are flown with the camera
    the spec flies, the Gazebo flights keep their preset's (near the nominal one)."""
    from pinnvs.experiments.models import training_plan
    from pinnvs.experiments.paper import FOCAL_SCALE_70
    from pinnvs.learn.data import TransitionConfig, flight_plan, true_focal_scale
    base = training_plan("pinn", epsilon=1.0, n_total=4000, gazebo_fraction=0.1, seed=0,
                         quick=True)
    p70 = training_plan("pinn", epsilon=1.0, n_total=4000, gazebo_fraction=0.1, seed=0,
                        quick=True, focal_scale=FOCAL_SCALE_70)
    assert "real_focal_scale" not in base["D"] and p70["D"]["real_focal_scale"] == FOCAL_SCALE_70
    cfg = TransitionConfig(**p70["D"])
    plan = flight_plan(cfg)
    real = {round(true_focal_scale(f, cfg), 6) for f in plan if f.source == "real"}
    gazebo = [true_focal_scale(f, cfg) for f in plan if f.source == "gazebo"]
    assert real == {FOCAL_SCALE_70}
    assert gazebo and all(0.8 < s < 1.25 for s in gazebo)    # the gazebo preset's own
    with pytest.raises(ValueError, match="real_focal_scale"):
        TransitionConfig(real_focal_scale=0.0)
    with pytest.raises(ValueError, match="exclude each other"):
        TransitionConfig(real_focal_scale=1.7, focal_error_max=0.7)


def test_a_pool_short_of_real_rows_keeps_the_gazebo_share():
    """The 70 % camera's pool is short of real rows: the subset keeps the 10 % Gazebo share
    (what Table VII varies, and what carries the camera) and gives up rows instead."""
    import numpy as np
    from pinnvs.experiments.models import training_subset
    from pinnvs.learn.data import TransitionSet
    n_g, n_r = 3536, 1483
    n = n_g + n_r
    src = np.array(["gazebo"] * n_g + ["real"] * n_r)
    pool = TransitionSet(T_s=np.full(n, 0.02), eta=np.zeros((n, 24)), u=np.zeros((n, 6)),
                         eta_next=np.zeros((n, 24)), source=src, flight=np.arange(n) // 100,
                         config={})
    assert pool.max_subset_size(0.1) == 1648 and pool.max_subset_size(0.0) == n_r
    assert pool.max_subset_size(1.0) == n_g
    D = training_subset(pool, 2000, seed=0, gazebo_fraction=0.1)
    share = np.mean(D.source == "gazebo")
    assert len(D) == 1648 and abs(share - 0.1) < 1e-3
    assert len(training_subset(pool, 1000, seed=0, gazebo_fraction=0.1)) == 1000
    only_real = TransitionSet(T_s=np.full(5, 0.02), eta=np.zeros((5, 24)), u=np.zeros((5, 6)),
                              eta_next=np.zeros((5, 24)), source=np.array(["real"] * 5),
                              flight=np.zeros(5, int), config={})
    assert only_real.max_subset_size(0.1) == 0
    assert len(training_subset(only_real, 10, seed=0, gazebo_fraction=0.1)) == 5   # the pool


def test_data_capacity_is_where_the_pool_runs_out():
    """largest_total inverts skewed_sizes' N_r; data_capacity, on quick mode's real pool, is
    the largest N_p + N_r whose N_r rows training_subset gives in full with the share: one
    more and it gives fewer rows than asked (the same rows for every larger size)."""
    from pinnvs.experiments.models import (data_capacity, largest_total, training_plan,
                                           training_subset)
    from pinnvs.learn.data import TransitionConfig, make_transition_set, skewed_sizes

    assert largest_total(1648, 1.0) == 3296                  # Fig. 6's 70 % camera pool
    assert largest_total(121, 1 / 32) >= 4000 > largest_total(120, 1 / 32)
    assert largest_total(0, 1.0) == 0
    for eps in (1.0, 0.5, 1 / 32):
        n = largest_total(500, eps)
        assert skewed_sizes(n, eps)[1] <= 500 < skewed_sizes(n + 1, eps)[1]
    g = 0.1
    cap = data_capacity("datadriven", epsilon=1.0, gazebo_fraction=g, quick=True)
    plan = training_plan("datadriven", epsilon=1.0, n_total=4000, gazebo_fraction=g, seed=0,
                         quick=True)
    pool = make_transition_set(TransitionConfig(**plan["D"]), progress=False)
    n_r = skewed_sizes(cap, 1.0)[1]
    assert len(training_subset(pool, n_r, 0, g)) == n_r
    assert len(training_subset(pool, skewed_sizes(cap + 2, 1.0)[1], 0, g)) < \
        skewed_sizes(cap + 2, 1.0)[1]
