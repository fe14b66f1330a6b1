"""Closed-loop reliability of the NMPC (pinnvs.control.mpc.reliability): seeded starts over the
envelope flown in the simulator, every command audited, injected solver failures and a NaN
model taken by the fallbacks."""
import json
import math

import numpy as np
import pytest

from pinnvs.control.base import Command, Controller
from pinnvs.control.mpc import reliability as R
from pinnvs.frames import euler_to_quat, quat_to_euler


@pytest.fixture(scope="module")
def ics():
    return R.random_initial_conditions(5, seed=3)


def test_initial_conditions_are_seeded_and_in_the_envelope(ics):
    again = R.random_initial_conditions(5, seed=3)
    assert again == ics
    assert R.random_initial_conditions(5, seed=4) != ics
    for ic in ics:
        assert 1.0 <= ic.h_cam_m <= 8.0
        assert np.all(np.abs(ic.v_world_mps) <= 1.5) and np.all(np.abs(ic.w_body_radps) <= 1.0)
        assert np.all(np.abs(ic.tilt_rad) <= math.radians(20.0))
        assert abs(ic.uv_px[0]) <= 160 and abs(ic.uv_px[1]) <= 120
    with pytest.raises(ValueError, match="h_range_m"):
        R.random_initial_conditions(1, h_range_m=(3.0, 2.0))


def test_the_simulator_starts_where_the_draw_says(ics):
    """The flight's first log row is the drawn start: position, velocity, attitude, body rate,
    and the marker's image around the drawn pixel (the corners' mean is within a few pixels
    of the centre's projection under perspective)."""
    from pinnvs.sim.runner import fly

    for ic in ics[:3]:
        log = fly(trajectory=R._static_path(), altitude_m=ic.altitude_m, duration_s=0.04,
                  start_offset_m=ic.offset_m, start_yaw_rad=ic.yaw_rad,
                  start_v_world_mps=ic.v_world_mps, start_tilt_rad=ic.tilt_rad,
                  start_w_body_radps=ic.w_body_radps)
        r = log.data.iloc[0]
        assert r.z == pytest.approx(ic.altitude_m, abs=1e-9)
        assert r.x - r.tx == pytest.approx(ic.offset_m[0], abs=1e-9)
        assert [r.vx, r.vy, r.vz] == pytest.approx(list(ic.v_world_mps), abs=1e-9)
        assert [r.wx, r.wy, r.wz] == pytest.approx(list(ic.w_body_radps), abs=1e-9)
        eul = quat_to_euler(np.array([r.qw, r.qx, r.qy, r.qz]))
        assert eul == pytest.approx([*ic.tilt_rad, ic.yaw_rad], abs=1e-9)
        assert r.visible == 1
        uv = np.array([r[c] for c in ("u1", "v1", "u2", "v2", "u3", "v3", "u4", "v4")])
        assert np.hypot(*(uv.reshape(4, 2).mean(axis=0) - ic.uv_px)) < 5.0


class _Scripted(Controller):
    """Sends given commands in turn."""

    def __init__(self, cmds):
        self.cmds, self.k = cmds, 0

    def update(self, obs):
        self.k += 1
        return self.cmds[self.k - 1]


def test_the_audit_sees_non_finite_and_tilted_commands():
    tilt = math.radians(25.0)
    audit = R.CommandAudit(_Scripted([
        Command(9.0, q_des_wb=euler_to_quat(0.0, tilt, 0.3)),
        Command(math.nan, q_des_wb=euler_to_quat(0.0, 0.0, 0.0)),
        Command(9.0, w_des_body=np.array([0.0, np.inf, 0.0])),
        Command(9.0, q_des_wb=euler_to_quat(0.0, 0.0, 0.0), yaw_rate_des=math.nan)]))
    for _ in range(4):
        audit.update(None)
    (t0, a0, f0), (_, _, f1), (_, a2, f2), (_, _, f3) = audit.records
    assert t0 == 9.0 and a0 == pytest.approx(tilt, abs=1e-12) and f0
    assert not f1 and not f2 and not f3 and math.isnan(a2)


