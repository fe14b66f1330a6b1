"""One place per equation: the shared projection, transforms, rotor geometry, depths, and the
fit side's height over the surface beneath (the range sensor, corrected for attitude)."""
import numpy as np
import pytest

from pinnvs import rotors
from pinnvs.augmented import square_marker_corners
from pinnvs.camera import depth_on_plane, marker_corners_world, project, world_to_camera
from pinnvs.diagnose.data import height_over_surface_m, prepare
from pinnvs.effects.catalog import GroundEffect
from pinnvs.frames import R_BODY_CAM_NOMINAL, euler_to_rotmat, quat_to_rotmat, rotmat_to_quat
from pinnvs.logs import FlightLog
from pinnvs.params import TABLE_I
from pinnvs.sim import mixer
from pinnvs.sim.scene import GEOMETRY


def _rot(rng):
    return euler_to_rotmat(*rng.uniform(-0.4, 0.4, 3))


def test_world_to_camera_one_pose_and_batched_agree_with_the_definition():
    rng = np.random.default_rng(0)
    R_bc, t_bc = R_BODY_CAM_NOMINAL, np.array([0.02, -0.01, -0.06])
    Rs = np.stack([_rot(rng) for _ in range(5)])
    ps = rng.normal(size=(5, 3)) + [0, 0, 3]
    P = rng.normal(size=(5, 4, 3))
    batched = world_to_camera(P, Rs, ps, R_bc, t_bc)
    for n in range(5):
        R_wc, p_c = Rs[n] @ R_bc, ps[n] + Rs[n] @ t_bc
        ref = np.array([R_wc.T @ (x - p_c) for x in P[n]])
        assert np.allclose(batched[n], ref, atol=1e-12)
        assert np.allclose(world_to_camera(P[n], Rs[n], ps[n], R_bc, t_bc), ref, atol=1e-12)
        assert np.allclose(world_to_camera(P[n, 0], Rs[n], ps[n], R_bc, t_bc), ref[0],
                           atol=1e-12)
    # (N, 3) points, one per pose
    assert np.allclose(world_to_camera(P[:, 0], Rs, ps, R_bc, t_bc), batched[:, 0], atol=1e-12)
    # a camera's own pose: no mount
    assert np.allclose(world_to_camera(P[0], Rs[0] @ R_bc, ps[0] + Rs[0] @ t_bc), batched[0],
                       atol=1e-12)


def test_depth_on_plane_inverts_the_projection_of_points_on_the_plane():
    rng = np.random.default_rng(1)
    f = TABLE_I.camera.f_px
    for _ in range(10):
        R_wb, p = _rot(rng), np.array([0.3, -0.2, 2.5])
        yaw, z_plane = rng.uniform(-3, 3), 0.3
        P = marker_corners_world([0.1, 0.2, z_plane], yaw, 0.5)
        P_c = world_to_camera(P, R_wb, p, R_BODY_CAM_NOMINAL)
        uv = project(P_c, f)
        R_wc = R_wb @ R_BODY_CAM_NOMINAL
        Z = depth_on_plane(uv[:, 0], uv[:, 1], f, R_wc[2], p[2] - z_plane)
        assert np.allclose(Z, P_c[:, 2], rtol=1e-12)


def test_marker_corners_world_is_a_turned_square_in_aruco_order():
    c = np.array([1.0, -2.0, 0.3])
    P = marker_corners_world(c, 0.7, 0.5)
    assert np.allclose(P.mean(axis=0), c)
    assert np.allclose(np.linalg.norm(np.diff(np.vstack([P, P[:1]]), axis=0), axis=1), 0.5)
    # top-left at yaw 0 is (-a, +a); a yaw turns the square counter-clockwise about world z
    assert np.allclose(marker_corners_world(c, 0.0, 0.5)[0], c + [-0.25, 0.25, 0.0])
    Rz = euler_to_rotmat(0.0, 0.0, 0.7)
    assert np.allclose(P - c, (marker_corners_world(c, 0.0, 0.5) - c) @ Rz.T, atol=1e-15)
    assert np.array_equal(square_marker_corners(0.5, c, 0.7), P)


