"""The online focal length from the marker's size and the range sensor
(:class:`pinnvs.measured.MarkerFocalEstimator`), and the range height it relies on.

Judged against what the simulator was told (the ``camera_focal`` effect's scale, drawn into the
sidecar with ``record_effects``) and its exact state (``log.truth``): a test may read the
truth, the estimators never do.
"""
import re

import numpy as np
import pytest

from pinnvs.camera import project, world_to_camera
from pinnvs.control.pid import ImagePID
from pinnvs.frames import R_BODY_CAM_NOMINAL, euler_to_rotmat, quat_to_rotmat
from pinnvs.logs import FlightLog
from pinnvs.measured import (ADVSStateEstimator, MarkerFocalEstimator, advs_states_from_log,
                             marker_coords)
from pinnvs.sim.plant import EstimatorNoise
from pinnvs.sim.runner import fly

#: what the noisy flights add to a clean model: the `real` preset's camera defects at their
#: largest, and the EKF-like estimate (no wind or drag: the test is about the camera)
NOISY = ("pixel_noise:sigma_px=1.0,dropout=0.02", "pixel_latency:delay_s=0.04",
         "camera_tilt:roll_rad=0.02,pitch_rad=-0.02", "principal_point:cx_px=3,cy_px=-3")


def _true_scale(log) -> float:
    s = 1.0
    for e in log.meta["effects"]:
        m = re.match(r"camera_focal\(scale=([0-9.e+-]+)\)", e)
        if m:
            s *= float(m.group(1))
    return s


def _flight(scale, effects=NOISY, seed=0, **kw):
    """The PID (itself estimating f) over a circle, and the scale the camera really has."""
    fx = list(effects) + ([f"camera_focal:scale={scale}"] if scale != 1.0 else [])
    pid = ImagePID(altitude_m=4.0, focal_from_marker=True)
    kw = dict(dict(radius_m=1.0, speed_mps=0.5, duration_s=8.0,
                   estimator_noise=EstimatorNoise.ekf_like()), **kw)
    log = fly("circle", controller=pid, seed=seed, effects=fx, record_effects=True,
              truth=True, **kw)
    return log, pid, _true_scale(log)


def test_marker_coords_place_a_point_on_the_marker_whatever_the_camera():
    """The homography of the corners puts a point of the marker's plane where it is, in
    marker sides from the centre, for any attitude and focal length."""
    side = 0.5
    centre = np.array([0.3, -0.2, 0.0])
    sq = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]])
    for f in (100.0, 250.0, 600.0):
        for euler in ((0.0, 0.0, 0.0), (0.3, -0.2, 0.7)):
            R = euler_to_rotmat(*euler)
            cam = np.array([0.0, 0.0, 3.5])
            uv = project(world_to_camera(centre + side * sq, R, cam, R_BODY_CAM_NOMINAL), f)
            for ab in ((0.1, 0.2), (-0.4, 0.45), (0.9, -1.3)):
                P = centre + side * np.array([ab[0], ab[1], 0.0])
                pt = project(world_to_camera(P[None], R, cam, R_BODY_CAM_NOMINAL), f)[0]
                np.testing.assert_allclose(marker_coords(uv, pt), ab, atol=1e-9)
    assert np.all(np.isnan(marker_coords(np.zeros((4, 2)), (1.0, 2.0))))


@pytest.mark.parametrize("scale", [0.6, 1.0, 1.7])
def test_the_estimate_converges_to_the_camera_in_a_noisy_flight(scale):
    """With 1 px corner noise and dropouts, 40 ms latency, an unknown 0.02 rad camera tilt, a
    3 px principal point and the EKF-like estimate, the PID's online estimate (and the ADVS
    estimator's, run over the same log) ends within 2 % of the camera's true scale, and it
    got there within the first second (the marker starts under the vehicle)."""
    log, pid, s_true = _flight(scale)
    assert pid.focal.n_samples > 10
    assert pid.focal.scale == pytest.approx(s_true, rel=0.02)
    est = ADVSStateEstimator(f_px=float(log.meta["f"]), level_camera=True,
                             focal_from_marker=True, image_latency_s=0.04,
                             t_body_cam_m=np.asarray(log.meta["t_body_cam"]))
    advs_states_from_log(log, estimator=est)
    assert est.focal_scale_est == pytest.approx(s_true, rel=0.02)
    first_s = FlightLog(log.data.loc[log.data["t"] < 1.0].copy(), dict(log.meta))
    e1 = ADVSStateEstimator(f_px=float(log.meta["f"]), focal_from_marker=True,
                            image_latency_s=0.04, t_body_cam_m=np.asarray(log.meta["t_body_cam"]))
    advs_states_from_log(first_s, estimator=e1)
    assert e1.focal.n_samples > 5
    assert e1.focal_scale_est == pytest.approx(s_true, rel=0.03)
    fresh = MarkerFocalEstimator(float(log.meta["f"]), float(log.meta["marker_size"]))
    assert fresh.scale == 1.0 and fresh.n_samples == 0


