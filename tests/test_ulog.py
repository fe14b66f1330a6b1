"""PX4 ULog import: the two public pyulog samples (not ours, not our simulator's), and the
conversion checked against PX4's own conventions (NED/FRD) and the SITL ground truth."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from pinnvs.frames import quat_to_euler
from pinnvs.logs import LogError, load_log, sidecar_path
from pinnvs.px4.ulog import read_ulog, ulog_to_log, ulog_topics

FIX = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "ulog"
if not FIX.is_dir():
    FIX = Path("/work/shared/fixtures/ulog")
SITL = FIX / "px4_sitl_tagged_groundtruth.ulg"
OLD = FIX / "px4_2017_appended.ulg"
pytestmark = pytest.mark.skipif(not SITL.is_file(), reason="ULog fixtures not present")


def _yaw_ned(q):
    """PX4's yaw (NED, from north towards east) of its FRD->NED quaternion: computed here
    from PX4's own formula, not through pinnvs.frames."""
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@pytest.mark.parametrize("path,rate_topic", [(SITL, "vehicle_angular_velocity"),
                                             (OLD, "vehicle_attitude")])
def test_fixtures_convert_in_our_frames(path, rate_topic):
    log = ulog_to_log(path)
    m = log.meta
    assert m["topics"]["rates"] == rate_topic and m["topics"]["commands"] == "actuator_controls_0"
    assert m["airborne"] is False          # both sit on the ground: said, not diagnosed
    assert m["assumed"] == ["mass", "inertia"] and "per unit mass" in m["thrust_units"]
    assert "zero-order hold" in m["resampling"] and m["hover_thrust_source"] == "MPC_THR_HOVER"
    topics = ulog_topics(read_ulog(path))
    lp, att = topics["vehicle_local_position"], topics["vehicle_attitude"]
    t_abs = log.t + m["t0_log_s"]
    # position: ENU z is minus PX4's NED z; x (east) is PX4's y
    z_ned = np.interp(t_abs, lp["timestamp"] * 1e-6, lp["z"])
    y_ned = np.interp(t_abs, lp["timestamp"] * 1e-6, lp["y"])
    assert np.allclose(log.col("z"), -z_ned, atol=1e-6)
    assert np.allclose(log.col("x"), y_ned, atol=1e-6)
    # heading: ENU yaw = pi/2 - NED yaw (PX4's formula on its own quaternion)
    k = len(att["timestamp"]) // 2
    t_k = att["timestamp"][k] * 1e-6
    i = int(np.argmin(np.abs(t_abs - t_k)))
    yaw_ned = _yaw_ned([att[f"q[{j}]"][k] for j in range(4)])
    yaw_enu = quat_to_euler(log.q_wb[i])[2]
    d = (yaw_enu - (math.pi / 2 - yaw_ned) + math.pi) % (2 * math.pi) - math.pi
    assert abs(d) < 0.02


def test_sitl_estimator_and_ground_truth_agree_after_conversion():
    est = ulog_to_log(SITL, rate_hz=50.0)
    gt = ulog_to_log(SITL, rate_hz=50.0, groundtruth=True)
    assert gt.meta["topics"]["position"] == "vehicle_local_position_groundtruth"
    ta, tb = est.t + est.meta["t0_log_s"], gt.t + gt.meta["t0_log_s"]
    lo, hi = max(ta[0], tb[0]), min(ta[-1], tb[-1])
    assert hi - lo > 5.0
    tt = np.linspace(lo, hi, 200)
    for col, tol in (("x", 0.05), ("y", 0.05), ("z", 0.05), ("vx", 0.03), ("vy", 0.03),
                     ("vz", 0.03)):
        a = np.interp(tt, ta, est.col(col))
        b = np.interp(tt, tb, gt.col(col))
        assert np.max(np.abs(a - b)) < tol, col
    qa = np.array([est.q_wb[int(np.argmin(np.abs(ta - x)))] for x in tt])
    qb = np.array([gt.q_wb[int(np.argmin(np.abs(tb - x)))] for x in tt])
    ang = 2 * np.degrees(np.arccos(np.clip(np.abs(np.sum(qa * qb, axis=1)), 0, 1)))
    assert np.max(ang) < 2.0


