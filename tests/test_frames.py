"""Rotations, quaternions and the ENU/FLU <-> NED/FRD conversions."""
import numpy as np
from hypothesis import given, settings, strategies as st

from pinnvs import frames

angles = st.tuples(st.floats(-1.4, 1.4), st.floats(-1.4, 1.4), st.floats(-3.1, 3.1))


@settings(max_examples=60, deadline=None)
@given(angles)
def test_euler_quat_rotmat_round_trips(a):
    R = frames.euler_to_rotmat(*a)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1)
    q = frames.rotmat_to_quat(R)
    assert np.allclose(frames.quat_to_rotmat(q), R, atol=1e-12)
    assert np.allclose(frames.quat_to_euler(q), a, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(angles, angles)
def test_quaternion_product_composes_rotations(a, b):
    qa, qb = frames.euler_to_quat(*a), frames.euler_to_quat(*b)
    Rab = frames.quat_to_rotmat(frames.quat_multiply(qa, qb))
    assert np.allclose(Rab, frames.quat_to_rotmat(qa) @ frames.quat_to_rotmat(qb), atol=1e-12)
    qi = frames.quat_multiply(qa, frames.quat_conjugate(qa))
    assert np.allclose(frames.quat_normalize(qi), [1, 0, 0, 0], atol=1e-12)


def test_skew_is_cross_product():
    rng = np.random.default_rng(0)
    w, v = rng.normal(size=3), rng.normal(size=3)
    assert np.allclose(frames.skew(w) @ v, np.cross(w, v))


def test_enu_ned_known_vectors():
    assert np.allclose(frames.enu_to_ned([1, 0, 0]), [0, 1, 0])   # east -> NED y
    assert np.allclose(frames.enu_to_ned([0, 1, 0]), [1, 0, 0])   # north -> NED x
    assert np.allclose(frames.enu_to_ned([0, 0, 1]), [0, 0, -1])  # up -> -down
    assert np.allclose(frames.flu_to_frd([0, 1, 1]), [0, -1, -1])
    v = np.random.default_rng(1).normal(size=(5, 3))
    assert np.allclose(frames.ned_to_enu(frames.enu_to_ned(v)), v)
    assert np.allclose(frames.frd_to_flu(frames.flu_to_frd(v)), v)


@settings(max_examples=40, deadline=None)
@given(angles)
def test_quaternion_conversion_maps_vectors_consistently(a):
    q_enu = frames.euler_to_quat(*a)
    q_ned = frames.quat_enu_flu_to_ned_frd(q_enu)
    v_flu = np.array([0.3, -1.2, 0.7])
    # Rotating an FLU vector to ENU then converting equals converting then rotating FRD->NED.
    lhs = frames.enu_to_ned(frames.quat_to_rotmat(q_enu) @ v_flu)
    rhs = frames.quat_to_rotmat(q_ned) @ frames.flu_to_frd(v_flu)
    assert np.allclose(lhs, rhs, atol=1e-12)
    assert np.allclose(frames.quat_to_rotmat(frames.quat_ned_frd_to_enu_flu(q_ned)),
                       frames.quat_to_rotmat(q_enu), atol=1e-12)


def test_level_yaw_east_in_enu_is_yaw_90_in_ned():
    # Nose east (ENU yaw 0) is heading 90 deg in NED.
    q_ned = frames.quat_enu_flu_to_ned_frd(frames.euler_to_quat(0, 0, 0))
    phi, theta, psi = frames.quat_to_euler(q_ned)
    assert np.allclose([phi, theta, psi], [0, 0, np.pi / 2], atol=1e-12)


def test_downward_camera_looks_down_with_image_top_forward():
    R = frames.R_BODY_CAM_NOMINAL
    assert np.allclose(R @ [0, 0, 1], [0, 0, -1])     # optical axis = body down
    assert np.allclose(R @ [0, -1, 0], [1, 0, 0])     # image "up" (-v) = body forward
    assert np.isclose(np.linalg.det(R), 1.0)
