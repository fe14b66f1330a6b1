"""Tube MPC and Adaptive MPC, the baselines of Table VI (pinnvs.control.mpc.tube / .adaptive)."""
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import casadi as ca
import numpy as np
import pytest

from pinnvs.control.mpc.adaptive import (AdaptiveMPCController, RecursiveLeastSquares,
                                         marker_side_px)
from pinnvs.control.mpc.flights import fly_tracking
from pinnvs.control.mpc.problem import MPCProblem
from pinnvs.control.mpc.tube import (TubeMPCController, ancillary_gain, hover_state,
                                     servo_coordinates, tightened_bounds, tube_bound)
from pinnvs.learn.base import NominalADVSModel


@pytest.fixture(scope="module")
def problem():
    return MPCProblem(NominalADVSModel("paper"))


def test_tube_bound_hand_computed():
    # scalar e+ = 0.5 e + w, |w| <= 1: mRPI = [-2, 2]. M = 2: s = 1 + 0.5, alpha = 0.25,
    # e_bar = 1.5 / 0.75 = 2 (exact for a scalar)
    e, alpha, M = tube_bound(np.array([[0.5]]), np.array([1.0]), M=2)
    assert M == 2 and alpha == pytest.approx(0.25) and e[0] == pytest.approx(2.0)
    # 2 x 2: A = [[0.5, 0.2], [0, 0.4]], w = (1, 0.5), M = 1:
    # s = w; |A| w = (0.6, 0.2) -> alpha = max(0.6, 0.4) = 0.6; e = w / 0.4 = (2.5, 1.25)
    A = np.array([[0.5, 0.2], [0.0, 0.4]])
    e, alpha, _ = tube_bound(A, np.array([1.0, 0.5]), M=1)
    assert alpha == pytest.approx(0.6) and np.allclose(e, [2.5, 1.25])
    # the bound contains a long worst-case sequence of the error (w = +w_bar always)
    x = np.zeros(2)
    for _ in range(200):
        x = A @ x + np.array([1.0, 0.5])
    e_auto, _, _ = tube_bound(A, np.array([1.0, 0.5]))
    assert np.all(np.abs(x) <= e_auto + 1e-9)
    with pytest.raises(ValueError, match="contract"):
        tube_bound(np.array([[1.0]]), np.array([1.0]), M=5)


def test_servo_coordinates_and_tightening(problem):
    C, E = servo_coordinates(problem.layout)
    assert np.allclose(C @ E, np.eye(6))
    K = np.zeros((3, 6))
    K[1, 3] = -2.0                               # u_x from the centroid's y pixel
    e = np.array([0.1, 0.0, 3.0, 4.0, 0.0, 0.0])
    t = tightened_bounds(problem, e, K, max_share=0.9)
    lay = problem.layout
    k_h = list(problem.x_idx).index(lay.h)
    k_x, k_y = list(problem.x_idx).index(lay.r.start), list(problem.x_idx).index(lay.r.start + 1)
    assert t["x_lo"][k_h] == pytest.approx(problem.x_lo[k_h] + 0.1)
    assert t["x_hi"][k_x] == pytest.approx(problem.x_hi[k_x] - 3.0)
    assert t["x_hi"][k_y] == pytest.approx(problem.x_hi[k_y] - 4.0)
    assert t["u_hi"][1] == pytest.approx(problem.u_hi[1] - 8.0) or "input" in t["capped"]
    assert np.allclose(t["u_hi"][[0, 2, 3, 4, 5]], problem.u_hi[[0, 2, 3, 4, 5]])


def test_ancillary_gain_stabilises_linearisation(problem):
    K, Az, Bz = ancillary_gain(problem, 3.64)
    rho = np.max(np.abs(np.linalg.eigvals(Az + Bz @ K)))
    assert rho < 1.0
    assert np.max(np.abs(np.linalg.eigvals(Az))) >= 1.0 - 1e-9   # open loop: integrators
    # the reduction is the linearisation: a centroid shift moves every point the same way
    C, E = servo_coordinates(problem.layout)
    eta0 = hover_state(problem, 3.64)
    dz = np.array([0.01, 0.02, 0.5, -0.3, 1.0, 2.0])
    u = problem.u_hover.copy()
    u[:3] += np.array([0.05, 0.02, -0.03])
    lin = Az @ dz + Bz @ (u - problem.u_hover)[:3]
    nl = C @ (np.asarray(problem.F(eta0 + E @ dz, u)).ravel() - np.asarray(
        problem.F(eta0, problem.u_hover)).ravel())
    assert np.allclose(nl, lin, rtol=2e-2, atol=2e-3)


