"""Inner loops, thrust/attitude inversion, loop design (engineer B)."""
import math

import numpy as np

from pinnvs.control.attitude import AttitudeController, RateController
from pinnvs.control.design import loop_report
from pinnvs.control.pid import target_from_marker, thrust_attitude_from_acceleration
from pinnvs.frames import R_BODY_CAM_NOMINAL, euler_to_quat, quat_to_euler, quat_to_rotmat
from pinnvs.nominal import thrust_from_auxiliary
from pinnvs.params import TABLE_I
from pinnvs.sim.plant import Plant


def test_thrust_attitude_inverts_the_translational_dynamics():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.normal(0, 1.5, 3)
        psi = rng.uniform(-3, 3)
        T, q = thrust_attitude_from_acceleration(a, psi, quat_to_rotmat(np.array([1.0, 0, 0, 0])),
                                                 tilt_max_rad=math.radians(80))
        R = quat_to_rotmat(q)
        # with the body already at the desired attitude, u_T R e3 / m - g e3 = a
        T2, _ = thrust_attitude_from_acceleration(a, psi, R, tilt_max_rad=math.radians(80))
        acc = T2 * R[:, 2] / TABLE_I.mass_kg - np.array([0, 0, TABLE_I.g_mps2])
        assert np.allclose(acc, a, atol=1e-9)
        # the heading: the setpoint's Z-Y-X yaw is psi (Eq. 4's Euler angles)
        assert abs(math.remainder(quat_to_euler(q)[2] - psi, 2 * math.pi)) < 1e-9
        # the same roll and pitch as Eq. 4's auxiliary-input mapping (pinnvs.nominal)
        F = TABLE_I.mass_kg * (a + np.array([0, 0, TABLE_I.g_mps2]))
        uT, phi, theta = thrust_from_auxiliary(*F, psi)
        assert np.allclose(quat_to_euler(q)[:2], [phi, theta], atol=1e-9)
        assert np.allclose(q, euler_to_quat(phi, theta, psi), atol=1e-12) or \
            np.allclose(q, -euler_to_quat(phi, theta, psi), atol=1e-12)
        assert abs(T2 - uT) < 1e-9


def test_target_from_marker_closed_form():
    # a level camera 3 m above a 0.5 m marker offset by (0.4, -0.2) m in the world
    f = TABLE_I.camera.f_px
    R_wb = np.eye(3)
    corners_w = np.array([[-0.25, 0.25], [0.25, 0.25], [0.25, -0.25], [-0.25, -0.25]]) \
        + np.array([0.4, -0.2])
    P_w = np.column_stack([corners_w, np.full(4, -3.0)])
    P_c = P_w @ (R_wb @ R_BODY_CAM_NOMINAL)
    uv = f * P_c[:, :2] / P_c[:, 2:3]
    rel = target_from_marker(uv, f, 0.5, R_wb)
    assert np.allclose(rel, [0.4, -0.2, -3.0], atol=1e-9)


def test_attitude_step_in_the_plant():
    p = Plant()
    c = AttitudeController()
    q_des = euler_to_quat(0.15, -0.1, 0.4)
    err = []
    for k in range(375):   # 1.5 s at 250 Hz
        m = p.measure()
        p.step(TABLE_I.hover_thrust_N, c.moments(m.q_wb, m.w_body, q_des), 0.004)
        err.append(np.abs(quat_to_euler(p.measure().q_wb) - quat_to_euler(q_des)).max())
    assert err[-1] < 5e-3
    assert max(err[300:]) < 0.02   # yaw settles in about 1 s (design.py)


def test_rate_controller_integral_removes_a_torque_bias():
    J = np.array(TABLE_I.inertia_kgm2)
    c = RateController()
    w = np.zeros(3)
    bias = np.array([0.02, -0.01, 0.004])   # [N m]
    for _ in range(2500):   # 10 s, body rates only (no gyroscopic term at w ~ 0)
        M = c.moments(w, np.zeros(3))
        w = w + (M + bias) / J * c.dt
    assert np.allclose(w, 0.0, atol=1e-4)


def test_loop_margins():
    rep = loop_report()
    for name, r in rep.items():
        assert r["pm_deg"] > 40, (name, r)
        assert r["wc_rad_s"] > 0
    assert rep["rate roll/pitch"]["wc_rad_s"] > 2.5 * rep["attitude roll/pitch"]["wc_rad_s"]
    assert rep["attitude roll/pitch"]["wc_rad_s"] > 2.5 * rep["position xy"]["wc_rad_s"]
    for name, r in rep.items():
        assert r["gm_dB"] > 6, (name, r)                       # upper gain margin
        assert np.isfinite(r["settling_time_s"]), (name, r)   # was NaN for the rate loops
    # PID around a double integrator is conditionally stable: a lower gain margin exists
    assert -40 < rep["altitude z"]["gm_low_dB"] < -6
    assert rep["rate roll/pitch"]["gm_low_dB"] == -math.inf


def test_thrust_is_clipped_to_what_the_rotors_make():
    """A demand beyond the rotors (a fast-falling low start) is sent as the rotors' maximum, not
    more; a level demand below it is sent unchanged (m (g + a))."""
    import numpy as np

    from pinnvs.control.pid import thrust_attitude_from_acceleration
    from pinnvs.params import TABLE_I

    top = 4.0 * TABLE_I.max_rotor_thrust_N
    thrust, _ = thrust_attitude_from_acceleration((0.0, 0.0, 30.0), 0.0, np.eye(3), TABLE_I)
    assert thrust == top
    thrust, _ = thrust_attitude_from_acceleration((0.0, 0.0, 2.0), 0.0, np.eye(3), TABLE_I)
    assert abs(thrust - TABLE_I.mass_kg * (TABLE_I.g_mps2 + 2.0)) < 1e-12 and thrust < top
