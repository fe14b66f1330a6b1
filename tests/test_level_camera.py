"""The virtual level camera of the one ADVS state estimator (the state the NMPC uses and the
learned models' data set D is built on).

Judged against the forward projection of known world points (:func:`pinnvs.camera.world_to_camera`
+ :func:`~pinnvs.camera.project`) by a camera that is level by construction: a different path
from the estimator's ray rotation.
"""
import numpy as np
import pytest

from pinnvs.augmented import StateLayout
from pinnvs.camera import level_camera_pixels, project, world_to_camera
from pinnvs.control.base import Observation
from pinnvs.frames import R_BODY_CAM_NOMINAL, euler_to_rotmat, rotmat_to_quat
from pinnvs.measured import ADVSStateEstimator

F_PX = 249.6
#: a 0.3 m marker 3.5 m below the camera, off centre, turned by 0.4 rad
C, S = np.cos(0.4), np.sin(0.4)
CORNERS = np.array([[0.3 + 0.15 * (C * a - S * b), -0.2 + 0.15 * (S * a + C * b), 0.0]
                    for a, b in ((-1, 1), (1, 1), (1, -1), (-1, -1))])
P_CAM = np.array([0.0, 0.0, 3.5])


def _obs(t, euler, image_t=None):
    R = euler_to_rotmat(*euler)
    uv = project(world_to_camera(CORNERS, R, P_CAM, R_BODY_CAM_NOMINAL), F_PX)
    return Observation(t=t, p_world=P_CAM, v_world=np.zeros(3), q_wb=rotmat_to_quat(R),
                       w_body=np.zeros(3), uv_px=uv, visible=True,
                       image_t=t if image_t is None else image_t, range_m=np.nan), uv


def test_level_pixels_equal_the_projection_of_a_level_camera():
    psi = 0.7
    level = project(world_to_camera(CORNERS, euler_to_rotmat(0.0, 0.0, psi), P_CAM,
                                    R_BODY_CAM_NOMINAL), F_PX)
    for phi, theta in ((0.2, -0.1), (-0.3, 0.25), (0.0, 0.0)):
        obs, raw = _obs(0.0, (phi, theta, psi))
        got = level_camera_pixels(raw, euler_to_rotmat(phi, theta, psi), F_PX)
        np.testing.assert_allclose(got, level, atol=1e-9)
        if phi or theta:     # the raw pixels move by about f * tilt
            assert np.max(np.abs(raw - level)) > 10.0


def test_estimator_level_camera_removes_the_rotation_from_pixels_and_rates():
    """The vehicle rocks in place: the raw pixels and their rates swing by tens of px and
    px/s, the level camera's stay fixed and zero (to rounding)."""
    lay = StateLayout(4)
    est_raw = ADVSStateEstimator(f_px=F_PX, h_source="marker", marker_size_m=0.3)
    est_lvl = ADVSStateEstimator(f_px=F_PX, h_source="marker", marker_size_m=0.3, level_camera=True)
    raw_r, lvl_r, raw_rd, lvl_rd = [], [], [], []
    for k in range(40):
        t = 0.02 * k
        euler = (0.25 * np.sin(2 * np.pi * t), 0.2 * np.cos(3 * t), 0.5)
        obs, _ = _obs(t, euler)
        e_raw, e_lvl = est_raw.update(obs), est_lvl.update(obs)
        raw_r.append(e_raw[lay.r]), lvl_r.append(e_lvl[lay.r])
        if k:
            assert est_lvl.valid and est_raw.valid
            raw_rd.append(e_raw[lay.r_dot]), lvl_rd.append(e_lvl[lay.r_dot])
    raw_r, lvl_r = np.array(raw_r), np.array(lvl_r)
    assert np.ptp(raw_r, axis=0).max() > 50.0
    assert np.ptp(lvl_r, axis=0).max() < 1e-6
    assert np.abs(np.array(raw_rd)).max() > 100.0
    assert np.abs(np.array(lvl_rd)).max() < 1e-4
    # the height from the marker's size uses the raw corners and is right either way
    assert e_lvl[lay.h] == pytest.approx(3.5, rel=1e-6)
    assert e_raw[lay.h] == pytest.approx(3.5, rel=1e-6)


def test_level_pixels_use_the_attitude_at_the_frame_time():
    """A frame taken 2 ticks before the observation is turned by the attitude *then*."""
    est = ADVSStateEstimator(f_px=F_PX, h_source="marker", marker_size_m=0.3, level_camera=True)
    lay = StateLayout(4)
    psi = 0.5
    level = project(world_to_camera(CORNERS, euler_to_rotmat(0.0, 0.0, psi), P_CAM,
                                    R_BODY_CAM_NOMINAL), F_PX).ravel()
    eulers = [(0.0, 0.0, psi), (0.1, 0.0, psi), (0.2, -0.1, psi)]
    for k, e in enumerate(eulers[:2]):
        est.update(_obs(0.02 * k, e)[0])
    _, uv_then = _obs(0.02, eulers[1])          # the frame of tick 1, seen at tick 2
    R2 = euler_to_rotmat(*eulers[2])
    obs = Observation(t=0.04, p_world=P_CAM, v_world=np.zeros(3), q_wb=rotmat_to_quat(R2),
                      w_body=np.zeros(3), uv_px=uv_then, visible=True, image_t=0.02,
                      range_m=np.nan)
    eta = est.update(obs)
    np.testing.assert_allclose(eta[lay.r], level, atol=1e-9)


