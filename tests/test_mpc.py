"""The monotonically weighted NMPC: problem, IPOPT reference, real-time iteration, controller.

Real properties only: derivatives against finite differences and a second implementation,
the real-time iteration's QP against a QP built by hand in CasADi and solved by CasADi's own
QP solver, repeated RTI steps against IPOPT, the box QP against SciPy's bounded least squares,
fallbacks on injected failures, a seeded closed loop in the simulator.
"""
from __future__ import annotations

import math
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import lsq_linear

from pinnvs.augmented import square_marker_corners, state_from_pose
from pinnvs.control.mpc.codegen import StageDerivatives
from pinnvs.control.mpc.controller import (NMPCController, level_camera_pixels)
from pinnvs.control.mpc.ipopt import IpoptSolver
from pinnvs.control.mpc.problem import (MPCProblem, Plan, desired_state, input_bounds,
                                        stage_weights)
from pinnvs.control.mpc.rti import RTISolver, box_qp, condense, forward_sensitivities
from pinnvs.frames import R_BODY_CAM_NOMINAL, euler_to_rotmat
from pinnvs.learn.base import NominalADVSModel

N_TEST = 8
MODEL = NominalADVSModel("paper")


@pytest.fixture(scope="module")
def problem():
    return MPCProblem(MODEL, N=N_TEST)


@pytest.fixture(scope="module")
def rti(problem):
    return RTISolver(problem)


@pytest.fixture(scope="module")
def ipopt(problem):
    return IpoptSolver(problem)


def _state(offset=(0.6, -0.4), h=3.6, v=(0.3, 0.2), euler=(0.02, -0.03, 0.1)):
    pts = square_marker_corners()
    return state_from_pose([offset[0], offset[1], h], [v[0], v[1], 0.0], list(euler),
                           [0.0, 0.0, 0.0], pts)


def _eta_d(problem, eta):
    return desired_state(eta, problem.layout, 3.6)


# --- the problem ----------------------------------------------------------------------------
def test_weights_and_bounds():
    wx, wu = stage_weights(25, 3, "paper")
    assert wx[0] == pytest.approx((1 / 25) ** 3) and wx[-1] == 1.0 and np.all(np.diff(wx) > 0)
    assert np.array_equal(wu, wx)
    wx2, wu2 = stage_weights(25, 3, "state")
    assert np.array_equal(wx2, wx) and np.all(wu2 == 1.0)
    lo, hi = input_bounds()
    # every corner of the box is a force the four rotors make (|u_xyz| <= 4 f_max)
    assert math.sqrt(hi[0] ** 2 + hi[1] ** 2 + hi[2] ** 2) <= 4 * 8.0 + 1e-9
    assert lo[0] == 0.0 and hi[0] > 1.5 * 9.8
    with pytest.raises(ValueError, match="weighting"):
        stage_weights(5, 3, "both")


def test_hover_is_the_origin_of_the_shifted_input(problem):
    """Assumption 3 holds for u_bar = u - u_hover: at rest on the desired image, hover keeps
    the state (and a zero input, as printed, is a free fall)."""
    eta = _state(offset=(0, 0), v=(0, 0), euler=(0, 0, 0))
    nxt = MODEL.step(eta, problem.u_hover, problem.T_s)
    assert np.allclose(nxt, eta, atol=1e-9)
    fall = MODEL.step(eta, np.zeros(6), problem.T_s)
    assert fall[problem.layout.h_dot] == pytest.approx(-9.8 * problem.T_s, rel=1e-6)


