"""Property-based fuzzing of the log loader and the ``diagnose`` command line (hypothesis).

Every input either loads or fails with the documented :class:`pinnvs.logs.LogError`: no
traceback, no other exception; the command line answers 0 or 2, never raises; and a log whose
columns are noise (a plausible hover's magnitudes, no physics in them) never yields a
significant finding. Bounded: a few hundred loader cases and a dozen diagnoses.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from pinnvs.logs import (IMAGE_COLUMNS, OPTIONAL_META, REQUIRED_COLUMNS, FlightLog, LogError,
                         load_log, sidecar_path)

META = {"mass": 1.5, "inertia": [0.015, 0.015, 0.03], "g": 9.8, "dt": 0.02}


def hover_frame(n: int = 300, seed: int = 0) -> pd.DataFrame:
    """A valid log table: a noisy hover at 2 m (no simulator needed)."""
    r = np.random.default_rng(seed)
    return pd.DataFrame({
        "t": np.arange(n) * 0.02, "x": r.normal(0, 0.01, n), "y": r.normal(0, 0.01, n),
        "z": 2.0 + r.normal(0, 0.01, n), **{c: r.normal(0, 0.02, n) for c in ("vx", "vy", "vz")},
        "qw": np.ones(n), "qx": np.zeros(n), "qy": np.zeros(n), "qz": np.zeros(n),
        **{c: r.normal(0, 0.005, n) for c in ("wx", "wy", "wz")},
        "thrust": 14.7 + r.normal(0, 0.1, n), **{c: r.normal(0, 1e-3, n) for c in ("mx", "my", "mz")}})


def noise_frame(seed: int, n: int = 400, scale: float = 1.0) -> pd.DataFrame:
    """Every column independent noise of a flight's magnitudes (random attitude each row)."""
    r = np.random.default_rng(seed)
    q = r.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return pd.DataFrame({
        "t": np.arange(n) * 0.02, **{c: scale * r.normal(0, 1, n) for c in ("x", "y", "z")},
        **{c: scale * r.normal(0, 0.5, n) for c in ("vx", "vy", "vz")},
        "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
        **{c: scale * r.normal(0, 1, n) for c in ("wx", "wy", "wz")},
        "thrust": np.abs(14.7 * (1 + 0.3 * r.normal(size=n))),
        **{c: scale * r.normal(0, 0.1, n) for c in ("mx", "my", "mz")}})


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10 ** 30, 10 ** 30)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=4), kids,
                                                               max_size=3), max_leaves=10)
cells = (st.floats(allow_nan=True, allow_infinity=True) | st.integers(-10 ** 20, 10 ** 20)
         | st.booleans() | st.text(max_size=5) | st.none())


@st.composite
def mutated_log(draw):
    df = hover_frame(int(draw(st.integers(3, 300))), seed=draw(st.integers(0, 3)))
    meta = json.loads(json.dumps(META))
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["cell", "column", "drop", "bool", "meta", "meta_drop",
                                     "image", "rows"]))
        col = draw(st.sampled_from(REQUIRED_COLUMNS))
        if col not in df.columns:
            df[col] = 0.0
        if kind == "cell":
            df[col] = df[col].astype(object)
            df.iloc[draw(st.integers(0, len(df) - 1)), df.columns.get_loc(col)] = draw(cells)
        elif kind == "column":
            df[col] = draw(st.sampled_from([0.0, -1.0, 1e300, -1e-300, np.nan, np.inf]))
        elif kind == "drop":
            df = df.drop(columns=[col])
        elif kind == "bool":
            x = pd.to_numeric(df[col], errors="coerce")
            df[col] = x > x.median()
        elif kind == "meta":
            key = draw(st.sampled_from(list(META) + list(OPTIONAL_META) + ["f", "x"]))
            meta[key] = draw(json_values)
        elif kind == "meta_drop":
            meta.pop(draw(st.sampled_from(list(META))), None)
        elif kind == "image":
            for c in IMAGE_COLUMNS[:draw(st.integers(1, 8))]:
                df[c] = draw(st.sampled_from([np.nan, 0.0, 1e9]))
        else:
            df = df.iloc[::-1].reset_index(drop=True) if draw(st.booleans()) else df.iloc[:1]
        if not len(df.columns):
            break
    return df, meta


def _loads_or_log_error(path, meta=None):
    try:
        out = load_log(path, meta)
    except LogError as exc:
        assert str(exc)
        return None
    assert isinstance(out, FlightLog)
    return out


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=mutated_log(), fmt=st.sampled_from([".csv", ".parquet"]))
def test_loader_fails_only_with_log_error(tmp_path, case, fmt):
    df, meta = case
    path = tmp_path / f"fuzz{fmt}"
    try:
        df.to_parquet(path, index=False) if fmt == ".parquet" else df.to_csv(path, index=False)
    except Exception:       # noqa: BLE001 - pyarrow cannot write some mixed columns: write CSV
        path = tmp_path / "fuzz.csv"
        df.to_csv(path, index=False)
    sidecar_path(path).write_text(json.dumps(meta))
    _loads_or_log_error(path)
    _loads_or_log_error(path, meta)


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0.0, 1.0), junk=st.binary(max_size=64),
       enc=st.sampled_from(["utf-8", "utf-16", "latin-1"]), fmt=st.sampled_from([".csv", ".parquet"]))
def test_corrupted_bytes_fail_only_with_log_error(tmp_path, cut, junk, enc, fmt):
    df = hover_frame(50)
    path = tmp_path / f"c{fmt}"
    if fmt == ".parquet":
        df.to_parquet(path, index=False)
        data = path.read_bytes()
    else:
        data = df.to_csv(index=False).encode(enc)
    k = int(cut * len(data))
    path.write_bytes(data[:k] + junk + data[k + len(junk):])
    side = json.dumps(META).encode(enc)
    j = int(cut * len(side))
    sidecar_path(path).write_bytes(side[:j] + junk[:4] + side[j:])
    _loads_or_log_error(path)


@pytest.fixture(scope="module")
def noise_counts():
    return {"runs": 0, "exit_0": 0, "exit_2": 0}


@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10 ** 6), scale=st.sampled_from([0.01, 0.1, 1.0]),
       fmt=st.sampled_from([".csv", ".parquet"]))
def test_cli_on_columns_of_noise_finds_nothing(tmp_path, noise_counts, seed, scale, fmt):
    from pinnvs.cli import main
    path = tmp_path / f"noise{fmt}"
    df = noise_frame(seed, scale=scale)
    df.to_parquet(path, index=False) if fmt == ".parquet" else df.to_csv(path, index=False)
    sidecar_path(path).write_text(json.dumps(META))
    out = tmp_path / "out.json"
    out.unlink(missing_ok=True)
    rc = main(["diagnose", str(path), "--json", str(out)])
    noise_counts["runs"] += 1
    noise_counts[f"exit_{rc}"] += 1
    assert rc in (0, 2)
    if rc == 0:
        res = json.loads(out.read_text())
        assert not [e["name"] for e in res["effects"] if e["significant"]], res["effects"]
        assert res["verdict"]["verdict"] != "explained" or all(
            (v is None or v < 1e-9) for v in res["error_beyond_noise_before"].values())
