"""The PX4 interface end to end: in-process backend, MAVLink over UDP on 127.0.0.1, the
offboard rules on the wire, malformed input, and PID flights through both backends."""
from __future__ import annotations

import math
import socket
import time

import numpy as np
import pandas as pd
import pytest

from pinnvs.control.base import Command
from pinnvs.control.pid import ImagePID
from pinnvs.frames import euler_to_quat, quat_to_euler
from pinnvs.logs import load_log
from pinnvs.params import TABLE_I
from pinnvs.px4.autopilot import MavlinkAutopilot, check_loopback, make_autopilot
from pinnvs.px4.commander import CommandResult, Px4Timing
from pinnvs.px4.companion import fly_offboard, send_command
from pinnvs.px4.conventions import Px4Mode
from pinnvs.px4.inprocess import InProcessFlight
from pinnvs.px4.interface import CommandRejected
from pinnvs.px4.mavlink_backend import MavlinkFlight
from pinnvs.sim.trajectories import make_trajectory

HOVER = TABLE_I.hover_thrust_N
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
#: vehicle time [s] the setpoints stream before OFFBOARD is requested: PX4 engages after more
#: than COM_OF_ENGAGE_T = 1 s of stream; a margin of 0.5 s so that a late first setpoint on a
#: loaded machine does not make the request come too early (the rule itself is tested below)
PRESTREAM_S = 1.5


def realtime_speed(base: float) -> float:
    """The autopilot's simulated seconds per wall second for a real-time test: ``base`` on a
    quiet machine, slowed in proportion to the load (down to a quarter) when the CPUs are
    oversubscribed, so that each process gets the wall time its vehicle-time rates need (the
    50 Hz setpoint stream, the 1 s stream-loss timeout, the camera frames). Every assertion is
    on the vehicle's clock, so the same assertions hold at any speed; only the wall time of
    the test grows."""
    import os
    try:
        load = os.getloadavg()[0]
    except OSError:
        return base
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return base * float(np.clip(cpus / max(load, 1e-9), 0.25, 1.0))


def mode_now(fc, mode, wall_s: float = 10.0):
    """The mode the autopilot reports after a command: its HEARTBEAT follows the ACK; on a
    loaded machine it may take longer than the backend's own 0.3 s wait to arrive, so wait
    for it up to ``wall_s`` wall seconds (receiving only); return the telemetry's mode."""
    deadline = time.monotonic() + wall_s
    while fc.telemetry().mode is not mode and time.monotonic() < deadline:
        fc._pump(0.01)
    return fc.telemetry().mode


def stream_for(fc, seconds: float, **setpoint):
    """Send a setpoint every 20 ms of vehicle time for ``seconds``; return the last telemetry."""
    setpoint = setpoint or {"thrust_N": HOVER, "q_wb": LEVEL}
    tel = fc.telemetry()
    for _ in range(int(round(seconds / 0.02))):
        if "w_body" in setpoint:
            fc.send_rates_target(setpoint["w_body"], setpoint["thrust_N"])
        else:
            fc.send_attitude_target(**setpoint)
        tel = fc.wait(0.02)
    return tel


def wait_until(fc, predicate, limit_s: float, step_s: float = 0.1):
    """Let vehicle time pass until ``predicate(telemetry)``; return (telemetry, elapsed [s])."""
    tel = fc.telemetry()
    t0 = tel.t
    while not predicate(tel):
        assert tel.t - t0 < limit_s, f"condition not met within {limit_s} s (t = {tel.t:.2f} s)"
        tel = fc.wait(step_s)
    return tel, tel.t - t0


# -- loopback only ---------------------------------------------------------------------------
def test_link_binds_to_loopback_only():
    with pytest.raises(ValueError, match="127.0.0.1 only"):
        check_loopback("0.0.0.0")
    with pytest.raises(ValueError, match="127.0.0.1 only"):
        MavlinkFlight(14540, host="192.168.1.10")
    ap = make_autopilot(start_altitude_m=1.0)
    with pytest.raises(ValueError, match="127.0.0.1 only"):
        MavlinkAutopilot(ap, host="")
    server = MavlinkAutopilot(ap, port=0)
    try:
        assert server.sock.getsockname()[0] == "127.0.0.1"
        assert server.sock.type == socket.SOCK_DGRAM
    finally:
        server.close()
        ap.plant.close()