def test_stage_derivatives_against_finite_differences(problem):
    """The compiled (and CasADi VM) flow map and Jacobians against the model in NumPy."""
    rng = np.random.default_rng(0)
    eta = np.stack([_state(offset=rng.uniform(-0.5, 0.5, 2)) for _ in range(3)])
    u = problem.u_hover + rng.normal(0, 0.5, (3, 6))
    for backend in ("compiled", "casadi"):
        D = StageDerivatives(MODEL, problem.T_s, backend)
        F, J = D(eta, u)
        assert np.allclose(F, MODEL.step(eta, u, problem.T_s), atol=1e-10)
        eps = 1e-6
        for k in range(3):
            z = np.concatenate([eta[k], u[k]])
            Jfd = np.empty((24, 30))
            for j in range(30):
                zp, zm = z.copy(), z.copy()
                zp[j] += eps
                zm[j] -= eps
                Jfd[:, j] = (MODEL.step(zp[:24], zp[24:], problem.T_s)
                             - MODEL.step(zm[:24], zm[24:], problem.T_s)) / (2 * eps)
            assert np.allclose(J[k], Jfd, atol=1e-5, rtol=1e-6)


def test_condensed_gradient_and_hessian(problem):
    """The condensed QP's gradient is the cost's gradient (finite differences of J(U) along
    the rollout) and its Hessian is G' W G + W_u built from the dense sensitivity matrix."""
    p = problem
    eta0 = _state()
    eta_d = _eta_d(p, eta0)
    rng = np.random.default_rng(1)
    U = p.u_hover + rng.normal(0, 0.3, (N_TEST, 6))
    X = p.rollout(eta0, U)
    D = StageDerivatives(MODEL, p.T_s)
    F, J = D(X[:N_TEST], U)
    A, B = J[:, :, :24], J[:, :, 24:]
    wx, wu = p.weights(N_TEST)
    Wx, Wu = wx[:, None] * p.Q, wu[:, None] * p.R
    H, h, c, P = condense(A, B, F - X[1:], Wx, Wx * (X[1:] - eta_d), Wu, Wu * (U - p.u_hover),
                          impl="numpy")
    Hc, hc, _, _ = condense(A, B, F - X[1:], Wx, Wx * (X[1:] - eta_d), Wu,
                            Wu * (U - p.u_hover), impl="c")     # the compiled recursion
    assert np.allclose(Hc, H, rtol=1e-12, atol=1e-12 * np.abs(H).max())
    assert np.allclose(hc, h, rtol=1e-12, atol=1e-12 * np.abs(h).max())
    assert np.allclose(c, 0, atol=1e-9)             # a rollout has no gaps

    def J_of(Uf):
        Uf = Uf.reshape(N_TEST, 6)
        return p.cost(p.rollout(eta0, Uf), Uf, eta_d)

    eps = 1e-5
    g_fd = np.array([(J_of(U.ravel() + eps * e) - J_of(U.ravel() - eps * e)) / (2 * eps)
                     for e in np.eye(N_TEST * 6)])
    assert np.allclose(2 * h, g_fd, rtol=1e-4, atol=1e-6 * np.abs(g_fd).max())
    G = P[1:].transpose(0, 1, 2).reshape(N_TEST * 24, N_TEST * 6)
    H2 = G.T @ (Wx.ravel()[:, None] * G) + np.diag(Wu.ravel())
    assert np.allclose(H, H2, rtol=1e-10, atol=1e-10 * np.abs(H2).max())


def test_box_qp_against_scipy():
    rng = np.random.default_rng(2)
    for _ in range(5):
        M = rng.normal(size=(30, 30))
        H = M @ M.T + 0.5 * np.eye(30)
        h = rng.normal(size=30) * 5
        lb, ub = -np.ones(30) * 0.3, np.ones(30) * 0.5
        x, _ = box_qp(H, h, lb, ub)
        L = np.linalg.cholesky(H)           # 1/2 x'Hx + h'x = 1/2 |L'x + L^-1 h|^2 + const
        ref = lsq_linear(L.T, -np.linalg.solve(L, h), bounds=(lb, ub), tol=1e-12).x
        assert np.all(x >= lb) and np.all(x <= ub)
        assert np.allclose(x, ref, atol=1e-6)


