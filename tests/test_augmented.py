"""Eqs. 8-15: the augmented dynamics, restricted (Eq. 10) and full, and the flow map."""
import casadi as ca
import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from pinnvs.augmented import (StateLayout, advs_derivative, advs_derivative_full,
                              advs_derivative_paper, flow_map, pixels_from_pose, r_cam_uav,
                              state_from_pose)
from pinnvs.nominal import auxiliary_from_thrust, nominal_state_derivative
from pinnvs.params import CAMERA, TABLE_I
from pinnvs.symbolic import NUMPY, rk4

F = CAMERA.f_px
M, G = TABLE_I.mass_kg, TABLE_I.g_mps2
MARKER = np.array([[-0.25, -0.25, 0], [0.25, -0.25, 0], [0.25, 0.25, 0], [-0.25, 0.25, 0]])


def _state(p=(0.3, -0.2, 4.0), v=(0.4, -0.3, 0.2), eul=(0.08, -0.12, 0.5),
           rates=(0.2, -0.3, 0.1)):
    return state_from_pose(np.array(p), np.array(v), np.array(eul), np.array(rates), MARKER)


def _input(phi=0.1, theta=-0.15, psi=0.5, T=M * G * 1.05):
    ux, uy, uz = auxiliary_from_thrust(T, phi, theta, psi)
    return np.array([uz, ux, uy, 0.002, -0.003, 0.001])


def test_layout():
    lay = StateLayout(4)
    assert lay.size == 24 == len(lay.names) == len(lay.units)
    assert lay.names[lay.r][:2] == ("u1", "v1") and lay.names[lay.r_dot][-1] == "v4_dot"
    assert lay.names[lay.euler] == ("phi", "theta", "psi")
    idx = np.concatenate([[0, 1], np.arange(24)[lay.r], np.arange(24)[lay.r_dot],
                          np.arange(24)[lay.euler], np.arange(24)[lay.euler_rates]])
    np.testing.assert_array_equal(idx, np.arange(24))
    with pytest.raises(ValueError, match="4n \\+ 8"):
        advs_derivative_paper(np.zeros(23), np.zeros(6))


def test_r_cam_uav_matches_projection():
    # level, yawed, moving horizontally: r_dot_i = -(f/h) R_cam^UAV(psi) v_xy for every point
    psi = 0.7
    eta = _state(v=(0.5, -0.2, 0.0), eul=(0.0, 0.0, psi), rates=(0.0, 0.0, 0.0))
    R2 = np.array(r_cam_uav(NUMPY, psi))
    expect = -(F / 4.0) * R2 @ [0.5, -0.2]
    np.testing.assert_allclose(eta[StateLayout(4).r_dot].reshape(4, 2), np.tile(expect, (4, 1)),
                               rtol=1e-12)
    np.testing.assert_allclose(np.array(r_cam_uav(NUMPY, 0.0)), [[0, -1], [-1, 0]], atol=0)


def test_restricted_equals_full_when_twist_satisfies_eq10():
    # Eq. 10: camera level and not rotating (omega = 0, no angular acceleration), nu_z = 0
    eta = _state(v=(0.4, -0.3, 0.0), eul=(0.0, 0.0, 0.3), rates=(0.0, 0.0, 0.0))
    u = np.array([M * G, 1.2, -0.7, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(advs_derivative_full(eta, u), advs_derivative_paper(eta, u),
                               rtol=1e-10, atol=1e-9)
    # ... and they differ once the vehicle rotates
    u_rot = u + [0, 0, 0, 0.01, 0, 0]
    diff = advs_derivative_full(eta, u_rot) - advs_derivative_paper(eta, u_rot)
    assert np.abs(diff[StateLayout(4).r_dot]).max() > 1.0


def test_full_model_reproduces_the_projected_image():
    # integrate Eq. 4 for the pose and project the marker; the full ADVS model must agree
    x = np.zeros(12)
    x[:3], x[3:6], x[6:9], x[9:] = [0.3, -0.2, 4.0], [0.08, -0.12, 0.5], [0.4, -0.3, 0.2], \
        [0.2, -0.3, 0.1]
    eta = state_from_pose(x[:3], x[6:9], x[3:6], x[9:], MARKER)
    u = _input()
    u4 = u[[1, 2, 0, 3, 4, 5]]
    for _ in range(25):  # 0.5 s
        x = rk4(nominal_state_derivative, x, u4, 0.02, steps=4)
        eta = flow_map(0.02, eta, u, model="full", steps=4)
    r_true = pixels_from_pose(x[:3], x[3:6], MARKER)
    lay = StateLayout(4)
    np.testing.assert_allclose(eta[lay.r], r_true, atol=1e-6)
    assert eta[0] == pytest.approx(x[2], abs=1e-9)
    eta_paper = _state(p=(0.3, -0.2, 4.0), v=(0.4, -0.3, 0.2), eul=(0.08, -0.12, 0.5),
                       rates=(0.2, -0.3, 0.1))
    for _ in range(25):
        eta_paper = flow_map(0.02, eta_paper, u, model="paper")
    assert np.abs(eta_paper[lay.r] - r_true).max() > 2.0  # px: Eq. 10 leaves this out


@pytest.mark.parametrize("model", ["paper", "full"])
def test_flow_map_against_fine_reference(model):
    eta, u = _state(), _input()
    sol = solve_ivp(lambda t, y: advs_derivative(y, u, model=model), (0, 0.02), eta,
                    method="DOP853", rtol=1e-12, atol=1e-10)
    ref = sol.y[:, -1]
    errs = [np.abs(flow_map(0.02, eta, u, model=model, steps=s) - ref).max() for s in (1, 2, 4)]
    scale = np.abs(ref - eta).max()
    assert errs[2] < 1e-6 * scale
    if errs[0] > 1e-9 * scale:  # 4th order: halving the step divides the error by ~16
        assert 8 < errs[0] / errs[1] < 32


@pytest.mark.parametrize("model", ["paper", "full"])
def test_numpy_casadi_torch_agree(model):
    eta, u = _state(), _input()
    ref = advs_derivative(eta, u, model=model)
    xs, us = ca.SX.sym("x", 24), ca.SX.sym("u", 6)
    fun = ca.Function("f", [xs, us], [flow_map(0.02, xs, us, model=model)])
    np.testing.assert_allclose(np.array(fun(eta, u)).ravel(), flow_map(0.02, eta, u, model=model),
                               rtol=1e-10, atol=1e-9)
    eta_b = np.stack([eta, _state(v=(0.1, 0.1, -0.1))])
    u_b = np.stack([u, _input(phi=-0.05)])
    tt = advs_derivative(torch.tensor(eta_b, requires_grad=True), torch.tensor(u_b), model=model)
    np.testing.assert_allclose(tt.detach().numpy()[0], ref, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(tt.detach().numpy(), advs_derivative(eta_b, u_b, model=model),
                               rtol=1e-12, atol=1e-9)
