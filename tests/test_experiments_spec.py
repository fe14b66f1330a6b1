"""Experiment specs, the result store and the runner (short PID flights)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest

from pinnvs.experiments.runner import NotAvailable, availability, compute, run_spec, resolve_model
from pinnvs.experiments.spec import ExperimentSpec, SpecError
from pinnvs.experiments.store import ResultStore

TINY = dict(duration_s=3.0, camera="projected")


def test_spec_is_hashable_and_its_key_is_stable():
    a = ExperimentSpec(trajectory="circle", radius_m=2, speed_mps=1)
    b = ExperimentSpec(trajectory="circle", radius_m=2.0, speed_mps=1.0)
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    assert a.key("c0") == b.key("c0")
    assert a.key("c0") != a.key("c1")                       # the code is part of the key
    assert a.key("c0") != a.replace(seed=1).key("c0")
    assert ExperimentSpec.from_dict(json.loads(a.canonical_json())) == a
    # the data-set fields mean nothing for the nominal model: one canonical value
    assert ExperimentSpec(epsilon=0.5) == ExperimentSpec()
    s = ExperimentSpec(controller="nmpc", model="pinn", epsilon=0.5, reference="nmpc")
    assert s.epsilon == 0.5 and s.reference_spec() == ExperimentSpec(controller="nmpc",
                                                                     reference="nmpc")
    assert s.reference_spec().is_reference and not s.is_reference


@pytest.mark.parametrize("kw, match", [
    (dict(trajectory="spiral"), "trajectory must be one of circle"),
    (dict(speed_mps=0.0), r"speed_mps \[m/s\] must be > 0"),
    (dict(radius_m=-1.0), r"radius_m \[m\] must be > 0"),
    (dict(duration_s=math.nan), "duration_s must be a finite number"),
    (dict(controller="nmpc", model="pinn", epsilon=0.0), r"epsilon .* must be in \(0, 1\]"),
    (dict(controller="nmpc", model="pinn", epsilon=1.5), r"epsilon .* must be in \(0, 1\]"),
    (dict(controller="nmpc", model="pinn", n_total=1), "n_total"),
    (dict(controller="pid", model="pinn"), "must be 'nominal' with the PID"),
    (dict(model="resnet"), "model must be one of"),
    (dict(effects="storm"), "effects must be one of none"),
    (dict(focal_scale=0.0), "focal_scale"),
    (dict(seed=-1), "seed must be an integer"),
    (dict(controller="lqr"), "controller must be one of pid, nmpc"),
])
def test_invalid_specs_are_named(kw, match):
    with pytest.raises(SpecError, match=match):
        ExperimentSpec(**kw)


def test_unknown_fields_are_refused():
    with pytest.raises(SpecError, match="unknown field.*wind"):
        ExperimentSpec.from_dict({"wind": 3})


def test_store_round_trip_is_exact_and_atomic(tmp_path):
    store = ResultStore(tmp_path, code="c0")
    spec = ExperimentSpec(seed=3)
    result = {"dtw_m": 0.1 + 0.2, "rms_m": math.inf, "status": "ok", "n_fallbacks": None}
    track = pd.DataFrame({c: [0.1, 1 / 3, 2e-17] for c in ("t", "x", "y", "z", "tx", "ty")})
    track["visible"] = [1, 0, 1]
    assert spec not in store
    got = store.put(spec, result, track, {"wall_s": 1.0})
    assert spec in store and got.result == result
    back = store.get(spec, track=True)
    assert back.result["dtw_m"] == 0.1 + 0.2 and back.result["rms_m"] == math.inf
    pd.testing.assert_frame_equal(back.track, track, check_exact=True)
    # nothing but the two files, no temporaries left behind
    assert sorted(p.suffix for p in tmp_path.rglob("*") if p.is_file()) == [".json", ".parquet"]
    # another code hash does not see the entry
    assert spec not in ResultStore(tmp_path, code="c1")
    with pytest.raises(ValueError, match="lacks the column"):
        store.put(spec.replace(seed=4), result, track.drop(columns=["tx"]))
    assert spec.replace(seed=4) not in store          # a failed write leaves no entry


def test_a_failed_write_keeps_the_old_entry(tmp_path, monkeypatch):
    store = ResultStore(tmp_path, code="c0")
    spec = ExperimentSpec()
    store.put(spec, {"dtw_m": 1.0})

    def boom(*a, **k):
        raise OSError("disk full")
    monkeypatch.setattr("pinnvs.experiments.store.os.replace", boom)
    with pytest.raises(OSError, match="disk full"):
        store.put(spec, {"dtw_m": 2.0})
    monkeypatch.undo()
    assert store.get(spec).result == {"dtw_m": 1.0}
    assert not list(tmp_path.rglob("*.tmp"))          # the temporary file is cleaned up


def test_missing_parts_are_named_not_faked(monkeypatch):
    # a build without the NMPC module and without a learned model class: each is named
    from pinnvs.experiments import runner
    monkeypatch.setattr(runner, "NMPC_HOOK",
                        ("pinnvs.control.no_such_mpc", "experiment_controller"))
    monkeypatch.setattr(runner, "NMPC_CLASS", ("pinnvs.control.no_such_mpc", "NMPCController"))
    monkeypatch.setattr(runner, "LEARN_HOOK", ("pinnvs.learn", "no_such_function"))
    monkeypatch.setattr(runner, "LEARN_CLASSES", {**runner.LEARN_CLASSES, "pinn": "NoSuchNet"})
    spec = ExperimentSpec(controller="nmpc", model="pinn", reference="nmpc", **TINY)
    reason = availability(spec)
    assert "pinnvs.learn.NoSuchNet()" in reason and "module pinnvs.control.no_such_mpc" in reason
    with pytest.raises(NotAvailable, match="NoSuchNet"):
        resolve_model(spec)
    with pytest.raises(NotAvailable, match="no_such_mpc"):
        compute(spec.replace(model="nominal"))
    assert availability(ExperimentSpec(**TINY)) is None          # the PID needs neither


def test_pid_flight_is_cached_and_its_percent_is_against_its_reference(tmp_path):
    store = ResultStore(tmp_path)
    spec = ExperimentSpec(trajectory="circle", seed=1, **TINY)
    first = run_spec(spec, store)
    assert not first.cached and first.status == "ok"
    assert first.percent_dtw == 100.0                     # the PID is its own reference
    assert 0.0 < first.dtw_m < first.rms_m < 1.0
    again = run_spec(spec, store)
    assert again.cached and again.dtw_m == first.dtw_m
    # recomputed from scratch: bit-identical metrics and track (same seed, same code)
    r1, t1, _ = compute(spec)
    entry = store.get(spec, track=True)
    assert r1 == entry.result
    pd.testing.assert_frame_equal(t1.reset_index(drop=True), entry.track, check_exact=True)
    # a camera 70 % off is another flight (its own PID reference), and it is flown differently
    off = run_spec(spec.replace(focal_scale=1.7), store)
    assert off.spec.is_reference and off.dtw_m != first.dtw_m


def test_nominal_nmpc_reference_reports_its_fallbacks(tmp_path):
    spec = ExperimentSpec(controller="nmpc", reference="nmpc", duration_s=3.0, seed=2)
    if availability(spec) is not None:
        pytest.skip(availability(spec))
    out = run_spec(spec, ResultStore(tmp_path))
    assert out.spec.is_reference and out.percent_dtw == 100.0 and out.status == "ok"
    ticks = ResultStore(tmp_path).get(spec).result["ticks"]
    outer = {k: v for k, v in ticks.items() if k != "solver_failures"}
    assert sum(outer.values()) == 150                       # 3 s at 50 Hz, every tick counted
    assert out.n_fallbacks == sum(v for k, v in outer.items() if k != "solver")


def test_code_hash_leaves_out_only_the_modules_that_read_results(tmp_path):
    """A copy of the package hashes as the package does; an edit to the tables from the store
    (``experiments/results.py``) keeps the hash, an edit to a module that flies changes it."""
    import shutil

    import pinnvs
    from pinnvs.experiments.spec import NOT_IN_RESULTS, code_hash, package_hash

    src = Path(pinnvs.__file__).resolve().parent
    copy = tmp_path / "pinnvs"
    shutil.copytree(src, copy, ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.c"))
    assert package_hash(copy) == code_hash()
    for rel in NOT_IN_RESULTS:
        assert (copy / rel).is_file(), rel                       # no stale name in the list
    with open(copy / "experiments" / "results.py", "a") as f:
        f.write("\n# a new way to judge a table\n")
    assert package_hash(copy) == code_hash()
    with open(copy / "experiments" / "runner.py", "a") as f:
        f.write("\n# a change to how a flight is flown\n")
    assert package_hash(copy) != code_hash()


def test_a_flight_imports_none_of_the_modules_left_out_of_the_code_hash(tmp_path):
    """What :data:`NOT_IN_RESULTS` leaves out of the key must not take part in a result: a
    fresh process that runs a spec (NMPC and its reference) through the store, and imports
    the sweep and Fig. 7's search, has loaded none of those modules."""
    import subprocess
    import sys

    code = f"""
import sys
from pinnvs.experiments import fig7, datafactor, sweep          # noqa: F401
from pinnvs.experiments.runner import run_spec
from pinnvs.experiments.spec import ExperimentSpec, NOT_IN_RESULTS
from pinnvs.experiments.store import ResultStore
spec = ExperimentSpec(trajectory="circle", controller="nmpc", reference="nmpc", quick=True,
                      duration_s=3.0, camera="projected")
out = run_spec(spec, ResultStore({str(tmp_path)!r}, code="c0"))
assert out.dtw_m >= 0.0
mods = ["pinnvs." + r[:-3].replace("/", ".") for r in NOT_IN_RESULTS]
print(sorted(m for m in mods if m in sys.modules))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "[]"
