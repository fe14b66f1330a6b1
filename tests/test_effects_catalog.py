"""Effects catalog: each hook does what its formula says; presets; specs."""
import numpy as np
import pytest

import pinnvs.effects as E
from pinnvs.effects.base import CameraTruth, TruthState
from pinnvs.frames import R_BODY_CAM_NOMINAL, euler_to_rotmat


def _truth(v=(1.0, -0.5, 0.2), R=None, f=(3.7, 3.7, 3.7, 3.7), h=4.0):
    return TruthState(t=0.0, p_world=np.array([0, 0, h]), v_world=np.array(v, float),
                      R_world_body=np.eye(3) if R is None else R, w_body=np.zeros(3),
                      rotor_thrust_N=np.array(f, float), thrust_cmd_N=sum(f), height_agl_m=h,
                      dt=1e-3)


def test_linear_drag_force_is_minus_D_v_body():
    R = euler_to_rotmat(0.1, -0.2, 0.7)
    s = _truth(R=R)
    F, tau = E.LinearDrag(k_xy=0.3, k_z=0.1).wrench(s, np.random.default_rng(0))
    vb = R.T @ s.v_world
    np.testing.assert_allclose(R.T @ F, -np.array([0.3, 0.3, 0.1]) * vb, atol=1e-12)
    assert not tau.any()


def test_wind_is_drag_on_air_relative_velocity_and_vanishes_in_still_air_motion():
    s = _truth(v=(2.0, 1.0, 0.0))
    F, _ = E.Wind(vx=2.0, vy=1.0, k_xy=0.3).wrench(s, None)
    np.testing.assert_allclose(F, 0.0, atol=1e-12)   # moving with the air: no force
    F, _ = E.Wind(vx=2.0, vy=0.0, k_xy=0.3).wrench(_truth(v=(0, 0, 0)), None)
    np.testing.assert_allclose(F, [0.6, 0.0, 0.0], atol=1e-12)


def test_quadratic_drag_scales_with_speed_squared():
    e = E.QuadraticDrag(c=0.1)
    F1, _ = e.wrench(_truth(v=(1.0, 0, 0)), None)
    F2, _ = e.wrench(_truth(v=(2.0, 0, 0)), None)
    assert F2[0] == pytest.approx(4 * F1[0]) and F1[0] == pytest.approx(-0.1)


def test_motor_lag_step_response_is_first_order():
    e = E.MotorLag(tau_s=0.05)
    f = np.zeros(4)
    for _ in range(50):                                      # 50 ms = one time constant
        f = e.actuate(np.full(4, 2.0), f, 1e-3, None)
    np.testing.assert_allclose(f, 2.0 * (1 - np.exp(-1.0)), rtol=1e-9)


def test_ground_effect_follows_cheeseman_bennett_and_vanishes_high_up():
    e = E.GroundEffect(rotor_radius_m=0.127)
    F_low, _ = e.wrench(_truth(h=0.2), None)
    T = 4 * 3.7
    assert F_low[2] == pytest.approx(T * (1 / (1 - (0.127 / 0.8) ** 2) - 1))
    F_high, _ = e.wrench(_truth(h=4.0), None)
    assert F_high[2] < 1e-3 * T


def test_torque_bias_is_thrust_about_displaced_com():
    _, tau = E.TorqueBias(com_x_m=0.01, com_y_m=-0.02).wrench(_truth(), None)
    T = 4 * 3.7
    np.testing.assert_allclose(tau, [0.02 * T, 0.01 * T, 0.0])


def test_actuator_effects_and_asymmetry():
    f = np.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(E.ThrustScale(scale=0.9).actuate(f, f, 1e-3, None), 0.9 * f)
    np.testing.assert_allclose(E.PropellerAsymmetry(0.1, 0, 0, -0.1).actuate(f, f, 1e-3, None),
                               [1.1, 2.0, 3.0, 3.6])
    np.testing.assert_allclose(E.PropellerElasticity(e_per_N=0.01).actuate(f, f, 1e-3, None),
                               f - 0.01 * f ** 2)


def test_camera_effects():
    cam = CameraTruth(f_px=250.0, R_body_cam=R_BODY_CAM_NOMINAL)
    assert E.CameraFocal(scale=1.1).camera(cam).f_px == pytest.approx(275.0)
    R = E.CameraTilt(roll_rad=0.1).camera(cam).R_body_cam
    assert np.allclose(R.T @ R, np.eye(3)) and not np.allclose(R, R_BODY_CAM_NOMINAL)
    rng = np.random.default_rng(0)
    uv = np.zeros((4, 2))
    lat = E.PixelLatency(delay_s=0.04)
    outs = [lat.corrupt_pixels(uv + k, 0.02 * k, rng) for k in range(5)]
    assert outs[0] is None and outs[1] is None and np.allclose(outs[2], uv) \
        and np.allclose(outs[4], uv + 2)
    noisy = np.array([E.PixelNoise(sigma_px=0.5).corrupt_pixels(uv, 0, rng) for _ in range(400)])
    assert noisy.std() == pytest.approx(0.5, rel=0.1)