def test_pixel_noise_alone_does_not_bias_the_estimate():
    """Corner noise alone, calibrated camera, three flights: each within 1.5 % of 1 and their
    mean within 0.5 % (the estimator it replaced read up to +5 % here: ranges from beside
    the plate, always farther, read f high)."""
    got = []
    for seed in range(3):
        log, pid, s_true = _flight(1.0, effects=("pixel_noise:sigma_px=1.0",), seed=seed,
                                   estimator_noise=None)
        assert s_true == 1.0
        got.append(pid.focal.scale)
    got = np.array(got)
    assert np.all(np.abs(got - 1.0) < 0.015), got
    assert abs(got.mean() - 1.0) < 0.005, got


def test_range_height_is_the_marker_planes_on_the_real_preset():
    """On the `real` preset's Table II flight, the heights the estimator takes from the range
    sensor, and those it coasts on, are the marker plane's (mean within 1 cm of the truth, 3 cm coasting; 99 %
    within 8 cm: four times the range noise's 2 cm; the wheels are 14 cm lower): a ray beside the
    plate (wheels 14 cm, ground 30 cm lower) is told by where it lands on the marker. (Before,
    one such reading became the prediction the plate's own readings then failed: 89-94 % of
    the range samples read the ground.)"""
    log = fly("lemniscate", radius_m=1.0, speed_mps=0.5, duration_s=12.0, seed=1,
              effects=["real"], estimator_noise=EstimatorNoise.ekf_like(), truth=True)
    tr = log.truth
    R = quat_to_rotmat(tr.q_wb)
    h_true = tr.col("z") + (R @ np.asarray(log.meta["t_body_cam"]))[:, 2] - tr.col("tz")
    _, eta, _, _, src = advs_states_from_log(log, return_h_source=True, level_camera=True,
                                             image_latency_s="auto")
    # (a coast starts from one range reading, 2 cm noise, and drifts with the EKF's h_dot)
    for which, bias_m in (("range", 0.01), ("coast", 0.03)):
        e = (eta[:, 0] - h_true)[src == which]
        assert e.size > 50
        assert abs(e.mean()) < bias_m and np.mean(np.abs(e) < 0.08) > 0.99, (which, e.mean())


def test_the_pid_flies_a_wide_camera_with_the_estimate():
    """A camera with 0.2962 times the nominal focal length (the paper's 70.38 % below): the
    PID with the nominal f misjudges the marker's depth 3.4 times and tracks worse; with the
    online estimate it tracks as with a calibrated camera."""
    from pinnvs.experiments.metrics import DEFAULT_DTW, track_dtw

    kw = dict(radius_m=1.0, speed_mps=0.5, duration_s=12.0, seed=0, truth=True,
              effects=["real", "camera_focal:scale=0.2962"],
              estimator_noise=EstimatorNoise.ekf_like())
    d = {}
    for focal in (False, True):
        log = fly("lemniscate", controller=ImagePID(focal_from_marker=focal), **kw)
        d[focal] = track_dtw(log.truth, DEFAULT_DTW)
    assert d[True] < 0.3 and d[False] > 1.5 * d[True], d


def test_nominal_pixels_are_the_cameras_scaled_by_the_estimate():
    """``nominal_pixels``: the state's pixels are the camera's times f_nominal / f_estimated
    (what the nominal camera would see), and without the focal estimate nothing changes."""
    log, _, s_true = _flight(1.5, effects=(), estimator_noise=None, duration_s=3.0)
    kw = dict(f_px=float(log.meta["f"]), level_camera=True, focal_from_marker=True,
              t_body_cam_m=np.asarray(log.meta["t_body_cam"]))
    _, e_cam, _, v = advs_states_from_log(log, **kw)
    est = ADVSStateEstimator(nominal_pixels=True, **kw)
    _, e_nom, _, v2 = advs_states_from_log(log, estimator=est)
    assert np.array_equal(v, v2) and est.focal_scale_est == pytest.approx(1.5, rel=1e-3)
    late = np.flatnonzero(v)[-20:]
    lay = est.layout
    np.testing.assert_allclose(e_nom[late][:, lay.r] * 1.5, e_cam[late][:, lay.r], rtol=2e-3)
    kw.pop("focal_from_marker")
    _, e0, _, _ = advs_states_from_log(log, nominal_pixels=True, **kw)
    _, e1, _, _ = advs_states_from_log(log, **kw)
    assert np.array_equal(e0, e1, equal_nan=True)