def test_rls_recovers_mass_and_focal_closed_form():
    rng = np.random.default_rng(3)
    m_true, f_true, g, L = 1.62, 271.0, 9.81, 0.5
    rls_m = RecursiveLeastSquares([1 / 1.5], 1.0, lam=0.995)
    rls_f = RecursiveLeastSquares([250.0], 1e4, lam=0.995)
    phis, ys = [], []
    for _ in range(600):
        T = rng.uniform(10, 22)                 # thrust [N]
        a = T / m_true - g + rng.normal(0, 0.05)
        rls_m.update([T], a + g)
        phis.append(T), ys.append(a + g)
        h = rng.uniform(2, 6)
        rls_f.update([L / h], f_true * L / h + rng.normal(0, 0.2))
    # with lam = 1 RLS is least squares: compare with the closed form on the same data
    ols = RecursiveLeastSquares([0.0], 1e8, lam=1.0)
    for p_, y_ in zip(phis, ys):
        ols.update([p_], y_)
    closed = np.dot(phis, ys) / np.dot(phis, phis)
    assert ols.theta[0] == pytest.approx(closed, rel=1e-6)
    assert 1 / rls_m.theta[0] == pytest.approx(m_true, rel=0.01)
    assert rls_f.theta[0] == pytest.approx(f_true, rel=0.01)
    # forgetting tracks a change
    for _ in range(2000):
        T = rng.uniform(10, 22)
        rls_m.update([T], T / 1.8)
    assert 1 / rls_m.theta[0] == pytest.approx(1.8, rel=1e-3)
    with pytest.raises(ValueError, match="forgetting"):
        RecursiveLeastSquares([1.0], lam=0.0)


def test_marker_side_px_of_the_model_image(problem):
    eta = hover_state(problem, 3.64)
    lay = problem.layout
    assert marker_side_px(eta[lay.r]) == pytest.approx(problem.model.f_px * 0.5 / 3.64)


def _in_U(ctrl, lo, hi):
    u = ctrl.history_arrays()["u0"]
    u = u[np.all(np.isfinite(u), axis=1)]
    assert len(u) > 50
    assert np.all(u >= lo - 1e-9) and np.all(u <= hi + 1e-9)


def test_tube_mpc_tracks_and_keeps_inputs_in_U(problem):
    w_bar = np.array([1.6e-05, 1.1e-04, 2.8e-02, 2.0e-02, 0.86, 1.03])   # as measured
    ctrl = TubeMPCController(w_bar=w_bar, q_scale=30.0)
    lo, hi = ctrl.u_lo_full, ctrl.u_hi_full
    assert np.all(ctrl.problem.u_hi <= hi) and np.all(ctrl.problem.u_lo >= lo)
    log, m = fly_tracking(ctrl, "lemniscate", 1.0, 0.5, 4.0)
    assert m["status"] == "ok" and m["visible"] > 0.95
    assert m["err_mean_m"] < 0.3
    assert ctrl.counters["solver"] > 150
    _in_U(ctrl, lo, hi)


def test_tube_residual_bound_is_measured(problem):
    from pinnvs.control.mpc.tube import measured_residual_bound

    r = measured_residual_bound(problem, duration_s=3.0)
    assert r["w"].shape[1] == 6 and np.all(np.isfinite(r["w_bar"]))
    assert np.all(r["w_bar"] > 0)
    # the nominal model predicts the height well, the pixel rates worst (a moving target)
    assert r["w_bar"][0] < 0.01 and r["w_bar"][4] > r["w_bar"][2]


def test_adaptive_mpc_estimates_thrust_scale_and_tracks():
    ctrl = AdaptiveMPCController()
    log, m = fly_tracking(ctrl, "lemniscate", 1.0, 0.5, 4.0, effects=("thrust_scale:scale=0.9",))
    assert m["status"] == "ok" and m["visible"] > 0.95 and m["err_mean_m"] < 0.3
    # the effective mass m / scale = 1.5 / 0.9 (the nominal vehicle is 1.5 kg)
    assert ctrl.params0.mass_kg == pytest.approx(1.5)
    assert ctrl.mass_hat_kg == pytest.approx(1.5 / 0.9, rel=0.03)
    assert ctrl.counters["rebuilds"] >= 1
    assert ctrl.problem.params.mass_kg == pytest.approx(ctrl.mass_hat_kg, rel=0.03)
    lo, hi = ctrl.problem.u_lo, ctrl.problem.u_hi
    u = ctrl.history_arrays()["u0"]
    u = u[np.all(np.isfinite(u), axis=1)]
    assert len(u) > 50
    # every input inside the box of the model that planned it (the box grows with the mass)
    from pinnvs.control.mpc.problem import input_bounds
    lo0, hi0 = input_bounds(ctrl.params0)
    assert np.all(u[:, 0] >= 0) and np.all(u <= np.maximum(hi, hi0) + 1e-9)
    assert np.all(u >= np.minimum(lo, lo0) - 1e-9)


