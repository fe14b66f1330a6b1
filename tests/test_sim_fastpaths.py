"""The closed loop's float fast paths agree with the array formulas they stand in for."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from pinnvs.control.attitude import AttitudeController, AttitudeGains, RateController  # noqa: E402
from pinnvs.effects.base import Effect  # noqa: E402
from pinnvs.frames import R_BODY_CAM_NOMINAL, euler_to_rotmat, quat_to_rotmat  # noqa: E402
from pinnvs.params import LOOP_RATES, TABLE_I  # noqa: E402
from pinnvs.sim.plant import Plant  # noqa: E402
from pinnvs.sim.scene import build_model  # noqa: E402
from pinnvs.sim.trajectories import make_trajectory  # noqa: E402
from pinnvs.sim.vision import ProjectedCamera  # noqa: E402


class _TiltedLens(Effect):
    """A camera mounted 4 deg off and a 3 % longer focal length (the true camera changes)."""

    name = "test_tilted_lens"

    def camera(self, cam):
        R = np.asarray(cam.R_body_cam) @ euler_to_rotmat(0.07, -0.03, 0.02)
        return type(cam)(f_px=cam.f_px * 1.03, R_body_cam=R,
                         t_body_cam_m=np.asarray(cam.t_body_cam_m) + [0.01, -0.02, 0.0])


class _ZeroWrench(Effect):
    """Overrides ``wrench`` (so the plant takes its general path) but pushes with nothing."""

    name = "test_zero_wrench"

    def wrench(self, s, rng):
        return np.zeros(3), np.zeros(3)


def test_float_projection_equals_the_array_projection():
    rng = np.random.default_rng(1)
    for effects in ([], [_TiltedLens()]):
        p = Plant(agv_trajectory=make_trajectory("cardioid", radius_m=1.5), effects=effects)
        cam = ProjectedCamera(p)
        seen = 0
        for _ in range(30):       # near the AGV (mostly in view), tilted, at a random time
            t = rng.uniform(0, 30)
            x, y = p.agv_trajectory.position(t) + rng.uniform(-1.2, 1.2, 2)
            p.reset(p_world=(x, y, rng.uniform(1.5, 6.0)), yaw_rad=rng.uniform(-3, 3))
            p.data.qpos[3:7] = np.array([1.0, *rng.normal(0, 0.1, 3)])
            p.data.qpos[3:7] /= np.linalg.norm(p.data.qpos[3:7])
            p.data.time = t
            uv_a, Z_a = cam.true_pixels()
            uv_f, Z_f = cam.true_pixels_f()
            assert np.allclose(Z_f, Z_a, rtol=0, atol=1e-12)
            assert np.allclose(np.reshape(uv_f, (4, 2)), uv_a, rtol=1e-12, atol=1e-9,
                               equal_nan=True)
            frame = cam.observe()
            hw, hh = TABLE_I.camera.width_px / 2, TABLE_I.camera.height_px / 2
            inside = bool(Z_a.min() > 0 and np.all(np.abs(uv_a) < [hw, hh]))
            assert frame.visible == inside
            if inside:
                seen += 1
                assert np.allclose(frame.uv_px, uv_a, rtol=1e-12, atol=1e-9)
        assert 8 <= seen < 30      # both branches exercised
    # upside down: the marker behind the camera -> NaN pixels, not visible
    p = Plant(agv_trajectory=make_trajectory("circle"))
    p.reset(p_world=(1.0, 0.0, 3.0))
    p.data.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]
    uv, Z = ProjectedCamera(p).true_pixels_f()
    assert min(Z) < 0 and np.isnan(uv).all() and not ProjectedCamera(p).observe().visible


def test_plain_step_path_equals_the_general_path():
    """No effect: one mj_step(nstep=n) call; an effect overriding a hook: the hold loop. With
    a zero wrench the two give the same trajectory, bit for bit."""
    runs = []
    for effects in ([], [_ZeroWrench()]):
        p = Plant(agv_trajectory=make_trajectory("lemniscate"), effects=effects)
        p.reset(p_world=(0.2, 0.1, 3.0))
        states = []
        for k in range(200):
            M = (0.02 * np.sin(0.1 * k), -0.015 * np.cos(0.07 * k), 0.004)
            p.step_n(TABLE_I.hover_thrust_N * (1 + 0.1 * np.sin(0.05 * k)), *M, 2)
            states.append(np.concatenate([p.data.qpos, p.data.qvel, p.data.mocap_pos[0]]))
        runs.append(np.array(states))
    assert np.array_equal(runs[0], runs[1])


def _reference_moments(q, w, q_des, yaw_rate, integral, gains, dt, J):
    """The docstring's attitude P + rate PI + gyroscopic term, with arrays."""
    R = quat_to_rotmat(q)
    q_conj = q * np.array([1, -1, -1, -1])
    w0, x0, y0, z0 = q_conj
    w1, x1, y1, z1 = q_des
    q_e = np.array([w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1, w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
                    w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1, w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1])
    w_des = 2 * np.array(gains.k_att) * np.sign(q_e[0]) * q_e[1:]
    w_des = w_des + yaw_rate * R.T @ [0, 0, 1]
    w_des = np.clip(w_des, -np.array(gains.rate_max), gains.rate_max)
    e = w_des - w
    integral = np.clip(integral + np.array(gains.k_rate_i) * e * dt, -np.array(gains.i_max),
                       gains.i_max)
    alpha = np.array(gains.k_rate_p) * e + integral
    Jv = np.array(J)
    return Jv * alpha + np.cross(w, Jv * w), integral