def test_convert_and_diagnose_the_fixtures_from_the_command_line(tmp_path, capsys):
    from pinnvs.cli import main
    for path in (SITL, OLD):
        out = tmp_path / (path.stem + ".parquet")
        assert main(["logs", "convert", str(path), str(out), "--mass", "1.5"]) == 0
        assert "never airborne" in capsys.readouterr().out
        back = load_log(out)
        assert back.meta["mass"] == 1.5 and back.meta["assumed"] == ["inertia"]
        assert main(["logs", "convert", str(path), str(out)]) == 2     # refuses to overwrite
        res = tmp_path / "res.json"
        assert main(["diagnose", str(path), "--json", str(res)]) == 0
        said = capsys.readouterr().out
        assert "never airborne" in said and "nothing to diagnose" in said
        assert json.loads(res.read_text())["verdict"]["verdict"] == "not airborne"
        assert main(["diagnose", str(out)]) == 0


def test_a_corrupt_ulog_is_a_log_error(tmp_path):
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(SITL.read_bytes()[:5000])
    with pytest.raises(LogError, match="bad.ulg"):
        ulog_to_log(bad)
    junk = tmp_path / "junk.ulg"
    junk.write_bytes(b"not a ulog" * 100)
    with pytest.raises(LogError, match="junk.ulg"):
        load_log(junk)


def test_sim_to_ulog_to_diagnose_round_trip(tmp_path):
    """The PX4 stub's autopilot logs its flight as PX4 does (NED/FRD, normalised setpoints,
    MPC_THR_HOVER); read back, the log agrees with the companion's own log of the same flight
    (states to float32, commands too), and the diagnosis finds the hidden torque bias."""
    from pinnvs.cli import main
    from pinnvs.control.pid import ImagePID
    from pinnvs.effects.catalog import TorqueBias
    from pinnvs.px4.autopilot import make_autopilot
    from pinnvs.px4.companion import fly_offboard
    from pinnvs.px4.inprocess import InProcessFlight
    from pinnvs.px4.ulog import UlogRecorder
    ap = make_autopilot(start_altitude_m=4.0, trajectory="lemniscate",
                        effects=[TorqueBias(com_x_m=0.008, com_y_m=-0.006)], seed=0)
    ap.ulog = UlogRecorder(ap.params)
    companion = fly_offboard(InProcessFlight(ap), ImagePID(altitude_m=4.0), 20.0)
    path = ap.ulog.write(tmp_path / "flight.ulg")
    ul = ulog_to_log(path, meta={"mass": 1.5, "inertia": [0.015, 0.015, 0.03], "g": 9.8})
    assert ul.meta["topics"]["commands"] == "vehicle_thrust_setpoint, vehicle_torque_setpoint"
    assert ul.meta["airborne"] and ul.meta["max_rotor_thrust"] == pytest.approx(8.0, rel=1e-3)
    t_ul = ul.t + ul.meta["t0_log_s"]
    for c, tol in (("x", 1e-5), ("vz", 1e-5), ("qx", 1e-6), ("wy", 1e-5), ("thrust", 1e-5),
                   ("mx", 1e-6), ("mz", 1e-6)):
        a = np.interp(companion.t, t_ul, ul.col(c))
        assert np.max(np.abs(a - companion.col(c))) < tol * max(1.0, np.abs(a).max()), c
    assert main(["diagnose", str(path), "--mass", "1.5", "--inertia", "0.015", "0.015",
                 "0.03", "--json", str(tmp_path / "d.json")]) == 0
    res = json.loads((tmp_path / "d.json").read_text())
    first = res["effects"][0]
    assert first["name"] == "torque_bias" and first["significant"]
    assert first["params"]["com_x_m"] == pytest.approx(0.008, rel=0.05)
    assert first["params"]["com_y_m"] == pytest.approx(-0.006, rel=0.05)
    assert [e["name"] for e in res["effects"] if e["significant"]] == ["torque_bias"]
