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
