"""Effects measured from flown logs (issue 4): fly an effect in the MuJoCo closed loop
(:func:`pinnvs.sim.runner.fly`), measure the unmodelled force or torque from the log, and
regress it on the regressor of the effect's *docstring* formula, by plain least squares
written here (independent of :mod:`pinnvs.diagnose`'s fitting code). A wrong formula in the
injection, a wrong frame or a wrong sign shows as a wrong recovered parameter.

Measured per log interval ``[t_k, t_k+1)``: the mean acceleration ``(v_k+1 - v_k) / dt`` and
angular acceleration ``(w_k+1 - w_k) / dt``; the logged command is held (thrust) or averaged
(moments) over the same interval; states that enter a regressor are interval means.
"""
import numpy as np
import pytest

from pinnvs.experiments.excite import excitation_flight
from pinnvs.effects.catalog import (GroundEffect, LinearDrag, MotorLag, QuadraticDrag,
                                    ThrustScale, TorqueBias, VerticalForce, Wind)
from pinnvs.frames import quat_to_rotmat
from pinnvs.params import TABLE_I
from pinnvs.sim.runner import fly

M, G, J = TABLE_I.mass_kg, TABLE_I.g_mps2, np.asarray(TABLE_I.inertia_kgm2, float)
E3 = np.array([0.0, 0.0, 1.0])


def _intervals(log, skip_s=1.0):
    """Interval quantities of a log (the first ``skip_s`` left out: the start transient)."""
    t, v, w = log.t, log.v_world, log.w_body
    R = np.stack([quat_to_rotmat(q) for q in log.q_wb])
    dt = np.diff(t)
    keep = t[:-1] >= t[0] + skip_s
    Rm = 0.5 * (R[:-1] + R[1:])
    out = {"dt": dt, "a_world": np.diff(v, axis=0) / dt[:, None],
           "alpha_body": np.diff(w, axis=0) / dt[:, None], "v": 0.5 * (v[:-1] + v[1:]),
           "w": 0.5 * (w[:-1] + w[1:]), "R": Rm, "T": log.thrust_N[:-1],
           "M": log.moments_body[:-1], "h": 0.5 * (log.p_world[:-1, 2] + log.p_world[1:, 2])}
    return {k: x[keep] for k, x in out.items()}


def _force_residual_world(s, T=None):
    """Unmodelled force [N], world: ``m a - (R e3 T - m g e3)``."""
    T = s["T"] if T is None else T
    return M * s["a_world"] - (s["R"][:, :, 2] * T[:, None] - M * G * E3)


def _torque_residual_body(s):
    """Unmodelled torque [N m], body: ``J alpha + w x J w - M``."""
    w = s["w"]
    return J * s["alpha_body"] + np.cross(w, J * w) - s["M"]


def _lstsq(columns, y):
    """Least squares of ``y`` (N, 3) on regressors (each (N, 3)), one coefficient each."""
    A = np.column_stack([c.reshape(-1) for c in columns])
    return np.linalg.lstsq(A, y.reshape(-1), rcond=None)[0]


def _body_proj(s, diag, x_world):
    """``R diag R^T x`` (world) for each interval."""
    R = s["R"]
    xb = np.einsum("nji,nj->ni", R, np.broadcast_to(x_world, (len(R), 3)))
    return np.einsum("nij,nj->ni", R, xb * np.asarray(diag, float))


def _sweep(effect, seed=0, duration_s=8.0):
    return _intervals(fly(duration_s=duration_s, effects=[effect], seed=seed,
                          **excitation_flight("drag", duration_s, seed)))


def test_linear_drag_k_xy_recovered_from_the_log():
    # docstring: F_world = -R diag(k_xy, k_xy, k_z) R^T v_world
    s = _sweep(LinearDrag(k_xy=0.35, k_z=0.2))
    F = _force_residual_world(s)
    k_xy, k_z = _lstsq([-_body_proj(s, (1, 1, 0), s["v"]), -_body_proj(s, (0, 0, 1), s["v"])], F)
    assert k_xy == pytest.approx(0.35, rel=0.05)
    assert abs(k_z) < 2.0      # a level flight hardly excites k_z: only bounded, not measured


def test_quadratic_drag_c_recovered_from_the_log():
    # docstring: F_world = -c |v| v
    s = _sweep(QuadraticDrag(c=0.4))
    F = _force_residual_world(s)
    (c,) = _lstsq([-np.linalg.norm(s["v"], axis=1)[:, None] * s["v"]], F)
    assert c == pytest.approx(0.4, rel=0.05)


