"""Flight-log writing and validation (engineer B tests the lead's pinnvs.logs)."""
import json

import numpy as np
import pytest

from pinnvs.logs import FlightLog, LogError, load_log, save_log, sidecar_path
from pinnvs.sim.runner import fly


@pytest.fixture(scope="module")
def log():
    return fly(duration_s=1.0, trajectory="circle")


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_round_trip(log, tmp_path, suffix):
    path = save_log(log, tmp_path / f"run{suffix}")
    assert sidecar_path(path).exists()
    back = load_log(path)
    assert list(back.data.columns) == list(log.data.columns)
    assert np.allclose(back.data.to_numpy(float), log.data.to_numpy(float), rtol=1e-8,
                       equal_nan=True)
    assert back.meta == json.loads(json.dumps(log.meta))
    # the sidecar holds the nominal vehicle and camera
    for k in ("mass", "inertia", "g", "dt", "f", "width", "height", "marker_size"):
        assert k in back.meta


def _bad(tmp_path, log, mutate_df=None, mutate_meta=None):
    df = log.data.copy()
    meta = json.loads(json.dumps(log.meta))
    if mutate_df:
        df = mutate_df(df)
    if mutate_meta:
        meta = mutate_meta(meta)
    path = tmp_path / "bad.csv"
    df.to_csv(path, index=False)
    if meta is not None:
        sidecar_path(path).write_text(json.dumps(meta))
    return path


def test_validation_errors_name_column_and_row(log, tmp_path):
    p = _bad(tmp_path, log, lambda d: d.drop(columns=["vy"]))
    with pytest.raises(LogError, match=r"'vy' \[m/s\]"):
        load_log(p)

    def nan_row(d):
        d.loc[7, "wx"] = np.nan
        return d
    with pytest.raises(LogError, match=r"'wx' \[rad/s\].*row 7"):
        load_log(_bad(tmp_path, log, nan_row))

    def back_in_time(d):
        d.loc[5, "t"] = d.loc[4, "t"]
        return d
    with pytest.raises(LogError, match=r"'t' \[s\] must be strictly increasing.*row 5"):
        load_log(_bad(tmp_path, log, back_in_time))

    def bad_quat(d):
        d.loc[9, "qw"] = 0.5
        return d
    with pytest.raises(LogError, match=r"unit quaternion.*row 9"):
        load_log(_bad(tmp_path, log, bad_quat))


def test_sidecar_errors(log, tmp_path):
    p = _bad(tmp_path, log, mutate_meta=lambda m: None)
    sidecar_path(p).unlink(missing_ok=True)
    with pytest.raises(LogError, match="sidecar not found"):
        load_log(p)
    p = _bad(tmp_path, log, mutate_meta=lambda m: {k: v for k, v in m.items() if k != "mass"})
    with pytest.raises(LogError, match=r"'mass' \[kg\]"):
        load_log(p)
    p = _bad(tmp_path, log, mutate_meta=lambda m: {**m, "inertia": [0.1, 0.2]})
    with pytest.raises(LogError, match="inertia"):
        load_log(p)
    sidecar_path(p).write_text("{not json")
    with pytest.raises(LogError, match="not valid JSON"):
        load_log(p)


def test_unit_errors_are_named(log, tmp_path):
    # t in milliseconds
    p = _bad(tmp_path, log, lambda d: d.assign(t=d["t"] * 1000.0))
    with pytest.raises(LogError, match=r"'t' \[s\].*ms"):
        load_log(p)
    # a sidecar dt that does not match the rows
    p = _bad(tmp_path, log, mutate_meta=lambda m: {**m, "dt": 0.5})
    with pytest.raises(LogError, match=r"'dt' \[s\] is 0.5"):
        load_log(p)
    # mass in grams
    p = _bad(tmp_path, log, mutate_meta=lambda m: {**m, "mass": 1500.0})
    with pytest.raises(LogError, match=r"'thrust' \[N\].*'mass' in kg"):
        load_log(p)
    # normalised thrust (0..1) instead of newtons
    p = _bad(tmp_path, log, lambda d: d.assign(thrust=d["thrust"] / 32.0))
    with pytest.raises(LogError, match=r"not normalised"):
        load_log(p)
    # an incomplete target set
    p = _bad(tmp_path, log, lambda d: d.drop(columns=["tvx", "tvy"]))
    with pytest.raises(LogError, match=r"missing: tvx, tvy"):
        load_log(p)


def test_simulate_refuses_to_overwrite_and_checks_the_folder_first(tmp_path, capsys):
    from pinnvs.cli import main

    out = tmp_path / "run.parquet"
    args = ["simulate", "--duration", "0.5", "--no-progress", "--out", str(out)]
    assert main(args) == 0
    before = out.read_bytes(), sidecar_path(out).read_text()
    assert main(args) == 2                                   # refused, nothing flown
    assert "exists" in capsys.readouterr().err
    assert (out.read_bytes(), sidecar_path(out).read_text()) == before
    # a sidecar left by another log of the same stem is protected too
    other = tmp_path / "run.csv"
    assert main(["simulate", "--duration", "0.5", "--no-progress", "--out", str(other)]) == 2
    assert not other.exists()
    assert main(args + ["--force", "--seed", "1"]) == 0      # replaced on request
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    assert main(["simulate", "--duration", "0.5", "--no-progress",
                 "--out", str(blocked / "x.parquet")]) == 2
    assert "cannot write" in capsys.readouterr().err
