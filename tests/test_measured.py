"""The ADVS state from measurements (pinnvs.measured) against the true pose's state."""
import math

import numpy as np
import pytest

from pinnvs.augmented import StateLayout, state_from_pose
from pinnvs.camera import marker_corners_world
from pinnvs.control.base import Observation
from pinnvs.control.pid import ImagePID
from pinnvs.frames import euler_to_quat, quat_to_rotmat, rotmat_to_euler
from pinnvs.logs import FlightLog
from pinnvs.params import CAMERA
from pinnvs.measured import (ADVSStateEstimator, advs_input, advs_states_from_log,
                             euler_rates_from_body_rates, marker_height_m,
                             wrench_from_advs_input)
from pinnvs.sim.runner import fly
from pinnvs.sim.scene import GEOMETRY
from pinnvs.sim.trajectories import make_trajectory

LAY = StateLayout(4)


class Recording(ImagePID):
    """The PID, with an online estimator beside it recording what it gives at every tick."""

    def __init__(self, **kw):
        self.est = ADVSStateEstimator()
        self.rows: list = []
        super().__init__(**kw)

    def reset(self):
        super().reset()
        self.est.reset()
        self.rows = []

    def update(self, obs):
        self.rows.append((self.est.update(obs), self.est.valid))
        return super().update(obs)


def _true_states(log):
    """``state_from_pose`` of the simulator's exact pose (log.truth) and the true marker."""
    tr, m = log.truth, log.meta
    path = make_trajectory(m["trajectory"]["name"], radius_m=m["trajectory"]["radius_m"],
                           speed_mps=m["trajectory"]["speed_mps"])
    t_bc = np.asarray(m["t_body_cam"], dtype=float)
    out = np.full((len(log), LAY.size), np.nan)
    for k, t in enumerate(log.t):
        R = quat_to_rotmat(tr.q_wb[k])
        e, w = rotmat_to_euler(R), tr.w_body[k]
        x, y, _, _, yaw = path.state(float(t))
        P = marker_corners_world([x, y, GEOMETRY.agv_top_m], yaw, m["marker_size"])
        p_cam = tr.p_world[k] + R @ t_bc
        v_cam = tr.v_world[k] + R @ np.cross(w, t_bc)
        try:
            out[k] = state_from_pose(p_cam, v_cam, e, euler_rates_from_body_rates(e, w), P,
                                     plane_height_m=GEOMETRY.agv_top_m)
        except ValueError:   # a corner behind the camera
            pass
    return out


@pytest.fixture(scope="module")
def static_flight():
    """A perfect estimator, projected camera, a static marker, the vehicle starting off it."""
    return fly("circle", speed_mps=0.0, duration_s=4.0, truth=True, start_offset_m=(0.6, -0.4),
               start_yaw_rad=0.3)


def test_measured_state_matches_the_true_pose(static_flight):
    log = static_flight
    t, eta, u, valid = advs_states_from_log(log)
    ref = _true_states(log)
    assert not valid[0] and valid[1:].all()          # no rate at the first frame
    v = valid
    # pixels, attitude, Euler rates, h_dot: exact (same floats up to rounding)
    np.testing.assert_allclose(eta[v][:, LAY.r], ref[v][:, LAY.r], atol=1e-9)
    np.testing.assert_allclose(eta[v][:, LAY.euler], ref[v][:, LAY.euler], atol=1e-12)
    np.testing.assert_allclose(eta[v][:, LAY.euler_rates], ref[v][:, LAY.euler_rates],
                               atol=1e-12)
    np.testing.assert_allclose(eta[v, 1], ref[v, 1], atol=1e-12)
    # h from the range sensor: read at the start of the last 2 ms physics step
    vz_max = np.max(np.abs(ref[:, 1]))
    assert np.max(np.abs(eta[v, 0] - ref[v, 0])) <= vz_max * 0.002 + 1e-9
    # r_dot: the 2-point difference of the true pixels, exactly ...
    dt = np.diff(t)
    d_true = np.diff(ref[:, LAY.r], axis=0) / dt[:, None]
    np.testing.assert_allclose(eta[1:][v[1:]][:, LAY.r_dot], d_true[v[1:]], atol=1e-7)
    # ... which is the mean of the true r_dot over the frame interval: the trapezoid of the
    # end-point rates is within a few per cent, the current rate (half a frame late) is not
    mid = 0.5 * (ref[1:, LAY.r_dot] + ref[:-1, LAY.r_dot])[v[1:]]
    now = ref[1:, LAY.r_dot][v[1:]]
    got = eta[1:][v[1:]][:, LAY.r_dot]
    rms = np.sqrt(np.mean(ref[:, LAY.r_dot] ** 2))
    e_mid = np.sqrt(np.mean((got - mid) ** 2))
    e_now = np.sqrt(np.mean((got - now) ** 2))
    assert e_mid < 0.03 * rms
    assert e_mid < 0.5 * e_now


