"""Eq. 4: the nominal multirotor and the auxiliary-input mapping."""
import casadi as ca
import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from pinnvs.nominal import (auxiliary_from_thrust, thrust_from_auxiliary, inertia_ratios,
                            nominal_state_derivative, hover_input)
from pinnvs.params import TABLE_I, TABLE_I_PRINTED_JY
from pinnvs.symbolic import rk4

angle = st.floats(-1.4, 1.4)


@settings(max_examples=60)
@given(st.floats(1.0, 40.0), angle, angle, st.floats(-3.1, 3.1))
def test_auxiliary_mapping_round_trip(u_T, phi, theta, psi):
    ux, uy, uz = auxiliary_from_thrust(u_T, phi, theta, psi)
    assert np.hypot(np.hypot(ux, uy), uz) == pytest.approx(u_T, rel=1e-12)
    T2, phi2, theta2 = thrust_from_auxiliary(ux, uy, uz, psi)
    assert T2 == pytest.approx(u_T, rel=1e-12)
    assert phi2 == pytest.approx(phi, abs=1e-9)
    assert theta2 == pytest.approx(theta, abs=1e-9)


def test_auxiliary_mapping_is_thrust_along_body_z():
    from pinnvs.frames import euler_to_rotmat
    phi, theta, psi, T = 0.2, -0.3, 1.1, 17.0
    np.testing.assert_allclose(auxiliary_from_thrust(T, phi, theta, psi),
                               euler_to_rotmat(phi, theta, psi) @ [0, 0, T], rtol=1e-12)


def _random_batch(n=5, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 12)), rng.normal(size=(n, 6)) * [2, 2, 5, 0.1, 0.1, 0.05]


def test_numpy_casadi_torch_agree():
    x, u = _random_batch()
    d = np.full((5, 6), 0.1)
    ref = nominal_state_derivative(x, u, disturbance=d)
    xs, us, ds = ca.SX.sym("x", 12), ca.SX.sym("u", 6), ca.SX.sym("d", 6)
    fun = ca.Function("f", [xs, us, ds], [nominal_state_derivative(xs, us, disturbance=ds)])
    for k in range(5):
        np.testing.assert_allclose(np.array(fun(x[k], u[k], d[k])).ravel(), ref[k], rtol=1e-12)
    xt = torch.tensor(x, requires_grad=True)
    out = nominal_state_derivative(xt, torch.tensor(u), disturbance=torch.tensor(d))
    np.testing.assert_allclose(out.detach().numpy(), ref, rtol=1e-12)
    out.sum().backward()
    assert torch.isfinite(xt.grad).all()


def test_closed_form_cases():
    m, g = TABLE_I.mass_kg, TABLE_I.g_mps2
    x0 = np.zeros(12)
    x0[2] = 4.0
    hover = np.array(hover_input())
    np.testing.assert_allclose(nominal_state_derivative(x0, hover), 0.0, atol=1e-15)
    # constant lateral force: x = a t^2 / 2 (RK4 is exact for polynomials of degree <= 4)
    u = hover + [3.0, 0, 0, 0, 0, 0]
    x = rk4(nominal_state_derivative, x0, u, 2.0, steps=10)
    assert x[0] == pytest.approx(0.5 * 3.0 / m * 4.0, rel=1e-12)
    assert x[6] == pytest.approx(3.0 / m * 2.0, rel=1e-12)
    # free fall
    x = rk4(nominal_state_derivative, x0, np.zeros(6), 1.0, steps=4)
    assert x[2] == pytest.approx(4.0 - 0.5 * g, rel=1e-12)
    # a roll moment: phi_dd = u_phi / J_x
    x = rk4(nominal_state_derivative, x0, hover + [0, 0, 0, 0.01, 0, 0], 0.5, steps=5)
    assert x[3] == pytest.approx(0.5 * 0.01 / TABLE_I.Jx_kgm2 * 0.25, rel=1e-12)


def test_gyroscopic_coupling_matches_eulers_equations():
    # with the printed form, phi_dd - u/J = a1 theta_d psi_d: Euler's equation for omega x J omega
    p = TABLE_I.with_(Jx_kgm2=0.02, Jy_kgm2=0.03, Jz_kgm2=0.04)
    w = np.array([0.3, -0.7, 1.1])
    J = np.diag(p.inertia_kgm2)
    euler_rhs = -np.linalg.solve(J, np.cross(w, J @ w))
    x = np.zeros(12)
    x[9:] = w
    acc = nominal_state_derivative(x, np.zeros(6), p)[9:]
    np.testing.assert_allclose(acc, euler_rhs, rtol=1e-12)


def test_inertia_ratios_bound_and_printed_jy():
    rng = np.random.default_rng(3)
    for _ in range(200):  # any physical body: |a_i| <= 1 (triangle inequality)
        a, b = rng.uniform(0.1, 1, 2)
        c = rng.uniform(abs(a - b), a + b)
        assert max(abs(r) for r in inertia_ratios(TABLE_I.with_(Jx_kgm2=a, Jy_kgm2=b,
                                                                Jz_kgm2=c))) <= 1 + 1e-12
    printed = inertia_ratios(TABLE_I.with_(Jy_kgm2=TABLE_I_PRINTED_JY))
    assert abs(printed[1]) > 1  # a2 = 10: no rigid body has it
    assert inertia_ratios() == (-1.0, 1.0, 0.0)


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match="12 components"):
        nominal_state_derivative(np.zeros(11), np.zeros(6))
    with pytest.raises(ValueError, match="6 components"):
        nominal_state_derivative(np.zeros(12), np.zeros(4))