# --- the solvers -----------------------------------------------------------------------------
def test_rti_first_iterate_is_the_hand_built_gauss_newton_qp(problem, rti):
    """From a plan with gaps (not a rollout), one RTI equals the multiple-shooting
    Gauss-Newton QP written out in CasADi (states and inputs as variables) and solved by
    CasADi's qrqp."""
    p = problem
    eta0 = _state()
    eta_d = _eta_d(p, eta0)
    rng = np.random.default_rng(3)
    U = p.u_hover + rng.normal(0, 0.4, (N_TEST, 6))
    X = p.rollout(eta0, U) + rng.normal(0, 0.5, (N_TEST + 1, 24)) * np.r_[0, np.ones(N_TEST)][:, None]
    X_new, U_new, _ = rti.iterate(X.copy(), U.copy(), eta_d)
    # the same QP by hand
    nx, nu = 24, 6
    Fd = MODEL.casadi_function(p.T_s)
    xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    jac = ca.Function("dFdz", [xs, us], [ca.jacobian(Fd(xs, us), ca.vertcat(xs, us))])
    dX = ca.MX.sym("dX", nx, N_TEST + 1)
    dU = ca.MX.sym("dU", nu, N_TEST)
    wx, wu = p.weights(N_TEST)
    obj, cons = 0, [dX[:, 0]]
    for i in range(N_TEST):
        Ji = np.asarray(jac(X[i], U[i]))
        d = np.asarray(Fd(X[i], U[i])).ravel() - X[i + 1]
        cons.append(dX[:, i + 1] - (Ji[:, :nx] @ dX[:, i] + Ji[:, nx:] @ dU[:, i] + d))
        e = X[i + 1] + dX[:, i + 1] - eta_d
        eu = U[i] + dU[:, i] - p.u_hover
        obj += wx[i] * ca.sumsqr(np.sqrt(p.Q) * e) + wu[i] * ca.sumsqr(np.sqrt(p.R) * eu)
    qp = {"x": ca.vertcat(ca.vec(dX), ca.vec(dU)), "f": obj, "g": ca.vertcat(*cons)}
    S = ca.qpsol("S", "qrqp", qp, {"print_iter": False, "print_header": False,
                                   "error_on_fail": True})
    lbx = np.concatenate([np.full(nx * (N_TEST + 1), -np.inf), (p.u_lo - U).ravel()])
    ubx = np.concatenate([np.full(nx * (N_TEST + 1), np.inf), (p.u_hi - U).ravel()])
    sol = S(lbg=0, ubg=0, lbx=lbx, ubx=ubx)
    w = np.asarray(sol["x"]).ravel()
    dU_ref = w[nx * (N_TEST + 1):].reshape(N_TEST, nu)
    dX_ref = w[:nx * (N_TEST + 1)].reshape(N_TEST + 1, nx)
    assert p.slack(X) == 0.0          # no soft-bound term in this QP
    assert np.allclose(U_new - U, dU_ref, atol=1e-7)
    assert np.allclose(X_new - X, dX_ref, atol=1e-6)


def test_repeated_rti_converges_to_ipopt(problem, rti, ipopt):
    p = problem
    for seed, off in enumerate([(0.6, -0.4), (-0.9, 0.3)]):
        eta0 = _state(offset=off)
        eta_d = _eta_d(p, eta0)
        ref = ipopt.solve(eta0, eta_d)
        assert ref.success
        one = rti.solve(eta0, eta_d, iters=1)
        many = rti.solve(eta0, eta_d, iters=15)
        assert many.J == pytest.approx(ref.J, rel=1e-6)
        assert np.allclose(many.U, ref.U, atol=1e-4 * np.abs(p.u_hi).max())
        assert one.J >= many.J - 1e-9 * ref.J