def test_inner_loop_floats_equal_the_array_equations():
    rng = np.random.default_rng(4)
    gains = AttitudeGains(i_max=(0.5, 0.4, 0.3))        # small: the clip is exercised
    att = AttitudeController(TABLE_I, LOOP_RATES, gains)
    dt, J = 1.0 / LOOP_RATES.inner_hz, TABLE_I.inertia_kgm2
    integral = np.zeros(3)
    clipped = 0
    for _ in range(300):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q_des = np.array([1.0, *rng.normal(0, 0.3, 3)])
        q_des /= np.linalg.norm(q_des)
        w = rng.normal(0, 1.5, 3)
        yaw_rate = float(rng.choice([0.0, rng.normal(0, 0.5)]))
        M = att.moments(q, w, q_des, yaw_rate)
        M_ref, integral = _reference_moments(q, w, q_des, yaw_rate, integral, gains, dt, J)
        clipped += int(np.any(np.abs(integral) >= np.array(gains.i_max)))
        assert np.allclose(M, M_ref, rtol=1e-12, atol=1e-14)
    assert clipped > 10
    # the rate loop's derivative term (off by default), on the measurement
    rc = RateController(TABLE_I, LOOP_RATES, AttitudeGains(k_rate_d=(0.2, 0.1, 0.0)))
    rc.moments([0.1, 0.0, 0.0], [0.0, 0.0, 0.0])
    rc0 = RateController(TABLE_I, LOOP_RATES)
    rc0.moments([0.1, 0.0, 0.0], [0.0, 0.0, 0.0])
    d = rc.moments([0.3, 0.1, 0.0], [0.0, 0.0, 0.0]) - rc0.moments([0.3, 0.1, 0.0], [0, 0, 0])
    assert np.allclose(d, [-TABLE_I.Jx_kgm2 * 0.2 * 0.2 / dt, -TABLE_I.Jy_kgm2 * 0.1 * 0.1 / dt,
                           0.0], rtol=1e-12)


def test_compiled_model_copies_are_independent():
    a, b = build_model(TABLE_I, 500.0), build_model(TABLE_I, 500.0)
    assert a is not b and a.opt.timestep == b.opt.timestep == 0.002
    a.cam_quat[0] = [0.0, 1.0, 0.0, 0.0]
    a.opt.disableflags |= 1
    assert not np.array_equal(a.cam_quat[0], b.cam_quat[0])
    assert b.opt.disableflags != a.opt.disableflags
    assert np.array_equal(build_model(TABLE_I, 1000.0).opt.timestep, 0.001)
    assert R_BODY_CAM_NOMINAL.shape == (3, 3)