# -- in-process backend ----------------------------------------------------------------------
def test_inprocess_rules_setpoints_and_refusals():
    with InProcessFlight(start_altitude_m=2.0) as fc:
        fc.connect()
        with pytest.raises(CommandRejected, match="TEMPORARILY_REJECTED"):
            fc.start_offboard()
        stream_for(fc, 1.1)
        fc.start_offboard()
        # body-rate setpoint: 0.5 rad/s about body z (FLU: yaw to the left)
        tel = stream_for(fc, 1.0, w_body=np.array([0.0, 0.0, 0.5]), thrust_N=HOVER)
        assert tel.w_body[2] == pytest.approx(0.5, abs=0.03)
        # attitude setpoint: roll 0.1 rad
        tel = stream_for(fc, 1.0, thrust_N=HOVER, euler_rad=[0.1, 0.0, 0.5])
        assert quat_to_euler(tel.q_wb)[0] == pytest.approx(0.1, abs=0.01)
        with pytest.raises(CommandRejected, match="DENIED"):
            fc.disarm()                                   # in the air
        with pytest.raises(ValueError, match="exactly one"):
            fc.send_attitude_target(HOVER, q_wb=LEVEL, euler_rad=[0, 0, 0])
        with pytest.raises(ValueError, match=r"thrust_N \[N\] must be >= 0"):
            fc.send_attitude_target(-1.0, q_wb=LEVEL)
        with pytest.raises(ValueError, match="body-moment"):
            send_command(fc, Command(thrust_N=HOVER, moments_body_Nm=np.zeros(3)))


def _pid_flight(fc, duration_s=8.0):
    # no trajectory: the companion gets frames and AGV odometry from the world's channel
    return fly_offboard(fc, ImagePID(altitude_m=4.0), duration_s, prestream_s=PRESTREAM_S)


def _nominal_pixels(log, path) -> np.ndarray:
    """The nominal pinhole projection of the true marker (the test knows the AGV's path) from
    the logged pose: (N, 4, 2) [px]."""
    from pinnvs.logs import FlightLog
    from pinnvs.sim.vision import projected_corners_for_log
    meta = dict(log.meta, trajectory={"name": path.name, "radius_m": path.radius_m,
                                      "speed_mps": path.speed_mps})
    return projected_corners_for_log(FlightLog(log.data, meta))


def _pixels(log) -> np.ndarray:
    from pinnvs.logs import IMAGE_COLUMNS
    return log.data[list(IMAGE_COLUMNS)].to_numpy().reshape(-1, 4, 2)


def _tracking_rms(log, after_s=3.0) -> float:
    d = log.data
    t = d["t"].to_numpy() - d["t"].iloc[0]
    e = np.hypot(d["x"] - d["tx"], d["y"] - d["ty"]).to_numpy()
    return float(np.sqrt(np.mean(e[t > after_s] ** 2)))


def _inprocess_pid_log(seed=0, **kw):
    with InProcessFlight(start_altitude_m=4.0, trajectory="lemniscate", radius_m=1.0,
                         agv_speed_mps=0.5, seed=seed, **kw) as fc:
        return _pid_flight(fc)


LEMNISCATE = make_trajectory("lemniscate", radius_m=1.0, speed_mps=0.5)


def test_inprocess_pid_flight_is_deterministic_and_tracks():
    a, b = _inprocess_pid_log(), _inprocess_pid_log()
    pd.testing.assert_frame_equal(a.data, b.data)
    assert len(a) == 400
    assert a.data["visible"].mean() >= 0.95
    assert _tracking_rms(a) <= 0.5
    # perfect estimator, no camera effect: the world's frames are the nominal projection from
    # the logged pose at the row's time, and the AGV odometry is the path
    uv, ref = _pixels(a), _nominal_pixels(a, LEMNISCATE)
    vis = a.data["visible"].to_numpy() == 1
    assert np.abs(uv[vis] - ref[vis]).max() < 1e-6
    t = a.data["t"].to_numpy()
    np.testing.assert_allclose(a.data[["tx", "ty"]].to_numpy(),
                               np.array([LEMNISCATE.position(x) for x in t]), atol=1e-9)
    assert a.meta["target"] == "AGV odometry" and "world side" in a.meta["camera"]


