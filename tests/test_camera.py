"""Eqs. 5-7: interaction matrix, second-order terms, the paper's printed Eq. 7."""
import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pinnvs import camera
from pinnvs.camera import (interaction_matrix, second_order_terms, pixel_acceleration,
                           pixel_velocity, simulate_static_point_pixels, derive_symbolic,
                           paper_errata, paper_second_order_terms, compare_with_paper)
from pinnvs.params import CAMERA
from pinnvs.symbolic import Laurent, laurent_from_casadi

F = CAMERA.f_px
coord = st.floats(-150.0, 150.0)
depth_st = st.floats(1.0, 8.0)
twist_st = st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6)


def _point(u, v, Z):
    return np.array([u * Z / F, v * Z / F, Z])


@settings(max_examples=15, deadline=None)
@given(coord, coord, depth_st, twist_st, twist_st)
def test_pixel_velocity_and_acceleration_match_finite_differences(u, v, Z, V, A):
    V, A = np.array(V), np.array(A)
    h = 2e-3
    r = simulate_static_point_pixels(_point(u, v, Z), V, A, [-h, 0.0, h], F)
    vel_fd = (r[2] - r[0]) / (2 * h)
    acc_fd = (r[2] - 2 * r[1] + r[0]) / h ** 2
    np.testing.assert_allclose(r[1], [u, v], atol=1e-9)
    np.testing.assert_allclose(pixel_velocity(u, v, Z, F, V), vel_fd, rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(pixel_acceleration(u, v, Z, F, V, A), acc_fd, rtol=1e-4,
                               atol=2e-2)


def test_printed_matrices_fail_the_same_finite_difference_check():
    u, v, Z = 60.0, -40.0, 3.0
    V = np.array([0.4, -0.3, 0.5, 0.2, -0.3, 0.4])
    A = np.zeros(6)
    h = 2e-3
    r = simulate_static_point_pixels(_point(u, v, Z), V, A, [-h, 0.0, h], F)
    acc_fd = (r[2] - 2 * r[1] + r[0]) / h ** 2
    D, X = paper_second_order_terms(u, v, Z, F)
    printed = np.array([V @ D @ V, V @ X @ V])
    assert np.max(np.abs(printed - acc_fd)) > 1.0       # px/s^2: the printed Eq. 7 is wrong
    np.testing.assert_allclose(pixel_acceleration(u, v, Z, F, V, A), acc_fd, atol=2e-2)


@given(coord, coord, depth_st)
def test_second_order_terms_are_symmetric(u, v, Z):
    D, X = second_order_terms(u, v, Z, F)
    assert D.shape == X.shape == (6, 6)
    np.testing.assert_array_equal(D, D.T)
    np.testing.assert_array_equal(X, X.T)


def test_stacked_shapes_and_order():
    u, v, Z = np.array([10.0, -20.0, 30.0]), np.array([5.0, 6.0, -7.0]), np.array([2.0, 3.0, 4.0])
    L = interaction_matrix(u, v, Z, F)
    assert L.shape == (6, 6)
    for i in range(3):
        np.testing.assert_array_equal(L[2 * i:2 * i + 2], interaction_matrix(u[i], v[i], Z[i], F))
    D, X = second_order_terms(u, v, Z, F)
    assert D.shape == X.shape == (3, 6, 6)
    V, A = np.linspace(-1, 1, 6), np.linspace(0.5, -0.2, 6)
    acc = pixel_acceleration(u, v, Z, F, V, A)
    assert acc.shape == (6,)
    np.testing.assert_allclose(acc[2:4], pixel_acceleration(u[1], v[1], Z[1], F, V, A))
    assert interaction_matrix(1.0, 2.0, 3.0, F).shape == (2, 6)
    assert pixel_acceleration(1.0, 2.0, 3.0, F, V, A).shape == (2,)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="depth"):
        interaction_matrix(0.0, 0.0, -1.0, F)
    with pytest.raises(ValueError, match="6-vector"):
        pixel_acceleration(0.0, 0.0, 1.0, F, np.zeros(5), np.zeros(6))


def test_symbolic_derivation_equals_closed_forms_exactly():
    m = derive_symbolic()
    Lu, Lv = camera.interaction_rows(m.u, m.v, m.depth, m.f)
    for k in range(6):
        assert m.laurent(ca.SX(Lu[k]) - m.L[0, k]).is_zero()
        assert m.laurent(ca.SX(Lv[k]) - m.L[1, k]).is_zero()
    D, X = camera.second_order_entries(m.u, m.v, m.depth, m.f)
    for i in range(6):
        for j in range(6):
            assert m.laurent(ca.SX(D[i][j]) - m.Delta[i, j]).is_zero(), (i, j)
            assert m.laurent(ca.SX(X[i][j]) - m.Xi[i, j]).is_zero(), (i, j)


def test_eq5_is_the_chaumette_hutchinson_form():
    # L_x for normalized coordinates x = u/f, y = v/f (Chaumette & Hutchinson 2006, Eq. 11)
    rng = np.random.default_rng(1)
    for _ in range(5):
        u, v, Z = rng.uniform(-100, 100), rng.uniform(-100, 100), rng.uniform(1, 5)
        x, y = u / F, v / F
        Lx = np.array([[-1 / Z, 0, x / Z, x * y, -(1 + x * x), y],
                       [0, -1 / Z, y / Z, 1 + y * y, -x * y, -x]])
        np.testing.assert_allclose(interaction_matrix(u, v, Z, F), F * Lx, rtol=1e-12)


def test_errata_are_exactly_the_numerically_wrong_entries():
    rng = np.random.default_rng(7)
    wrong = np.zeros((2, 6, 6), dtype=bool)
    for _ in range(3):
        u, v, Z = rng.uniform(-100, 100), rng.uniform(-100, 100), rng.uniform(1, 5)
        Dp, Xp = paper_second_order_terms(u, v, Z, F)
        D, X = second_order_terms(u, v, Z, F)
        wrong |= ~np.isclose(np.stack([Dp, Xp]), np.stack([D, X]), rtol=1e-12, atol=1e-12)
    listed = np.zeros_like(wrong)
    errata = paper_errata()
    for e in errata:
        listed[("Delta", "Xi").index(e["matrix"]), e["row"] - 1, e["col"] - 1] = True
        assert set(e) >= {"matrix", "row", "col", "printed", "derived", "kind"}
        assert e["kind"]
    np.testing.assert_array_equal(listed, wrong)
    assert wrong.any()
    rows = compare_with_paper()
    assert len(rows) == 72 and sum(not r["equal"] for r in rows) == len(errata)


def test_laurent_algebra_and_casadi_expansion():
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    P = laurent_from_casadi((x + y) ** 2 / (2 * y) - x ** 3 / x ** 2, ("x", "y"))
    assert str(P) == "x**2/(2*y) + y/2"
    assert (P - P).is_zero()
    lx = Laurent.variable(("x", "y"), "x")
    assert (lx * lx / lx - lx).is_zero()
    assert P.evaluate(x=2.0, y=4.0) == pytest.approx(2.5)
    with pytest.raises(ValueError, match="cannot expand"):
        laurent_from_casadi(ca.sin(x), ("x", "y"))
    with pytest.raises(ValueError, match="non-monomial"):
        laurent_from_casadi(1 / (x + y), ("x", "y"))