def test_pixels_exact_on_a_moving_target():
    log = fly("lemniscate", duration_s=3.0, truth=True)
    t, eta, u, valid, src = advs_states_from_log(log, return_h_source=True)
    ref = _true_states(log)
    assert valid.sum() > 0.9 * len(t)
    np.testing.assert_allclose(eta[valid][:, LAY.r], ref[valid][:, LAY.r], atol=1e-9)
    # h: read from the range sensor on the target plane (2 ms stale), or coasted on h_dot
    # where the ray passes beside the target (then it would read the ground, 0.3 m lower)
    rng = valid & (src == "range")
    coast = valid & (src == "coast")
    assert rng.sum() > 10
    # (a ray on the plate's 4 mm edge reads up to its thickness long)
    assert np.max(np.abs(eta[rng, 0] - ref[rng, 0])) < 5e-3
    if coast.any():
        assert np.max(np.abs(eta[coast, 0] - ref[coast, 0])) < 1e-2
    assert np.max(np.abs(eta[valid, 0] - ref[valid, 0])) < 0.05   # never the ground


@pytest.mark.parametrize("camera_hz", [50.0, 30.0])
def test_streaming_and_batch_agree(camera_hz):
    c = Recording(altitude_m=4.0)
    log = fly("lemniscate", duration_s=3.0, controller=c, camera_hz=camera_hz,
              start_offset_m=(0.3, 0.2))
    online = np.array([r[0] for r in c.rows])
    on_valid = np.array([r[1] for r in c.rows])
    t, eta, u, valid = advs_states_from_log(log)
    assert np.array_equal(on_valid, valid)
    if camera_hz == 50.0:    # every frame taken at a row's tick: the same floats, bit for bit
        assert np.array_equal(online, eta, equal_nan=True)
    else:                    # 30 frames/s between rows: frame times from the schedule
        np.testing.assert_allclose(online, eta, rtol=1e-9, atol=1e-9)
        # repeated frames hold the pixels and their rate
        same = np.all(eta[1:, LAY.r] == eta[:-1, LAY.r], axis=1)
        assert 0.25 < same.mean() < 0.5
        assert np.array_equal(eta[1:][same][:, LAY.r_dot], eta[:-1][same][:, LAY.r_dot],
                              equal_nan=True)


def _with(log, rows, **cols):
    df = log.data.copy()
    for c, val in cols.items():
        df.loc[rows, c] = val
    return FlightLog(df, dict(log.meta))


def test_not_visible_and_no_range(static_flight):
    log = static_flight
    img = [f"{c}{i}" for i in range(1, 5) for c in "uv"]
    lost = list(range(50, 55))
    lg = _with(log, lost, visible=0, **{c: np.nan for c in img})
    t, eta, u, valid = advs_states_from_log(lg)
    assert not valid[50:56].any()                        # lost, and no rate at re-acquisition
    assert valid[56:].all() and valid[1:50].all()
    assert np.isnan(eta[50:55][:, LAY.r]).all() and np.isnan(eta[50:56][:, LAY.r_dot]).all()
    # (the ray lands beside the plate here, 0.74-0.77 marker sides from the marker's centre:
    # the ground, 0.30 m lower; the last frame of the marker, 20 ms before, says so)
    assert np.isnan(eta[50:55, 0]).all()
    # over the marker, a lost marker leaves h to the range
    _, eta_b, _, valid_b, src_b = advs_states_from_log(
        _with(log, list(range(150, 155)), visible=0, **{c: np.nan for c in img}),
        return_h_source=True)
    assert set(src_b[150:155]) == {"range"} and not valid_b[150:156].any()
    np.testing.assert_allclose(eta_b[150:155, 0], _true_states(log)[150:155, 0], atol=2e-3)
    # no range: h coasts on h_dot for up to 1 s, then comes from the marker's apparent size
    # and the attitude (exact here: a calibrated camera and a perfect estimate)
    ref = _true_states(log)
    lg2 = _with(log, list(range(100, 180)), depth=np.nan)
    t2, eta2, _, valid2, src = advs_states_from_log(lg2, return_h_source=True)
    assert valid2[100:180].all()
    # (the vehicle starts off the marker: the ray misses it and, with nothing to coast from,
    # h comes from the marker until the vehicle is over it)
    assert set(src[:100]) == {"marker", "range"} and src[99] == "range"
    assert set(src[180:]) == {"range"}
    coast = np.flatnonzero(src == "coast")
    assert coast.tolist() == list(range(100, 150))          # 1 s at 50 Hz after row 99
    np.testing.assert_allclose(eta2[coast, 0], ref[coast, 0], atol=2e-3)
    assert set(src[150:180]) == {"marker"}
    np.testing.assert_allclose(eta2[150:180, 0], ref[150:180, 0], atol=1e-9)
    # neither: h NaN, invalid
    lg3 = _with(lg, lost, depth=np.nan)
    _, eta3, _, valid3 = advs_states_from_log(lg3)
    assert np.isnan(eta3[50:55, 0]).all() and not valid3[50:55].any()