def test_inputs_in_the_box_and_slack_reported(problem, rti, ipopt):
    """Inputs stay in U from far-off states (bounds active), and a state already outside the
    image gets a positive slack that equals the plan's bound violation."""
    p = problem
    eta0 = _state(offset=(1.9, 1.2), v=(-1.5, 1.5))     # corners near or past the image edge
    eta_d = _eta_d(p, eta0)
    for plan in (rti.solve(eta0, eta_d, iters=3), ipopt.solve(eta0, eta_d)):
        assert plan.success
        assert np.all(plan.U >= p.u_lo - 1e-9) and np.all(plan.U <= p.u_hi + 1e-9)
        assert np.any(np.isclose(plan.U, p.u_lo) | np.isclose(plan.U, p.u_hi))  # saturated
        assert plan.slack_max > 0
        assert plan.slack_max == pytest.approx(float(p.violation(plan.X[1:]).max()))


def test_warm_start_shift(problem, rti):
    p = problem
    eta0 = _state()
    eta_d = _eta_d(p, eta0)
    plan = rti.solve(eta0, eta_d, iters=2)
    s = plan.shifted()
    assert np.array_equal(s.X[:-1], plan.X[1:]) and np.array_equal(s.U[:-1], plan.U[1:])
    assert np.array_equal(s.X[-1], plan.X[-1]) and np.array_equal(s.U[-1], plan.U[-1])
    short, long = plan.shifted(N_TEST - 2), plan.shifted(N_TEST + 3)
    assert short.N == N_TEST - 2 and np.array_equal(short.U, plan.U[1:N_TEST - 1])
    assert long.N == N_TEST + 3 and np.array_equal(long.U[-4:], np.repeat(plan.U[-1:], 4, 0))
    # RTISolver.step starts from the shifted stored plan
    rti.reset()
    first = rti.step(eta0, eta_d)
    eta1 = first.X[1]
    second = rti.step(eta1, eta_d)
    by_hand = rti.solve(eta1, eta_d, warm=first.shifted())
    assert np.array_equal(second.U, by_hand.U) and np.array_equal(second.X, by_hand.X)
    cold = rti.solve(eta1, eta_d)
    assert not np.allclose(second.U, cold.U)          # the warm start mattered
    rti.reset()


# --- the controller ----------------------------------------------------------------------------
def test_level_camera_pixels():
    """The level camera sees a point where a camera at the same place with zero roll and
    pitch (same yaw) sees it."""
    from pinnvs.augmented import pixels_from_pose

    pts = square_marker_corners()
    p = [0.3, -0.2, 3.5]
    tilted, level = (0.12, -0.08, 0.4), (0.0, 0.0, 0.4)
    uv = pixels_from_pose(p, tilted, pts).reshape(4, 2)
    got = level_camera_pixels(uv, euler_to_rotmat(*tilted), 249.6, R_BODY_CAM_NOMINAL)
    want = pixels_from_pose(p, level, pts, f_px=249.6).reshape(4, 2)
    uv2 = pixels_from_pose(p, tilted, pts, f_px=249.6).reshape(4, 2)
    got = level_camera_pixels(uv2, euler_to_rotmat(*tilted), 249.6, R_BODY_CAM_NOMINAL)
    assert np.allclose(got, want, atol=1e-9)
    assert not np.allclose(uv2, want, atol=1.0)


def _NaNModel():
    """A model that returns NaN (a broken learned model): the reliability audit's own."""
    from pinnvs.control.mpc.reliability import NaNModel

    return NaNModel()