# -- MAVLink over UDP ----------------------------------------------------------------------------
@pytest.fixture
def hovering_autopilot():
    timing = Px4Timing(com_of_loss_t=1.0, com_fail_act_t=1.0, com_disarm_land=0.5)
    fc = MavlinkFlight.spawn(speed=realtime_speed(2.0), start_altitude_m=2.0, timing=timing)
    try:
        fc.connect(timeout_s=20.0)
        yield fc
    finally:
        fc.close()
        assert fc.process.returncode is not None


@pytest.mark.timeout(120)
def test_mavlink_offboard_rules_conventions_and_failsafe(hovering_autopilot):
    fc = hovering_autopilot
    tel = fc.telemetry()
    assert tel.armed and tel.mode is Px4Mode.HOLD and not tel.failsafe
    assert tel.p_world[2] == pytest.approx(2.0, abs=0.05)
    # offboard refused before the stream (COMMAND_ACK = TEMPORARILY_REJECTED) ...
    with pytest.raises(CommandRejected) as info:
        fc.start_offboard()
    assert info.value.result is CommandResult.TEMPORARILY_REJECTED
    assert fc.telemetry().mode is Px4Mode.HOLD
    # ... and accepted once setpoints have streamed at 50 Hz for more than a second
    stream_for(fc, PRESTREAM_S)
    fc.start_offboard()
    assert mode_now(fc, Px4Mode.OFFBOARD) is Px4Mode.OFFBOARD
    # conventions on the wire: FLU yaw rate +0.5 rad/s, then roll +0.1 rad, come back as such
    tel = stream_for(fc, 1.0, w_body=np.array([0.0, 0.0, 0.5]), thrust_N=HOVER)
    assert tel.w_body[2] == pytest.approx(0.5, abs=0.05)
    tel = stream_for(fc, 1.0, thrust_N=HOVER, q_wb=euler_to_quat(0.1, 0.0, 0.0))
    # the last setpoint, sent after the companion saw the vehicle at t_last: the autopilot
    # receives it at t_last or later, so the failsafe is due COM_OF_LOSS_T after t_last at the
    # earliest (judged on the vehicle's clock, not on how fast this process runs)
    t_last = fc.telemetry().t
    fc.send_attitude_target(thrust_N=HOVER, q_wb=euler_to_quat(0.1, 0.0, 0.0))
    roll, pitch, yaw = quat_to_euler(tel.q_wb)
    assert roll == pytest.approx(0.1, abs=0.02) and abs(pitch) < 0.02
    assert abs(yaw) < 0.06                   # back to the commanded heading (east) after the yaw
    assert tel.thrust_N == pytest.approx(HOVER, rel=1e-5)       # normalised and back
    assert abs(tel.moments_body_Nm[0]) < 0.05
    # stream loss: nothing for COM_OF_LOSS_T = 1 s -> failsafe HOLD, then LAND, then disarm
    tel, _ = wait_until(fc, lambda s: s.failsafe, limit_s=3.0, step_s=0.02)
    assert tel.mode is Px4Mode.HOLD
    assert 0.95 <= tel.t - t_last <= 1.25      # COM_OF_LOSS_T, to within a tick or two
    tel, _ = wait_until(fc, lambda s: s.mode is Px4Mode.LAND, limit_s=3.0, step_s=0.02)
    tel, _ = wait_until(fc, lambda s: not s.armed, limit_s=8.0)
    assert tel.landed and tel.range_m < 0.2
    assert any("failsafe" in s for s in fc.statustexts)
    assert fc.alive()