def test_one_rotor_geometry_for_simulator_and_fit():
    A = rotors.allocation_matrix(TABLE_I.arm_length_m, TABLE_I.yaw_moment_coeff_m)
    assert mixer.allocation_matrix(TABLE_I) is A        # the same cached array
    from pinnvs.effects.signals import allocation_matrix as fit_side
    assert fit_side is rotors.allocation_matrix
    # moments from r x f and the yaw reaction, rotor by rotor
    pos = rotors.rotor_positions_body_m(TABLE_I.arm_length_m)
    f = np.array([1.0, 2.0, 3.0, 4.5])
    M = sum(np.cross(r, [0, 0, fi]) for r, fi in zip(pos, f))
    M[2] += TABLE_I.yaw_moment_coeff_m * rotors.ROTOR_YAW_SIGN @ f
    assert np.allclose(A @ f, np.concatenate([[f.sum()], M]), atol=1e-14)
    assert np.allclose(rotors.allocation_matrix_inverse(TABLE_I.arm_length_m,
                                                        TABLE_I.yaw_moment_coeff_m) @ A,
                       np.eye(4), atol=1e-12)


@pytest.fixture(scope="module")
def low_flight():
    """A low hover (0.7 m) over the AGV's deck (0.30 m): the range sensor sees the deck."""
    from pinnvs.sim.runner import fly
    return fly("circle", radius_m=1.0, speed_mps=0.1, altitude_m=0.7, duration_s=3.0, seed=3)


def test_ground_effect_regressor_sees_the_deck_on_a_low_flight(low_flight):
    log = low_flight
    assert np.all(np.isfinite(log.col("depth")))
    sig = prepare(log).sig
    deck = GEOMETRY.agv_top_m
    assert np.allclose(sig.height_m, sig.p_world[:, 2] - deck, atol=1e-6)
    a = GroundEffect.regressors(sig)["rho2_m2"]["accel_world"]
    ref = sig.thrust_dir_world * (sig.thrust_N / (16 * (sig.p_world[:, 2] - deck) ** 2
                                                  * sig.mass_kg))[:, None]
    assert np.allclose(a, ref, rtol=1e-5)
    # the floor-based height would understate the regressor about 3x here
    floor = sig.thrust_N / (16 * sig.p_world[:, 2] ** 2 * sig.mass_kg)
    assert np.all(np.linalg.norm(a, axis=1) > 2.5 * floor)


def test_height_is_corrected_for_attitude_and_sensor_offset(low_flight):
    """A tilted vehicle over the floor: the range along the tilted sensor axis from the offset
    sensor gives back the height of the centre of mass exactly."""
    rng = np.random.default_rng(4)
    df = low_flight.data.copy()
    n = len(df)
    R = np.stack([euler_to_rotmat(*rng.uniform(-0.35, 0.35, 2), rng.uniform(-3, 3))
                  for _ in range(n)])
    q = np.array([rotmat_to_quat(r) for r in R])
    df[["qw", "qx", "qy", "qz"]] = q
    z = df["z"].to_numpy()
    t_s = np.asarray(GEOMETRY.t_body_range_m)
    R = quat_to_rotmat(df[["qw", "qx", "qy", "qz"]].to_numpy())
    sensor_z = z + R[:, 2, :] @ t_s
    d_z = R[:, 2, :] @ R_BODY_CAM_NOMINAL[:, 2]
    df["depth"] = sensor_z / -d_z                    # the floor (z = 0) along the sensor axis
    df.loc[5, "depth"] = np.nan                      # out of range: falls back to z
    meta = dict(low_flight.meta)
    h = height_over_surface_m(FlightLog(df, meta))
    assert np.allclose(h, z, atol=1e-12)
    # without the sensor offset in the sidecar the lever arm is the camera's (here 3 cm off)
    meta.pop("t_body_range")
    h2 = height_over_surface_m(FlightLog(df, meta))
    assert not np.allclose(h2, z, atol=1e-4)
    assert np.allclose(h2, z, atol=0.03 * np.sin(0.5) + 1e-9)
    # no depth column: height over the floor (or the sidecar's ground_z_m)
    meta["ground_z_m"] = 0.1
    h3 = height_over_surface_m(FlightLog(df.drop(columns=["depth"]), meta))
    assert np.allclose(h3, z - 0.1)