def test_scalar_thrust_from_auxiliary_equals_the_numpy_path():
    from pinnvs.nominal import auxiliary_from_thrust, thrust_from_auxiliary

    rng = np.random.default_rng(4)
    u = rng.normal(0.0, 5.0, (500, 4))
    u[:, 2] = np.abs(u[:, 2]) + 0.1
    arr = thrust_from_auxiliary(u[:, 0], u[:, 1], u[:, 2], u[:, 3])   # the NumPy backend
    for i, (ux, uy, uz, psi) in enumerate(u.tolist()):
        out = thrust_from_auxiliary(ux, uy, uz, psi)                   # the float branch
        assert all(type(v) is float for v in out)
        assert np.allclose(out, [a[i] for a in arr], rtol=1e-15, atol=1e-14)
        # and it inverts Eq. 4's auxiliary-input map
        assert np.allclose(auxiliary_from_thrust(*out[:1], *out[1:], psi), (ux, uy, uz),
                           rtol=0, atol=1e-12)


def test_whole_frame_log_check_rejects_what_the_column_check_rejects():
    import pandas as pd
    import pytest

    from pinnvs.logs import LogError, validate_frame
    from pinnvs.sim.runner import fly

    df = fly(duration_s=0.3).data
    validate_frame(df)
    cases = [("x", 3, np.inf, "column 'x' \\[m\\] has a non-finite value .* row 3"),
             ("vz", 5, np.nan, "column 'vz' \\[m/s\\] has a non-finite value .* row 5"),
             ("u2", 2, np.inf, "column 'u2' \\[px\\] has a non-finite value .* row 2")]
    for col, row, val, msg in cases:
        bad = df.copy()
        bad.loc[row, col] = val
        with pytest.raises(LogError, match=msg):
            validate_frame(bad)
    bad = df.copy()                     # NaN pixels while "visible": rejected
    bad.loc[4, "v3"] = np.nan
    bad.loc[4, "visible"] = 1
    with pytest.raises(LogError, match="column 'v3'.* row 4"):
        validate_frame(bad)
    ok = df.copy()                      # NaN pixels and depth while not visible: fine
    ok.loc[4, ["u1", "v1", "depth"]] = np.nan
    ok.loc[4, "visible"] = 0
    validate_frame(ok)
    mixed = df.copy()                   # a text column elsewhere: the column-by-column path
    mixed["note"] = "a"
    validate_frame(mixed)
    mixed.loc[1, "y"] = np.nan
    with pytest.raises(LogError, match="column 'y'.* row 1"):
        validate_frame(mixed)
    assert isinstance(df, pd.DataFrame)


def test_range_sensor_once_per_call_gives_the_every_step_value():
    """step_n evaluates the rangefinder on its last physics step only (or not at all with
    sense=False): measure() reads the same range as with the sensor on every step."""
    import pytest

    a, b = (Plant(agv_trajectory=make_trajectory("circle")) for _ in range(2))
    b._no_sensor = 0                            # b: the sensor on at every physics step
    for p in (a, b):
        p.reset(p_world=(1.0, 0.2, 0.9))        # low: contacts on, the AGV below
    for k in range(40):
        T = TABLE_I.hover_thrust_N * (0.9 + 0.05 * np.sin(0.3 * k))
        a.step_n(T, 0.0, 0.0, 0.0, 2, sense=(k % 5 == 4))
        b.step_n(T, 0.0, 0.0, 0.0, 2)
        if k % 5 == 4:
            ma, mb = a.measure(), b.measure()
            assert np.isfinite(ma.range_m) and ma.range_m == mb.range_m
            assert np.array_equal(ma.p_world, mb.p_world)
        else:
            with pytest.raises(RuntimeError, match="sense=False"):
                a.measure()