def _obs(t, uv, image_t=None, visible=True, rng=4.0):
    return Observation(t=t, p_world=np.zeros(3), v_world=np.zeros(3),
                       q_wb=np.array([1.0, 0, 0, 0]), w_body=np.zeros(3),
                       uv_px=np.asarray(uv, float), visible=visible,
                       image_t=t if image_t is None else image_t, range_m=rng)


def test_rate_estimators_on_a_known_signal():
    base = np.array([[-30.0, 30.0], [30.0, 30.0], [30.0, -30.0], [-30.0, -30.0]])
    rate = np.array([5.0, -3.0])
    est = ADVSStateEstimator()
    flt = ADVSStateEstimator(rate_filter_tau_s=0.05)
    out, outf = [], []
    for k in range(40):
        t = 0.02 * k
        frame_t = 0.04 * (k // 2)           # every frame handed twice
        o = _obs(t, base + rate * frame_t, image_t=frame_t)
        out.append(est.update(o))
        outf.append(flt.update(o))
    out, outf = np.array(out), np.array(outf)
    np.testing.assert_allclose(out[2:, LAY.r_dot], np.tile(rate, 4)[None].repeat(38, 0),
                               rtol=1e-9)
    np.testing.assert_allclose(outf[-1, LAY.r_dot], np.tile(rate, 4), rtol=1e-9)
    # a step in the rate: the 2-point difference follows at once, the filter lags by tau
    est.reset()
    flt.reset()
    ramp = [base + rate * min(0.02 * k, 0.2) * 10 for k in range(30)]
    a = [est.update(_obs(0.02 * k, ramp[k])) for k in range(30)]
    b = [flt.update(_obs(0.02 * k, ramp[k])) for k in range(30)]
    assert np.allclose(a[12][LAY.r_dot], 0.0) and not np.allclose(b[12][LAY.r_dot], 0.0)
    expect = 10 * rate[0] * math.exp(-2 * 0.02 / 0.05)   # two frames after the stop
    assert b[12][LAY.r_dot][0] == pytest.approx(expect, rel=1e-9)


def test_a_detection_glitch_restarts_the_rate():
    base = np.array([[-30.0, 30.0], [30.0, 30.0], [30.0, -30.0], [-30.0, -30.0]])
    est = ADVSStateEstimator()
    out = []
    for k in range(6):
        jump = 100.0 if k >= 3 else 0.0       # 100 px in 20 ms: 5000 px/s
        out.append((est.update(_obs(0.02 * k, base + jump + k)), est.valid))
    assert [v for _, v in out] == [False, True, True, False, True, True]
    np.testing.assert_allclose(out[5][0][LAY.r_dot], 50.0)


def test_inputs_and_marker_height():
    q = euler_to_quat(0.1, -0.2, 0.7)
    u = advs_input(15.0, [0.01, -0.02, 0.003], q)
    R = quat_to_rotmat(q)
    np.testing.assert_allclose(u[[1, 2, 0]], 15.0 * R[:, 2])
    thrust, M = wrench_from_advs_input(u, q)
    assert thrust == pytest.approx(15.0) and np.allclose(M, [0.01, -0.02, 0.003])
    # hover, level: [m g, 0, 0, 0, 0, 0]
    np.testing.assert_allclose(advs_input(14.7, [0, 0, 0], [1, 0, 0, 0]), [14.7, 0, 0, 0, 0, 0])
    # the marker's height from its image, against a projection at a known height and tilt
    from pinnvs.augmented import pixels_from_pose
    from pinnvs.frames import R_BODY_CAM_NOMINAL, euler_to_rotmat
    P = marker_corners_world([0.2, -0.1, 0.3], 0.4, 0.5)
    eul = (0.05, -0.08, 1.0)
    uv = pixels_from_pose([0.0, 0.1, 3.3], eul, P).reshape(4, 2)
    R_wc = euler_to_rotmat(*eul) @ R_BODY_CAM_NOMINAL
    assert marker_height_m(uv, R_wc, CAMERA.f_px, 0.5) == pytest.approx(3.0, rel=1e-12)


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_points"):
        ADVSStateEstimator(n_points=5)
    with pytest.raises(ValueError, match="h_source"):
        ADVSStateEstimator(h_source="baro")
    with pytest.raises(ValueError, match="rate_filter_tau_s"):
        ADVSStateEstimator(rate_filter_tau_s=-1)
    log = fly("circle", duration_s=0.2)
    df = log.data.drop(columns=[f"{c}{i}" for i in range(1, 5) for c in "uv"])
    with pytest.raises(ValueError, match="image columns"):
        advs_states_from_log(FlightLog(df, {k: v for k, v in log.meta.items()}))
