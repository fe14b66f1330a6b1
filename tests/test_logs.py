"""Flight-log writing and validation (engineer B tests the lead's pinnvs.logs)."""
import json
import re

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


# -- input that fails cleanly ------------------------------------------------------------------
def _write(tmp_path, df, meta, name="run.csv"):
    path = tmp_path / name
    if path.suffix == ".parquet":
        df.to_parquet(path, index=False)
    else:
        df.to_csv(path, index=False)
    sidecar_path(path).write_text(json.dumps(meta))
    return path


def test_corrupt_files_become_log_errors_naming_the_file(log, tmp_path):
    good = _write(tmp_path, log.data, log.meta, "good.parquet")
    bad = tmp_path / "bad.parquet"
    data = good.read_bytes()
    bad.write_bytes(data[: len(data) // 2] + data[-8:])         # a Parquet file cut short
    sidecar_path(bad).write_text(json.dumps(log.meta))
    with pytest.raises(LogError, match="bad.parquet"):
        load_log(bad)
    utf16 = tmp_path / "utf16.csv"
    utf16.write_bytes(log.data.to_csv(index=False).encode("utf-16"))
    sidecar_path(utf16).write_text(json.dumps(log.meta))
    with pytest.raises(LogError, match="utf16.csv.*UTF-8"):
        load_log(utf16)
    folder = tmp_path / "dir.csv"
    folder.mkdir()
    with pytest.raises(LogError, match="dir.csv is not a file"):
        load_log(folder)
    p = _write(tmp_path, log.data, log.meta, "deep.csv")
    sidecar_path(p).write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(LogError, match="deep.json"):
        load_log(p)
    sidecar_path(p).write_text('{"mass": ' + "9" * 5000 + "}")
    with pytest.raises(LogError, match="deep.json"):
        load_log(p)
    sidecar_path(p).write_bytes(json.dumps(log.meta).encode("utf-16"))
    with pytest.raises(LogError, match="deep.json is not UTF-8"):
        load_log(p)
    sidecar_path(p).unlink()
    sidecar_path(p).mkdir()
    with pytest.raises(LogError, match="deep.json is not a file"):
        load_log(p)


@pytest.mark.parametrize("key,value,match", [
    ("mass", 1e-300, r"'mass' \[kg\].*plausible"),
    ("inertia", [1e-300, 0.015, 0.03], r"'inertia'.*plausible"),
    ("inertia", [0.015, 0.0015, 0.03], "triangle inequality"),
    ("g", 9810.0, r"'g'.*plausible"),
    ("arm_length", "0.225", r"'arm_length' \[m\] must be a number"),
    ("arm_length", -0.2, r"'arm_length' \[m\].*plausible"),
    ("max_rotor_thrust", float("nan"), r"'max_rotor_thrust' \[N\] must be finite"),
    ("R_body_cam", [[1, 0, 0], [0, 1, 0]], r"'R_body_cam'.*3x3"),
    ("R_body_cam", [[2, 0, 0], [0, 1, 0], [0, 0, 1]], "rotation matrix"),
    ("t_body_cam", [0.0, 0.0, 1e9], r"'t_body_cam' \[m\].*plausible"),
    ("t_body_range", [0.0, True, 0.0], r"'t_body_range'.*array of numbers"),
])
def test_every_sidecar_key_is_validated(log, key, value, match):
    with pytest.raises(LogError, match=match):
        FlightLog(log.data.copy(), {**log.meta, key: value})


def test_bool_columns_never_positive_thrust_and_implausible_values(log, tmp_path):
    df = log.data.copy()
    df["vx"] = df["vx"] > 0
    with pytest.raises(LogError, match=r"'vx' \[m/s\] holds True/False"):
        FlightLog(df, dict(log.meta))
    for thrust in (0.0, -14.7):
        with pytest.raises(LogError, match=r"'thrust' \[N\] is positive in 0"):
            FlightLog(log.data.assign(thrust=thrust), dict(log.meta))
    for col, val, match in (("x", 1e12, r"'x' \[m\] has an implausible value 1e\+12 at row 3"),
                            ("wy", 5e3, r"'wy' \[rad/s\] has an implausible"),
                            ("thrust", 1e6, r"'thrust' \[N\] has an implausible"),
                            ("mz", 1e5, r"'mz' \[N m\] has an implausible")):
        df = log.data.copy()
        df.loc[3, col] = val
        with pytest.raises(LogError, match=match):
            FlightLog(df, dict(log.meta))


def test_diagnose_refuses_to_overwrite_its_inputs_and_checks_outputs_first(log, tmp_path, capsys):
    from pinnvs.cli import main
    path = _write(tmp_path, log.data, log.meta, "run.csv")
    before = path.read_bytes(), sidecar_path(path).read_bytes()
    for out in (path, sidecar_path(path)):
        assert main(["diagnose", str(path), "--json", str(out)]) == 2
        assert "refusing to overwrite" in capsys.readouterr().err
        assert main(["diagnose", str(path), "--report", str(out)]) == 2
    assert (path.read_bytes(), sidecar_path(path).read_bytes()) == before
    (tmp_path / "adir").mkdir()
    assert main(["diagnose", str(path), "--json", str(tmp_path / "adir")]) == 2
    assert "is a folder" in capsys.readouterr().err
    blocked = tmp_path / "file"
    blocked.write_text("x")
    assert main(["diagnose", str(path), "--json", str(blocked / "out.json")]) == 2
    err = capsys.readouterr().err
    assert "cannot write" in err and "nothing was analysed" in err
    for bad in ("nan", "-1", "100"):
        assert main(["diagnose", str(path), "--smooth", bad]) == 2
        assert "--smooth must be a window in [0.05, 2] s" in capsys.readouterr().err


def test_a_failed_diagnosis_keeps_the_earlier_result_and_says_so(log, tmp_path, capsys):
    from pinnvs.cli import main
    path = _write(tmp_path, log.data.drop(columns=["vz"]), log.meta, "run.csv")
    out = tmp_path / "out.json"
    out.write_text('{"earlier": true}')
    assert main(["diagnose", str(path), "--json", str(out)]) == 2
    assert out.read_text() == '{"earlier": true}'
    assert "left as it was: it is from an earlier run" in capsys.readouterr().err
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_write_text_atomic_leaves_the_old_file_on_failure(tmp_path):
    from pinnvs.logs import write_text_atomic
    p = tmp_path / "a.json"
    write_text_atomic(p, "old")
    with pytest.raises(TypeError):
        write_text_atomic(p, 12345)          # not text: nothing replaced
    assert p.read_text() == "old" and sorted(x.name for x in tmp_path.iterdir()) == ["a.json"]


def _tagged(log, tag, n_rows):
    """The first ``n_rows`` of ``log`` with ``tag`` in its sidecar (which writer saved it)."""
    return FlightLog(log.data.iloc[:n_rows].reset_index(drop=True), {**log.meta, "writer": tag})


def _left_temporaries(folder):
    return [p.name for p in folder.iterdir() if ".tmp" in p.name or p.name.startswith(".")]


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_logs_saved_concurrently_to_one_folder_are_all_complete(log, tmp_path, suffix):
    """Two writers at once (threads), each saving its own log to its own file and to one
    shared file of the same folder, over and over: no collision of temporary names, every
    file complete, the shared file one writer's table with that writer's sidecar, nothing
    temporary left."""
    import threading

    logs = {"a": _tagged(log, "a", len(log) - 7), "b": _tagged(log, "b", len(log) // 2)}
    shared = tmp_path / f"shared{suffix}"
    barrier, errors = threading.Barrier(2), []

    def writer(tag):
        try:
            barrier.wait()
            for _ in range(12):
                save_log(logs[tag], shared)
                save_log(logs[tag], tmp_path / f"own_{tag}{suffix}")
        except BaseException as exc:          # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(t,)) for t in logs]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert errors == []
    for tag, want in logs.items():
        back = load_log(tmp_path / f"own_{tag}{suffix}")
        assert back.meta["writer"] == tag and len(back) == len(want)
        assert np.allclose(back.data.to_numpy(float), want.data.to_numpy(float), rtol=1e-8,
                           equal_nan=True)
    back = load_log(shared)
    assert len(back) == len(logs[back.meta["writer"]])      # a consistent pair
    assert _left_temporaries(tmp_path) == []


def test_a_failed_save_leaves_the_previous_log_intact(log, tmp_path, monkeypatch):
    """A table write that fails half-way, or a sidecar value JSON cannot hold, leaves the
    previous log and sidecar as they were, and no temporary file."""
    import pandas as pd

    path = save_log(_tagged(log, "old", len(log)), tmp_path / "run.parquet")
    before = (path.read_bytes(), sidecar_path(path).read_bytes())

    def half_then_fail(self, tmp, **kw):
        with open(tmp, "wb") as fh:
            fh.write(b"PAR1 half a table")
        raise OSError("disk full")

    with monkeypatch.context() as m:
        m.setattr(pd.DataFrame, "to_parquet", half_then_fail)
        with pytest.raises(OSError, match="disk full"):
            save_log(_tagged(log, "new", 20), path)
    assert (path.read_bytes(), sidecar_path(path).read_bytes()) == before
    with pytest.raises(TypeError, match="not JSON serialisable"):
        save_log(FlightLog(log.data.iloc[:20], {**log.meta, "writer": object()}), path)
    assert (path.read_bytes(), sidecar_path(path).read_bytes()) == before
    assert load_log(path).meta["writer"] == "old" and len(load_log(path)) == len(log)
    assert _left_temporaries(tmp_path) == []


def test_write_text_atomic_gives_the_umask_permissions_not_0600(tmp_path):
    """``--json`` results are written through ``logs.write_text_atomic`` (one function,
    :mod:`pinnvs.atomic`): the file gets the user's usual permissions (mkstemp alone leaves
    0600, unreadable to the group that shares the results); a replaced file too."""
    import os
    from pinnvs.logs import write_text_atomic
    old = os.umask(0o022)
    try:
        p = write_text_atomic(tmp_path / "r.json", "{}")
        assert (p.stat().st_mode & 0o777) == 0o644
        os.umask(0o002)
        write_text_atomic(p, "{}")
        assert (p.stat().st_mode & 0o777) == 0o664
    finally:
        os.umask(old)


def test_broken_pipe_exits_quietly():
    import subprocess
    import sys
    # a command whose reader has gone away (``| head``): the write raises BrokenPipeError
    code = ("import pinnvs.params_cli as m, sys\n"
            "def run(args):\n    raise BrokenPipeError(32, 'Broken pipe')\n"
            "m.run = run\nfrom pinnvs.cli import main\nsys.exit(main(['params']))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 1 and proc.stderr == "", proc.stderr


@pytest.mark.parametrize("flag,value,match", [
    ("--duration", "nan", r"--duration must be a finite number in \[0.1, 600\] s"),
    ("--duration", "-1", r"--duration must be"),
    ("--altitude", "1e9", r"--altitude must be a finite number in \[0.5, 20\] m"),
    ("--speed", "inf", r"--speed must be a finite number in \[0, 3\] m/s"),
    ("--radius", "0", r"--radius must be"),
    ("--log-hz", "0", r"--log-hz must be a finite number in \[0.5, 50\] Hz"),
    ("--log-hz", "7", r"--log-hz 7 must divide the 50 Hz outer loop"),
])
def test_simulate_arguments_are_checked_with_the_allowed_range(tmp_path, capsys, flag, value,
                                                                match):
    from pinnvs.cli import main
    out = tmp_path / "x.parquet"
    assert main(["simulate", "--no-progress", "--out", str(out), flag, value]) == 2
    assert re.search(match, capsys.readouterr().err)
    assert not out.exists()