def test_wind_speed_and_drag_recovered_from_the_log():
    # docstring: F_world = -R D R^T (v - w), D = diag(k_xy, k_xy, k_z)
    s = _sweep(Wind(vx=2.0, vy=-1.0, k_xy=0.3, k_z=0.1), seed=1)
    F = _force_residual_world(s)
    k_xy, k_z, Fx, Fy = _lstsq([-_body_proj(s, (1, 1, 0), s["v"]), -_body_proj(s, (0, 0, 1), s["v"]),
                                _body_proj(s, (1, 1, 0), [1.0, 0, 0]),
                                _body_proj(s, (1, 1, 0), [0, 1.0, 0])], F)
    assert k_xy == pytest.approx(0.3, rel=0.05)
    assert Fx / k_xy == pytest.approx(2.0, rel=0.05) and Fy / k_xy == pytest.approx(-1.0, rel=0.05)


def _steps(effect, seed=0, duration_s=8.0, kind="motor_lag"):
    return _intervals(fly(duration_s=duration_s, effects=[effect], seed=seed,
                          **excitation_flight(kind, duration_s, seed)))


def test_thrust_scale_and_vertical_force_recovered_from_the_log():
    # docstrings: f_i = scale f_i,cmd (so F = (scale - 1) R e3 T); F_world = (0, 0, force_z_N)
    s = _steps(ThrustScale(scale=0.9))
    F = _force_residual_world(s)
    delta, fz = _lstsq([s["R"][:, :, 2] * s["T"][:, None], np.broadcast_to(E3, F.shape)], F)
    assert 1 + delta == pytest.approx(0.9, abs=0.005) and abs(fz) < 0.1
    s = _steps(VerticalForce(force_z_N=-1.2), seed=1)
    F = _force_residual_world(s)
    delta, fz = _lstsq([s["R"][:, :, 2] * s["T"][:, None], np.broadcast_to(E3, F.shape)], F)
    assert fz == pytest.approx(-1.2, rel=0.05) and abs(delta) < 0.005


def test_torque_bias_com_recovered_from_the_log():
    # docstring: tau_body = (-com_y T, com_x T, 0), T the produced collective thrust
    s = _intervals(fly(duration_s=6.0, effects=[TorqueBias(com_x_m=0.008, com_y_m=-0.005)]))
    tau = _torque_residual_body(s)
    z, T = np.zeros(len(s["T"])), s["T"]
    cx, cy = _lstsq([np.column_stack([z, T, z]), np.column_stack([-T, z, z])], tau)
    assert cx == pytest.approx(0.008, rel=0.05) and cy == pytest.approx(-0.005, rel=0.05)


def _first_order_interval_mean(T_cmd, dt, tau, T0):
    """Mean over each interval of ``tau dT/dt = T_cmd - T`` for a held command (closed form)."""
    out, T = np.empty_like(T_cmd), T0
    for k, (c, h) in enumerate(zip(T_cmd, dt)):
        e = np.exp(-h / tau)
        out[k] = c + (T - c) * tau / h * (1 - e)
        T = c + (T - c) * e
    return out


def test_motor_lag_tau_recovered_from_the_log():
    # docstring: tau df_i/dt = f_i,cmd - f_i: the collective thrust lags alike
    log = fly(duration_s=8.0, effects=[MotorLag(tau_s=0.06)],
              **excitation_flight("motor_lag", 8.0, 0))
    s = _intervals(log, skip_s=0.0)
    T_meas = np.einsum("ni,ni->n", s["R"][:, :, 2], M * (s["a_world"] + G * E3))
    taus = np.linspace(0.01, 0.15, 281)
    keep = np.arange(len(T_meas)) >= 50
    cost = [np.sum((T_meas - _first_order_interval_mean(s["T"], s["dt"], tau, s["T"][0]))[keep]
                   ** 2) for tau in taus]
    tau = taus[int(np.argmin(cost))]
    assert tau == pytest.approx(0.06, rel=0.05)
    # and the thrust steps did excite it: no lag fits far worse
    assert min(cost) < 0.2 * np.sum((T_meas - s["T"])[keep] ** 2)


def test_ground_effect_rotor_radius_recovered_on_a_low_hover():
    # docstring: F_world = R e3 T (1 / (1 - (rho / 4 h)^2) - 1), h the height above the ground
    log = fly(duration_s=8.0, effects=[GroundEffect(rotor_radius_m=0.13)],
              **excitation_flight("ground_effect", 8.0, 0))
    s = _intervals(log)
    assert np.mean(s["h"] < 0.5) > 0.3
    F_b = np.einsum("ni,ni->n", s["R"][:, :, 2], _force_residual_world(s))
    rhos = np.linspace(0.05, 0.25, 401)
    cost = [np.sum((F_b - s["T"] * (1 / (1 - (r / (4 * np.maximum(s["h"], r / 2))) ** 2) - 1))
                   ** 2) for r in rhos]
    assert rhos[int(np.argmin(cost))] == pytest.approx(0.13, rel=0.05)
