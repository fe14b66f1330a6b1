"""PX4 conventions (frames, normalised thrust, modes) and the offboard rules, without sockets."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pinnvs.frames import euler_to_quat, quat_to_euler, quat_to_rotmat
from pinnvs.params import TABLE_I
from pinnvs.px4.commander import CommandResult, Commander, Px4Timing
from pinnvs.px4.conventions import (Px4Mode, attitude_target_from_px4, attitude_target_to_px4,
                                    decode_custom_mode, max_moments_body_Nm,
                                    moments_to_normalized, normalized_to_moments,
                                    normalized_to_thrust_N, px4_custom_mode,
                                    rates_target_to_px4, state_from_px4, state_to_px4,
                                    thrust_N_to_normalized, yaw_rate_from_px4, yaw_rate_to_px4)
from pinnvs.px4.position import attitude_from_thrust_vector

angles = st.tuples(st.floats(-1.4, 1.4), st.floats(-1.4, 1.4), st.floats(-3.1, 3.1))


# -- conventions -------------------------------------------------------------------------------
def test_custom_mode_encoding_matches_px4():
    # PX4: custom_mode = main_mode << 16 | sub_mode << 24; OFFBOARD = main 6 -> 393216,
    # AUTO_LOITER = main 4, sub 3 -> 50593792, AUTO_LAND = main 4, sub 6 -> 100925440.
    assert px4_custom_mode(Px4Mode.OFFBOARD) == 393216
    assert px4_custom_mode(Px4Mode.HOLD) == 50593792
    assert px4_custom_mode(Px4Mode.LAND) == 100925440
    for mode in Px4Mode:
        assert decode_custom_mode(px4_custom_mode(mode)) is mode
    assert decode_custom_mode((4 << 16) | (4 << 24)) is None  # AUTO_MISSION: not modelled


def test_hover_thrust_mapping():
    hover = thrust_N_to_normalized(TABLE_I.hover_thrust_N, TABLE_I)
    assert hover == pytest.approx(1.5 * 9.8 / 32.0)
    assert normalized_to_thrust_N(hover, TABLE_I) == pytest.approx(TABLE_I.hover_thrust_N)
    assert thrust_N_to_normalized(100.0, TABLE_I) == 1.0           # clipped at 4 f_max
    assert normalized_to_thrust_N(1.7, TABLE_I) == pytest.approx(32.0)
    with pytest.raises(ValueError, match=r"thrust_N \[N\] must be >= 0"):
        thrust_N_to_normalized(-1.0, TABLE_I)
    with pytest.raises(ValueError, match="finite"):
        thrust_N_to_normalized(float("nan"), TABLE_I)


def test_level_attitude_and_yaw_in_ned():
    # Level, nose east (ENU yaw 0): in NED/FRD that is yaw +90 deg (east of north), level.
    q_ned, _ = attitude_target_to_px4(np.array([1.0, 0, 0, 0]), 10.0, TABLE_I)
    phi, theta, psi = quat_to_euler(q_ned)
    assert (phi, theta) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert psi == pytest.approx(math.pi / 2)
    # Nose north (ENU yaw +90 deg) is NED yaw 0: q = identity.
    q_ned, _ = attitude_target_to_px4(euler_to_quat(0, 0, math.pi / 2), 10.0, TABLE_I)
    assert np.allclose(q_ned, [1, 0, 0, 0], atol=1e-12)


def test_roll_keeps_its_sign_from_flu_to_frd():
    # x (forward) is shared by FLU and FRD, so a roll about it keeps its sign; body up (FLU +z)
    # must come out as minus body down (FRD +z) in the world.
    q_flu = euler_to_quat(0.3, 0.0, 0.0)
    q_ned, _ = attitude_target_to_px4(q_flu, 10.0, TABLE_I)
    up_enu = quat_to_rotmat(q_flu)[:, 2]
    down_ned = quat_to_rotmat(q_ned)[:, 2]
    assert np.allclose(down_ned, -np.array([up_enu[1], up_enu[0], -up_enu[2]]), atol=1e-12)
    assert quat_to_euler(q_ned)[0] == pytest.approx(0.3)
    # pitch nose-down is a positive rotation about FLU +y (left) and a negative one about
    # FRD +y (right): the sign flips.
    q_ned, _ = attitude_target_to_px4(euler_to_quat(0.0, 0.2, 0.0), 10.0, TABLE_I)
    assert quat_to_euler(q_ned)[1] == pytest.approx(-0.2)


@settings(max_examples=60, deadline=None)
@given(angles, st.floats(0.0, 32.0))
def test_attitude_setpoint_round_trip(eul, thrust):
    q = euler_to_quat(*eul)
    q_ned, norm = attitude_target_to_px4(q, thrust, TABLE_I)
    assert abs(np.linalg.norm(q_ned) - 1) < 1e-12
    q_back, thrust_back = attitude_target_from_px4(q_ned, norm, TABLE_I)
    # same rotation (q and -q are the same attitude)
    assert np.allclose(quat_to_rotmat(q_back), quat_to_rotmat(q), atol=1e-10)
    assert thrust_back == pytest.approx(thrust, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(angles, st.lists(st.floats(-5, 5), min_size=9, max_size=9))
def test_state_round_trip_and_vectors_rotate_consistently(eul, vals):
    p, v, w = np.array(vals[:3]), np.array(vals[3:6]), np.array(vals[6:])
    q = euler_to_quat(*eul)
    px4 = state_to_px4(p, v, q, w)
    back = state_from_px4(**px4)
    assert np.allclose(back["p_world"], p) and np.allclose(back["v_world"], v)
    assert np.allclose(back["w_body"], w)
    assert np.allclose(quat_to_rotmat(back["q_wb"]), quat_to_rotmat(q), atol=1e-10)
    # A body vector mapped to the world gives the same physical vector in both conventions.
    b_flu = np.array(vals[3:6])
    world_enu = quat_to_rotmat(q) @ b_flu
    b_frd = np.array([b_flu[0], -b_flu[1], -b_flu[2]])
    world_ned = quat_to_rotmat(px4["q_ned_frd"]) @ b_frd
    assert np.allclose(world_ned, [world_enu[1], world_enu[0], -world_enu[2]], atol=1e-10)


def test_rates_and_torque_normalisation():
    w_frd, norm = rates_target_to_px4(np.array([0.1, 0.2, 0.3]), 0.0, TABLE_I)
    assert np.allclose(w_frd, [0.1, -0.2, -0.3]) and norm == 0.0
    assert yaw_rate_to_px4(0.4) == -0.4 and yaw_rate_from_px4(yaw_rate_to_px4(0.4)) == 0.4
    with pytest.raises(ValueError, match=r"\[rad/s\] must be finite"):
        yaw_rate_from_px4(float("inf"))
    m_max = max_moments_body_Nm(TABLE_I)
    # +x moment from rotors 2,3 (left side, y = +a) at f_max, 1,4 at 0: exactly the maximum
    a = TABLE_I.arm_length_m / math.sqrt(2)
    assert m_max[0] == pytest.approx(2 * a * TABLE_I.max_rotor_thrust_N)
    m = np.array([0.2, -0.1, 0.05])
    n = moments_to_normalized(m, TABLE_I)
    assert np.allclose(n, [0.2, 0.1, -0.05] / m_max)
    assert np.allclose(normalized_to_moments(n, TABLE_I), m)
    assert np.allclose(moments_to_normalized(100 * m_max, TABLE_I), [1, -1, -1])


def test_attitude_from_thrust_vector():
    q = attitude_from_thrust_vector(np.array([1.0, 0.0, 1.0]), 0.0)
    R = quat_to_rotmat(q)
    assert np.allclose(R[:, 2], np.array([1, 0, 1]) / math.sqrt(2))
    assert abs(R[1, 0]) < 1e-12                       # heading stays east
    assert quat_to_euler(q)[1] == pytest.approx(math.pi / 4)   # pitched forward (nose down)


# -- the offboard rules --------------------------------------------------------------------------
def stream(c: Commander, t0: float, t1: float, rate_hz: float) -> float:
    n = int(math.floor((t1 - t0) * rate_hz + 1e-9))
    for k in range(n + 1):
        t = round(t0 + k / rate_hz, 9)
        c.on_setpoint(t)
        c.update(t, landed=False)
    return t1


def test_offboard_refused_without_stream_and_accepted_after_one_second():
    c = Commander()
    assert c.request_mode(0.0, Px4Mode.OFFBOARD) is CommandResult.TEMPORARILY_REJECTED
    assert c.mode is Px4Mode.POSCTL
    stream(c, 0.0, 0.9, 20.0)               # alive, but for less than 1 s
    assert c.request_mode(0.9, Px4Mode.OFFBOARD) is CommandResult.TEMPORARILY_REJECTED
    stream(c, 0.95, 1.2, 20.0)
    assert c.request_mode(1.2, Px4Mode.OFFBOARD) is CommandResult.ACCEPTED
    assert c.mode is Px4Mode.OFFBOARD
    assert any("refused" in text for _, text in c.events)


def test_slow_stream_is_no_proof_of_life():
    c = Commander()
    stream(c, 0.0, 5.0, 1.5)                # 1.5 Hz < 2 Hz: every gap breaks the stream
    assert c.request_mode(5.0, Px4Mode.OFFBOARD) is CommandResult.TEMPORARILY_REJECTED
    c2 = Commander()
    stream(c2, 0.0, 5.0, 2.5)               # 2.5 Hz: alive
    assert c2.request_mode(5.0, Px4Mode.OFFBOARD) is CommandResult.ACCEPTED


def test_failsafe_on_stream_loss_hold_then_land_then_disarm():
    tm = Px4Timing(com_of_loss_t=1.0, com_fail_act_t=5.0, com_disarm_land=2.0)
    c = Commander(tm)
    stream(c, 0.0, 2.0, 50.0)
    assert c.request_arm(2.0, True) is CommandResult.ACCEPTED
    assert c.request_mode(2.0, Px4Mode.OFFBOARD) is CommandResult.ACCEPTED
    # stream stops at t = 2.0; within COM_OF_LOSS_T nothing happens
    c.update(2.99, landed=False)
    assert c.mode is Px4Mode.OFFBOARD and not c.failsafe
    c.update(3.01, landed=False)
    assert c.mode is Px4Mode.HOLD and c.failsafe
    c.update(8.0, landed=False)
    assert c.mode is Px4Mode.HOLD
    c.update(8.02, landed=False)
    assert c.mode is Px4Mode.LAND
    # a resumed stream does not take control back by itself
    stream(c, 8.1, 10.0, 50.0)
    assert c.mode is Px4Mode.LAND
    c.update(10.5, landed=True)
    assert c.armed and c.request_arm(10.5, False, landed=False) is CommandResult.DENIED
    c.update(12.49, landed=True)
    assert c.armed
    c.update(12.51, landed=True)
    assert not c.armed


def test_arming_in_offboard_needs_the_stream_and_time_runs_forward():
    c = Commander()
    stream(c, 0.0, 1.5, 10.0)
    assert c.request_mode(1.5, Px4Mode.OFFBOARD) is CommandResult.ACCEPTED
    # disarmed in offboard, stream gone for 3 s: arming refused
    c.update(4.5, landed=True)
    assert c.request_arm(4.5, True) is CommandResult.TEMPORARILY_REJECTED
    with pytest.raises(ValueError, match="backwards"):
        c.update(1.0, landed=True)
    with pytest.raises(ValueError, match="com_of_loss_t"):
        Px4Timing(com_of_loss_t=0.0)