def _frame(fc, msg) -> bytes:
    return msg.pack(fc.mav)


@pytest.mark.timeout(120)
def test_mavlink_malformed_input_is_ignored(hovering_autopilot):
    fc = hovering_autopilot
    good = _frame(fc, fc.mav.set_attitude_target_encode(0, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.46))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    nan_q = _frame(fc, fc.mav.set_attitude_target_encode(0, 1, 1, 7, [math.nan, 0, 0, 0],
                                                         0, 0, 0, 0.46))
    zero_q = _frame(fc, fc.mav.set_attitude_target_encode(0, 1, 1, 7, [0.0, 0, 0, 0],
                                                          0, 0, 0, 0.46))
    rng = np.random.default_rng(0)
    for k in range(60):       # 1.2 s of vehicle time of nothing but junk
        fc.send_raw(rng.integers(0, 256, size=int(rng.integers(1, 300))).astype(np.uint8)
                    .tobytes())
        fc.send_raw(good[: len(good) // 2])                  # truncated frame
        fc.send_raw(bytes(bad_crc))                          # checksum wrong
        fc.send_raw(nan_q if k % 2 else zero_q)              # fields out of range
        fc.send_raw(b"\xfd" + bytes(5))                      # a header and nothing else
        fc.send_raw(b"")
        fc.wait(0.02)
    # none of it was a setpoint, so there is no proof of life: OFFBOARD is refused ...
    with pytest.raises(CommandRejected):
        fc.start_offboard()
    assert any("rejected SET_ATTITUDE_TARGET" in s for s in fc.statustexts)
    # ... and the autopilot still runs, streams and answers
    assert fc.alive()
    tel0 = fc.telemetry()
    tel = fc.wait(0.5)
    assert tel.t > tel0.t and tel.mode is Px4Mode.HOLD and tel.armed
    assert tel.p_world[2] == pytest.approx(2.0, abs=0.1)
    stream_for(fc, PRESTREAM_S)
    fc.start_offboard()
    assert mode_now(fc, Px4Mode.OFFBOARD) is Px4Mode.OFFBOARD


def test_autopilot_counts_and_drops_malformed_datagrams():
    ap = make_autopilot(start_altitude_m=1.0)
    server = MavlinkAutopilot(ap, port=0)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        client.bind(("127.0.0.1", 0))
        from pymavlink.dialects.v20 import common
        mav = common.MAVLink(None, srcSystem=1, srcComponent=191)
        good = mav.set_attitude_target_encode(0, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.5).pack(mav)
        nan_q = mav.set_attitude_target_encode(0, 1, 1, 7, [math.nan] * 4, 0, 0, 0, 0.5).pack(mav)
        for data in (b"\x00garbage\xff" * 5, good[:20], good[:-1] + bytes([good[-1] ^ 1]),
                     nan_q):
            client.sendto(data, ("127.0.0.1", server.port))
        server.serve(duration_s=0.1)
        s = server.stats
        assert s.datagrams == 4 and s.bad_datagrams == 3
        assert s.rejected_messages == 1 and "SET_ATTITUDE_TARGET" in s.errors[-1]
        assert ap.commander.setpoint_age(ap.t) == math.inf     # none counted as a setpoint
        client.sendto(good, ("127.0.0.1", server.port))
        server.serve(duration_s=0.04)
        assert server.stats.messages == 2 and ap.commander.setpoint_age(ap.t) < 0.05
        # HEARTBEAT both ways: the companion's is counted, the autopilot's comes back (PX4,
        # quadrotor, armed, HOLD) along with 50 Hz telemetry
        client.sendto(mav.heartbeat_encode(common.MAV_TYPE_ONBOARD_CONTROLLER,
                                           common.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav),
                      ("127.0.0.1", server.port))
        server.serve(duration_s=0.1)
        assert server.stats.heartbeats_in == 1
        client.settimeout(1.0)
        got = []
        rx = common.MAVLink(None)
        rx.robust_parsing = True
        while True:
            try:
                data = client.recv(65535)
            except socket.timeout:
                break
            got += rx.parse_buffer(data) or []
            if len(got) > 40:
                break
        kinds = {m.get_type() for m in got}
        assert {"HEARTBEAT", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"} <= kinds
        hb = next(m for m in got if m.get_type() == "HEARTBEAT")
        assert hb.autopilot == common.MAV_AUTOPILOT_PX4 and hb.type == common.MAV_TYPE_QUADROTOR
        assert hb.base_mode & common.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == 50593792                          # AUTO_LOITER (HOLD)
    finally:
        client.close()
        server.close()
        ap.plant.close()


NOISE = "pixel_noise:sigma_px=0.5"


@pytest.mark.timeout(180)
def test_pid_flight_through_mavlink_on_loopback():
    # pixel noise is switched on in the world (the autopilot process): it must show up in the
    # pixels the companion logged, which came over the camera channel
    fc = MavlinkFlight.spawn(speed=realtime_speed(1.0), start_altitude_m=4.0,
                             trajectory="lemniscate", radius_m=1.0, agv_speed_mps=0.5,
                             effects=[NOISE])
    try:
        # a frame due by the tick is waited for up to 1 s of wall time (not 50 ms): on a
        # loaded machine the world's process may be a moment late with it, and a stale frame
        # would show in the pixel scatter asserted below (on a quiet machine it comes in ms)
        fc.camera_link().wait_s = 1.0
        log = _pid_flight(fc)
        tel = fc.wait(0.1)
        assert tel.mode is Px4Mode.HOLD and tel.armed and not tel.failsafe
        cam = fc.camera_link()
        assert cam.frames_in >= 400 and cam.bad_datagrams == 0
    finally:
        fc.close()
    d = log.data
    assert len(log) == 400
    assert d["visible"].mean() >= 0.95
    assert _tracking_rms(log) <= 0.5
    assert np.all(np.abs(d["z"] - 4.0) < 0.1)
    # the autopilot's commands came back over ACTUATOR_CONTROL_TARGET
    assert d["thrust"].mean() == pytest.approx(HOVER, rel=0.02)
    assert d[["mx", "my"]].abs().max().max() > 1e-3
    # the log is a valid log of the project's schema, and the in-process flight of the same
    # task tracks as well (the two backends fly the same autopilot)
    ref = _inprocess_pid_log(effects=[NOISE])
    assert abs(_tracking_rms(log) - _tracking_rms(ref)) < 0.1
    assert log.meta["backend"] == "MavlinkFlight" and "over UDP" in log.meta["camera"]
    # the logged pixels are the world's noisy frames of that instant: their scatter about the
    # nominal projection from the logged pose is the 0.5 px noise (a stale frame would add to it)
    vis = d["visible"].to_numpy() == 1
    res = (_pixels(log) - _nominal_pixels(log, LEMNISCATE))[vis]
    assert 0.42 <= res.std() <= 0.6 and abs(res.mean()) < 0.1
    np.testing.assert_allclose(d[["tx", "ty"]].to_numpy(),
                               np.array([LEMNISCATE.position(x) for x in d["t"]]), atol=1e-6)


def test_offboard_log_round_trip(tmp_path):
    log = _inprocess_pid_log()
    path = log.save(tmp_path / "px4.parquet")
    back = load_log(path)
    pd.testing.assert_frame_equal(back.data, log.data, check_dtype=False)
    assert back.meta["f"] == pytest.approx(TABLE_I.camera.f_px)


def test_inprocess_take_off_hold_land_and_auto_disarm():
    with InProcessFlight(start_altitude_m=0.0) as fc:
        tel = fc.telemetry()
        assert tel.landed and not tel.armed and tel.mode is Px4Mode.POSCTL
        assert tel.p_world[1] == pytest.approx(-3.5)                  # clear of the AGV
        fc.arm()
        tel = fc.wait(1.0)
        assert tel.landed and tel.thrust_N == 0.0                      # armed, idle
        fc.disarm()                                                    # allowed on the ground
        fc.arm()
        stream_for(fc, 1.1)
        fc.start_offboard()
        tel = stream_for(fc, 1.5, thrust_N=1.3 * HOVER, q_wb=LEVEL)   # climb
        assert not tel.landed and tel.v_world[2] > 1.0
        fc.stop_offboard()
        tel = fc.wait(6.0)
        assert tel.mode is Px4Mode.HOLD and abs(tel.v_world[2]) < 0.05
        z_hold = tel.p_world[2]
        assert z_hold > 1.5
        fc.land()
        tel = fc.wait(1.5)
        assert tel.mode is Px4Mode.LAND
        assert tel.v_world[2] == pytest.approx(-0.7, rel=0.1)      # MPC_LAND_SPEED
        assert np.hypot(*tel.v_world[:2]) < 0.05
        tel, t_down = wait_until(fc, lambda s: s.landed, limit_s=20.0)
        t_down += 1.5
        # LAND descends at MPC_LAND_SPEED = 0.7 m/s
        assert t_down == pytest.approx((z_hold - 0.175) / 0.7, rel=0.25)
        tel, t_off = wait_until(fc, lambda s: not s.armed, limit_s=5.0, step_s=0.02)
        assert t_off == pytest.approx(2.0, abs=0.1)                    # COM_DISARM_LAND
        assert tel.p_world[2] == pytest.approx(0.175, abs=0.01)


def test_companion_drops_a_nan_telemetry_message_and_keeps_the_last_good_state():
    """A real UDP exchange on loopback with a hand-driven far end: one NaN (or zero)
    quaternion, one NaN position, must not reach the controller nor poison later calls."""
    from pymavlink.dialects.v20 import common
    from pinnvs.px4.mavlink_backend import MavlinkFlight
    far = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    far.bind(("127.0.0.1", 0))
    fc = MavlinkFlight(port=far.getsockname()[1])
    try:
        mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
        to = fc.sock.getsockname()

        def send(*msgs):
            for m in msgs:
                far.sendto(m.pack(mav), to)

        def state(t_ms, q, x, ctrl=0.5):
            return (mav.attitude_quaternion_encode(t_ms, *q, 0.1, 0.0, 0.0),
                    mav.local_position_ned_encode(t_ms, x, 0.0, -2.0, 0.0, 0.0, 0.0),
                    mav.actuator_control_target_encode(t_ms * 1000, 0,
                                                       [0.0, 0.0, 0.0, ctrl, 0, 0, 0, 0]))
        send(mav.heartbeat_encode(common.MAV_TYPE_QUADROTOR, common.MAV_AUTOPILOT_PX4, 0, 0,
                                  common.MAV_STATE_ACTIVE), *state(1000, [1, 0, 0, 0], 1.0))
        fc.connect(timeout_s=5.0)
        tel = fc.telemetry()
        assert tel.t == pytest.approx(1.0) and np.isfinite(tel.q_wb).all()
        q_good = tel.q_wb.copy()
        for k, (bad_q, bad_x) in enumerate((([math.nan, 0, 0, 0], math.nan),
                                            ([0.0, 0, 0, 0], math.inf))):
            send(*state(1020, bad_q, bad_x))
            deadline = time.monotonic() + 5.0
            while fc.dropped_messages < 2 * (k + 1) and time.monotonic() < deadline:
                fc._pump(0.05)
            tel = fc.telemetry()
            assert np.isfinite(tel.q_wb).all() and np.allclose(tel.q_wb, q_good)
            assert np.isfinite(tel.p_world).all()
        assert fc.dropped_messages == 4       # 2 quaternions and 2 positions
        send(*state(1040, [0.0, 1.0, 0.0, 0.0], 3.0))   # a good one replaces the state
        tel = fc.wait(0.0)
        deadline = time.monotonic() + 5.0
        while tel.t < 1.039 and time.monotonic() < deadline:
            tel = fc.wait(0.0)
        assert tel.t == pytest.approx(1.04) and np.isfinite(tel.q_wb).all()
        assert not np.allclose(tel.q_wb, q_good) and tel.p_world[1] == pytest.approx(3.0)
    finally:
        fc.close()
        far.close()