def test_camera_tilt_regressor_matches_finite_difference():
    from pinnvs.effects.signals import Signals
    p = np.array([[0.3, -0.2, 4.0], [-0.5, 0.4, 3.0]])
    sig = Signals(t=np.zeros(2), dt=np.ones(2), p_world=np.zeros((2, 3)),
                  v_world=np.zeros((2, 3)), R_wb=np.stack([np.eye(3)] * 2),
                  w_body=np.zeros((2, 3)), thrust_N=np.zeros(2), moments_body=np.zeros((2, 3)),
                  thrust_rate=np.zeros(2), moments_rate=np.zeros((2, 3)), height_m=np.ones(2),
                  mass_kg=1.5, inertia_kgm2=np.array([.015, .015, .03]), g=9.8,
                  p_cam_m=p, f_px=250.0, pixel_ok=np.ones(2, bool), uv_meas_px=np.zeros((2, 2)))
    regs = E.CameraTilt.regressors(sig)
    eps = 1e-6
    for i, name in enumerate(("roll_rad", "pitch_rad", "yaw_rad")):
        a = np.zeros(3)
        a[i] = eps
        Rd = E.rotation_xyz(*a)
        q = p @ Rd                                    # R_delta^T p
        fd = (250 * q[:, :2] / q[:, 2:3] - 250 * p[:, :2] / p[:, 2:3]) / eps
        np.testing.assert_allclose(regs[name]["pixel"], fd, rtol=1e-4, atol=1e-6)


def test_presets_differ_and_are_seeded():
    g = [e.name for e in E.preset("gazebo", 0)]
    r = [e.name for e in E.preset("real", 0)]
    assert "gaussian_disturbance" in g and "polynomial_drag" in g and "wind" in r
    assert [str(e) for e in E.preset("real", 5)] == [str(e) for e in E.preset("real", 5)]
    assert [str(e) for e in E.preset("real", 5)] != [str(e) for e in E.preset("real", 6)]
    with pytest.raises(KeyError, match="presets"):
        E.preset("nope")


def test_one_vehicle_many_flights():
    """``vehicle=K``: the airframe and camera are the same on every flight (any flight seed),
    the wind is each flight's own; another vehicle seed is another airframe; without a
    vehicle every draw follows the flight's generator exactly as before (the same effects as
    the preset always gave). Specs name it as ``"real:vehicle=K"``; a bad option is named."""
    from pinnvs.effects.presets import REAL_VEHICLE, parse_preset_spec
    from pinnvs.experiments.spec import ExperimentSpec
    from pinnvs.learn.data import TransitionConfig
    from pinnvs.sim.runner import resolve_effects

    for name in ("real", "gazebo"):
        a, b = E.preset(name, 1, vehicle=0), E.preset(name, 2, vehicle=0)
        veh = slice(1, None)                    # the first effect is the flight's environment
        assert [str(e) for e in a[veh]] == [str(e) for e in b[veh]]
        assert [str(e) for e in E.preset(name, 1, vehicle=3)[veh]] != [str(e) for e in a[veh]]
    wa, wb = E.preset("real", 1, vehicle=0)[0], E.preset("real", 2, vehicle=0)[0]
    assert (wa.vx, wa.vy) != (wb.vx, wb.vy) and wa.k_xy == wb.k_xy      # rotor drag: the vehicle's
    same = [str(e) for e in E.preset("real", np.random.default_rng(7))]
    assert [str(e) for e in resolve_effects(["real"], np.random.default_rng(7))] == same
    got = resolve_effects(["real:vehicle=0"], np.random.default_rng(4))
    assert [str(e) for e in got] == [str(e) for e in E.preset("real", 4, vehicle=0)]
    assert parse_preset_spec("real:vehicle=2") == ("real", 2) and parse_preset_spec("wind") is None
    with pytest.raises(ValueError, match="vehicle"):
        parse_preset_spec("real:vehicle=-1")
    with pytest.raises(ValueError, match="only 'vehicle=K'"):
        parse_preset_spec("real:speed=2")
    # the experiments fly the vehicle whose flights make D
    assert ExperimentSpec().vehicle == TransitionConfig().real_vehicle == REAL_VEHICLE


def test_specs_and_bad_parameters():
    assert E.effects_from_specs(["wind:vx=1.5"])[0].vx == 1.5
    with pytest.raises(ValueError, match="k_xy"):
        E.LinearDrag(k_xy=-1)
    with pytest.raises(KeyError, match="catalog"):
        E.make_effect("no_such_effect")