# --- the camera's latency --------------------------------------------------------------------
from pinnvs.frames import quat_to_rotmat  # noqa: E402
from pinnvs.measured import attitude_at, estimate_image_latency_s  # noqa: E402


def test_attitude_interpolation_between_ticks():
    """Rotation about one axis at a constant rate: the interpolated attitude's angle is the
    linear one to well under a milliradian at 20 ms ticks (nlerp against the exact slerp)."""
    rate = 2.0                                           # rad/s about body x
    t_k = 0.02 * np.arange(10)
    q_k = np.array([rotmat_to_quat(euler_to_rotmat(rate * t, 0.0, 0.3)) for t in t_k])
    t = np.array([0.013, 0.051, 0.117])
    R = quat_to_rotmat(attitude_at(t_k, q_k, t))
    for Ri, ti in zip(R, t):
        np.testing.assert_allclose(Ri, euler_to_rotmat(rate * ti, 0.0, 0.3), atol=2e-4)


def test_latency_is_recovered_from_frames_and_attitudes():
    """The vehicle rocks above a still marker (a slow sway plus the few-hertz jitter of an
    attitude loop, which is what the band-passed criterion sees); each frame is stamped ``d``
    after it was taken: the estimate is ``d`` (on the grid), and a vehicle that does not rotate
    gives None."""
    t_k = 0.02 * np.arange(150)
    eul = lambda t: (0.15 * np.sin(2 * np.pi * 1.3 * t) + 0.03 * np.sin(2 * np.pi * 4.1 * t),
                     0.1 * np.cos(2 * np.pi * 0.9 * t) + 0.03 * np.cos(2 * np.pi * 3.7 * t), 0.5)
    q_k = np.array([rotmat_to_quat(euler_to_rotmat(*eul(t))) for t in t_k])
    for d in (0.0, 0.02, 0.045, 0.08):
        cap = t_k[5:]                                   # capture times, stamped cap + d
        uv = np.array([_obs(tc, eul(tc))[1] for tc in cap])
        est, costs = estimate_image_latency_s(cap + d, uv, t_k, q_k, F_PX)
        assert est == pytest.approx(d, abs=0.0026), (d, est)
        assert np.argmin(costs) == int(round(est / 0.005))
    still = np.array([rotmat_to_quat(euler_to_rotmat(0.0, 0.0, 0.5))] * len(t_k))
    uv = np.array([_obs(tc, (0.0, 0.0, 0.5))[1] for tc in t_k[5:]])
    est, _ = estimate_image_latency_s(t_k[5:] + 0.04, uv, t_k, still, F_PX)
    assert est is None


def test_nmpc_estimates_the_latency_online_and_tracks():
    """A 60 ms camera latency, unknown to the controller: with the latency 0 the level camera
    keeps part of the vehicle's own rotation and the NMPC loses the marker; estimated online
    it tracks (the truth judges; the controller never reads it)."""
    from pinnvs.control.mpc.controller import NMPCController
    from pinnvs.control.mpc.flights import fly_tracking
    from pinnvs.effects.catalog import PixelLatency

    out = {}
    for lat in (0.0, "auto"):
        c = NMPCController(image_latency_s=lat)
        _, m = fly_tracking(c, duration_s=10.0, effects=[PixelLatency(delay_s=0.06)])
        out[lat] = (m, c)
    m0, ma = out[0.0][0], out["auto"][0]
    assert out["auto"][1].estimator.image_latency_s == pytest.approx(0.06, abs=0.006)
    assert ma["visible"] > 0.95 and ma["err_mean_m"] < 0.25
    assert m0["err_mean_m"] > 2 * ma["err_mean_m"]


def test_focal_length_from_the_marker_size_and_the_range():
    """A camera whose focal length is 1.5x the nominal one, on a clean flight: the estimate from
    the marker's apparent size and the range sensor converges to 1.5 (noisy flights:
    tests/test_focal_estimate.py)."""
    from pinnvs.effects.catalog import CameraFocal
    from pinnvs.sim.runner import fly

    log = fly("circle", radius_m=1.0, speed_mps=0.5, duration_s=5.0, seed=0,
              effects=[CameraFocal(scale=1.5)])
    from pinnvs.measured import advs_states_from_log

    est = ADVSStateEstimator(f_px=float(log.meta["f"]), level_camera=True,
                             focal_from_marker=True,
                             t_body_cam_m=np.asarray(log.meta.get("t_body_cam", [0, 0, -0.06])))
    advs_states_from_log(log, estimator=est)
    assert est.focal_scale_est == pytest.approx(1.5, rel=0.01)
    assert est.f_used_px == pytest.approx(1.5 * float(log.meta["f"]), rel=0.01)
    plain = ADVSStateEstimator(f_px=float(log.meta["f"]), level_camera=True)
    advs_states_from_log(log, estimator=plain)
    assert plain.focal_scale_est == 1.0