def test_converged_from():
    t = np.arange(0, 2.0, 0.02)
    ok = t > 1.0
    assert R._converged_from(t, ok) == pytest.approx(t[np.argmax(ok)])
    assert math.isnan(R._converged_from(t, t > 1.8))          # held less than 0.5 s
    assert math.isnan(R._converged_from(t, t < 1.9))          # not at the end


def test_closed_loop_flights_never_send_a_bad_command(ics):
    """Nominal model, RTI: from each start no non-finite number, no input outside U, no thrust
    outside the rotors' range, no setpoint tilted beyond U, no solver failure; the loop brings
    the marker to the image centre at the desired height (8 s)."""
    rows = R.reliability_flights(ics, duration_s=8.0)
    c = R.summarize(rows)
    assert c["flights"] == len(ics)
    assert c["nonfinite"] == c["u_outside_U"] == c["thrust_outside"] == c["tilt_outside"] == 0
    assert c["solver_failures"] == 0 and c["status_not_ok"] == 0
    assert c["ticks_solver"] > 0.6 * c["ticks"]        # the PID flies while the marker is out
    assert c["visible_at_end"] == len(ics)
    assert c["converged"] >= len(ics) - 1
    for r in rows:
        assert r["final_centre_px"] < 5.0 and abs(r["final_h_err_m"]) < 0.1


def test_injected_failures_and_a_nan_model_are_caught(ics):
    """Seeded injected failures (raises and NaN plans) each become a fallback tick (shifted
    plan first); a model returning NaN leaves every tick to the PID; nothing non-finite and
    no thrust outside the rotors' range is ever sent."""
    rows = R.reliability_flights(ics[:3], fault="solver", duration_s=3.0)
    c = R.summarize(rows)
    assert c["injected"] > 10 and c["solver_failures"] == c["injected"]
    assert c["failures_caught"] == c["solver_failures"]
    assert c["ticks_shifted_plan"] >= 0.8 * c["injected"]
    assert c["nonfinite"] == c["u_outside_U"] == c["thrust_outside"] == c["tilt_outside"] == 0
    nan_rows = R.reliability_flights(ics[:2], fault="nan_model", duration_s=1.5)
    cn = R.summarize(nan_rows)
    assert cn["ticks_solver"] == 0 and cn["solver_failures"] > 0
    assert cn["failures_caught"] == cn["solver_failures"]
    assert cn["ticks_pid_fallback"] + cn["ticks_pid_no_state"] == cn["ticks"]
    assert cn["nonfinite"] == cn["thrust_outside"] == 0 and cn["status_not_ok"] == 0
    with pytest.raises(ValueError, match="fault"):
        R.make_controller("gremlins")


def test_the_count_is_kept_in_chunks_and_resumes(tmp_path, monkeypatch):
    """Chunks are written as they are flown; a second call flies nothing; a shard flies only
    its chunks and reports nothing until all are there."""
    monkeypatch.setattr(R, "CHUNK", 1)
    flown = []
    real = R.reliability_flights

    def counting(ics, **kw):
        flown.append(len(ics))
        return real(ics, **kw)

    monkeypatch.setattr(R, "reliability_flights", counting)
    assert R.cached_flights(2, seed=7, duration_s=0.3, cache_dir=tmp_path, shard=1,
                            shards=2) is None
    assert flown == [1] and len(list(tmp_path.glob("*.json"))) == 1
    res = R.cached_flights(2, seed=7, duration_s=0.3, cache_dir=tmp_path)
    assert flown == [1, 1] and res["summary"]["flights"] == 2
    again = R.cached_flights(2, seed=7, duration_s=0.3, cache_dir=tmp_path, compute=False)
    assert flown == [1, 1] and json.dumps(again["rows"]) == json.dumps(res["rows"])
    assert R.cached_flights(3, seed=7, duration_s=0.3, cache_dir=tmp_path, compute=False) is None