def test_fallbacks_on_solver_failure_and_nan_model():
    from pinnvs.sim.runner import fly

    ctrl = NMPCController(N=10)
    real_solve = ctrl.solver.solve
    calls = {"n": 0}

    def flaky(*a, **k):           # every 7th solve raises, every 11th returns NaN inputs
        calls["n"] += 1
        if calls["n"] % 7 == 0:
            raise RuntimeError("injected solver failure")
        plan = real_solve(*a, **k)
        if calls["n"] % 11 == 0:
            plan.U[:] = np.nan
        return plan

    ctrl.solver.solve = flaky
    log = fly(controller=ctrl, duration_s=2.0, seed=1)
    info = log.meta["controller_info"]["nmpc"]["ticks"]
    expected_failures = sum(1 for n in range(1, calls["n"] + 1) if n % 7 == 0 or n % 11 == 0)
    assert info["solver_failures"] == expected_failures > 0
    assert info["shifted_plan"] == expected_failures           # each one bridged by the plan
    assert np.all(np.isfinite(log.col("thrust", "mx", "my", "mz")))
    assert log.meta["status"] == "ok"
    # a model returning NaN: every solve fails, the PID flies, nothing non-finite is sent
    bad = NMPCController(model=_NaNModel(), N=6, derivatives="casadi")
    log2 = fly(controller=bad, duration_s=1.0, seed=1)
    t2 = log2.meta["controller_info"]["nmpc"]["ticks"]
    assert t2["solver"] == 0 and t2["solver_failures"] > 0
    assert t2["pid_fallback"] + t2["pid_no_state"] == len(bad.history)
    assert np.all(np.isfinite(log2.col("thrust", "mx", "my", "mz")))
    assert np.abs(log2.col("z")[-1] - 4.0) < 0.2                 # the PID held the altitude


def test_closed_loop_keeps_the_marker_and_reduces_the_image_error():
    """Started 0.54 m off the AGV, the NMPC brings the marker to the image centre and keeps it
    in view; the image error falls (seeded, nominal model, projected camera). What is left is
    mostly the tilt that follows the circle (the real camera tilts; the model's does not)."""
    from pinnvs.sim.runner import fly

    ctrl = NMPCController()
    log = fly(controller=ctrl, trajectory="circle", duration_s=4.0, seed=3,
              start_offset_m=(0.45, -0.3))
    uv = log.col("u1", "v1", "u2", "v2", "u3", "v3", "u4", "v4").reshape(-1, 4, 2)
    centre_err = np.hypot(*uv.mean(axis=1).T)            # marker centre from the image centre
    assert log.col("visible").all()
    assert centre_err[:5].mean() > 40.0
    assert centre_err[-50:].mean() < 0.3 * centre_err[:5].mean()
    ticks = log.meta["controller_info"]["nmpc"]["ticks"]
    assert ticks["solver"] >= 0.95 * len(ctrl.history) and ticks["solver_failures"] == 0


def test_reliability_over_random_states(rti):
    """Seeded states over the envelope (marker anywhere in the image, 1-8 m, moving, tilted):
    no solve fails, raises, or plans an input that is non-finite or outside U; a model that
    returns NaN is reported as a failure, never as a plan."""
    from pinnvs.control.mpc.flights import random_states, reliability_sweep

    states = random_states(30, seed=5)
    assert np.all(states[:, 0] >= 1.0) and np.all(states[:, 0] <= 8.0)
    c = reliability_sweep(rti, states, steps=3)
    assert c["n_solves"] == 90
    assert c["failed"] == c["raised"] == c["nonfinite"] == c["outside_U"] == 0
    bad = RTISolver(MPCProblem(_NaNModel(), N=4), derivatives="casadi")
    cb = reliability_sweep(bad, states[:5], steps=2)
    assert cb["failed"] == 5 and cb["raised"] == 0 and cb["nonfinite"] == 0


def test_nmpc_through_the_px4_stub():
    """The same controller in OFFBOARD through the in-process PX4 stub (attitude setpoints and
    normalised thrust, as on the wire) tracks the AGV closer than the PID does there."""
    from pinnvs.control.pid import ImagePID
    from pinnvs.px4.companion import fly_offboard
    from pinnvs.px4.inprocess import InProcessFlight

    err = {}
    for name, ctrl in (("nmpc", NMPCController()), ("pid", ImagePID())):
        with InProcessFlight(start_altitude_m=4.0, trajectory="lemniscate", radius_m=1.0,
                             agv_speed_mps=0.5, seed=0) as fc:
            log = fly_offboard(fc, ctrl, duration_s=4.0)
        d = log.data
        err[name] = float(np.hypot(d.x - d.tx, d.y - d.ty).to_numpy()[50:].mean())
        assert np.all(np.isfinite(log.col("thrust")))
    assert err["nmpc"] < 0.5 * err["pid"]