@pytest.mark.parametrize("kind", ["paper", "full"])
def test_adapted_model_is_the_nominal_model_at_its_estimates(kind):
    """The family-built model at an estimated mass and focal length gives the nominal
    model's own flow map and Jacobians (its CasADi graph with those constants)."""
    from dataclasses import replace

    from pinnvs.augmented import square_marker_corners, state_from_pose
    from pinnvs.control.mpc.adaptive import AdaptedNominalModel, NominalFamily
    from pinnvs.control.mpc.problem import hover_input
    from pinnvs.params import TABLE_I

    T = 0.02
    fam = NominalFamily.of(kind, TABLE_I, T)
    m, f = 1.73, 231.0
    adapted = AdaptedNominalModel(fam, m, f)
    plain = NominalADVSModel(kind, params=replace(TABLE_I, mass_kg=m), f_px=f)
    rng = np.random.default_rng(4)
    eta = np.stack([state_from_pose([*rng.uniform(-0.5, 0.5, 2), rng.uniform(2, 5)],
                                    [*rng.uniform(-0.4, 0.4, 2), 0.1],
                                    list(rng.uniform(-0.1, 0.1, 3)), [0.05, -0.02, 0.1],
                                    square_marker_corners(), f_px=f) for _ in range(5)])
    u = hover_input(replace(TABLE_I, mass_kg=m)) + rng.normal(0, 0.3, (5, 6))
    F, A, B = adapted.step_and_linearize(eta, u, T)
    assert np.allclose(F, plain.step(eta, u, T), rtol=1e-12, atol=1e-9)
    A0, B0 = plain.linearize(eta, u, T)
    assert np.allclose(A, A0, rtol=1e-10, atol=1e-9) and np.allclose(B, B0, rtol=1e-10, atol=1e-12)
    Fc = np.stack([np.asarray(adapted.casadi_function(T)(e, uu)).ravel() for e, uu in zip(eta, u)])
    assert np.allclose(Fc, F, rtol=1e-12, atol=1e-9)
    # a mass that changes the flow map: the estimate is used, not the family's vehicle
    assert not np.allclose(AdaptedNominalModel(fam, 1.5, f).step_and_linearize(eta, u, T)[0], F)


def test_a_rebuild_to_a_new_estimate_traces_and_compiles_nothing(monkeypatch):
    """What does not change between rebuilds (the parametrised graph and its compiled
    derivatives) is made once: a rebuild to new estimates calls neither the C compiler nor the
    Python flow map on symbols, and the new problem's model has the new parameters."""
    import pinnvs.augmented as augmented
    import pinnvs.learn.base as base
    from pinnvs.control.mpc import codegen

    ctrl = AdaptiveMPCController()
    assert ctrl.solver.derivs.backend == "model"          # the family's compiled derivatives
    built, traced = [], []
    real_build, real_flow = codegen._build, augmented.flow_map

    def tracing(*a, **k):
        if any(isinstance(x, (ca.SX, ca.MX)) for x in a[1:3]):    # on symbols: a new graph
            traced.append(1)
        return real_flow(*a, **k)

    monkeypatch.setattr(codegen, "_build",
                        lambda *a, **k: built.append(a[2]) or real_build(*a, **k))
    monkeypatch.setattr(augmented, "flow_map", tracing)
    monkeypatch.setattr(base, "flow_map", tracing)         # the nominal model's step
    f0 = ctrl.model.f_px
    for i, m in enumerate((1.62, 1.71, 1.84)):
        ctrl._rebuild(m, f0 * (1 + 0.05 * (i + 1)))
        assert ctrl.problem.params.mass_kg == pytest.approx(m, rel=ctrl.tol)
        assert ctrl.model.f_px == pytest.approx(f0 * (1 + 0.05 * (i + 1)), rel=ctrl.tol)
    assert built == [] and traced == [] and ctrl.counters["rebuilds"] == 3
    assert AdaptiveMPCController()._family is ctrl._family     # one family per process
