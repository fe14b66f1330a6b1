"""The real-time path's fast parts: the QP part of an RTI in one C call, move blocking, and the
learned models' derivative kernels (weights as data, compiled once).

Each is checked against an implementation that does not share its code: the C step against
the NumPy step, move blocking against a blocked multiple-shooting QP written out in CasADi and
solved by CasADi's qrqp, the kernels against CasADi's automatic derivatives of the model's own
graph and against the model's NumPy ``step``.
"""
from __future__ import annotations

import ctypes
import os
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import casadi as ca
import numpy as np
import pytest

from pinnvs.augmented import square_marker_corners, state_from_pose
from pinnvs.control.mpc import codegen
from pinnvs.control.mpc.codegen import StageDerivatives, check_kernel, model_kernel
from pinnvs.control.mpc.problem import MPCProblem, desired_state, hover_input
from pinnvs.control.mpc.rti import RTISolver, blas_pointers, block_map
from pinnvs.learn.base import NominalADVSModel
from pinnvs.learn.flow import DataDrivenNet, PINN, PINNConfig
from pinnvs.learn.gp import GPConfig, GPModel
from pinnvs.learn.knode import KNODE, KNODEConfig
from pinnvs.learn.synthetic import physics_set, transition_set

MODEL = NominalADVSModel("paper")
T_S = 0.02

needs_c = pytest.mark.skipif(codegen._kernel_lib() is None or blas_pointers() is None,
                             reason="no C compiler or no SciPy BLAS pointers")


def _state(offset=(0.6, -0.4), h=3.6, v=(0.3, 0.2), euler=(0.02, -0.03, 0.1)):
    return state_from_pose([offset[0], offset[1], h], [v[0], v[1], 0.0], list(euler),
                           [0.0, 0.0, 0.0], square_marker_corners())


@pytest.fixture(scope="module")
def data():
    return transition_set(12, 10, seed=2), physics_set(200, seed=1, T_max_s=0.02)


@pytest.fixture(scope="module")
def learned(data):
    D, P = data
    return {
        "PINN": PINN(PINNConfig(hidden=(16, 16), max_iter=4, chunk=4)).fit(D, physics=P,
                                                                          progress=False),
        "data-driven": DataDrivenNet(PINNConfig(hidden=(16, 16, 8), max_iter=4, chunk=4)).fit(
            D, progress=False),
        "KNODE": KNODE(KNODEConfig(hidden=(16, 16), max_iter=4, chunk=4)).fit(D, progress=False),
        "GP": GPModel(GPConfig(n_inducing=40, train_iter=3)).fit(D),
    }


def _plan_with_gaps(p, N, seed):
    """A warm plan that is not a rollout (multiple shooting: gaps), inputs near hover."""
    rng = np.random.default_rng(seed)
    eta0 = _state()
    U = p.u_hover + rng.normal(0, 0.4, (N, 6))
    X = p.rollout(eta0, U)
    X[1:] += rng.normal(0, 0.3, X[1:].shape)
    return X, U, desired_state(eta0, p.layout, 3.6)


# --- the QP part in one C call --------------------------------------------------------------
@needs_c
@pytest.mark.parametrize("far", [False, True])
def test_c_step_equals_the_numpy_step(far):
    """The C kernel's iterate (sensitivities, soft box, condensing, box QP, update) equals the
    NumPy one; its cost and slack equal the problem's own functions. ``far``: the image near
    its edge and fast (soft box and input bounds active)."""
    p = MPCProblem(MODEL, N=10)
    rc, rn = RTISolver(p, qp="c"), RTISolver(p, qp="numpy")
    assert rc.qp == "c" and rn.qp == "numpy"
    eta0 = _state(offset=(1.9, 1.2), v=(-1.5, 1.5)) if far else _state()
    eta_d = desired_state(eta0, p.layout, 3.6)
    pc, pn = rc.solve(eta0, eta_d, iters=3), rn.solve(eta0, eta_d, iters=3)
    assert pc.success and pn.success
    assert np.allclose(pc.U, pn.U, atol=1e-9, rtol=1e-9)
    assert np.allclose(pc.X, pn.X, atol=1e-8, rtol=1e-10)
    assert pc.J == pytest.approx(p.cost(pc.X, pc.U, eta_d), rel=1e-12)
    assert pc.J == pytest.approx(pn.J, rel=1e-10)
    assert pc.slack_max == pytest.approx(p.slack(pc.X), rel=1e-12, abs=1e-12)
    if far:
        assert pc.slack_max > 0 and pc.info["qp_factorisations"] >= 1
        assert np.any(np.isclose(pc.U, p.u_lo) | np.isclose(pc.U, p.u_hi))
    # the step's time is accounted for: the model's part and the C kernel's phases
    assert pc.info["derivs_s"] >= 0 and len(pc.info["c_phases_s"]) == 4


@needs_c
def test_c_step_reports_a_non_finite_model():
    class NaNModel(NominalADVSModel):
        def step(self, eta, u, T):
            return super().step(eta, u, T) * float("nan")

    p = MPCProblem(NaNModel("paper"), N=4)
    plan = RTISolver(p, derivatives="casadi", qp="c").solve(_state(), np.zeros(24))
    assert not plan.success and np.isnan(plan.J)


# --- move blocking ------------------------------------------------------------------------
def test_block_map():
    assert block_map(10, None) is None and block_map(10, 10) is None and block_map(4, 9) is None
    b = block_map(10, 3)
    assert b.tolist() == [0, 0, 0, 0, 1, 1, 1, 2, 2, 2]
    assert block_map(6, [1, 2, 3]).tolist() == [0, 1, 1, 2, 2, 2]
    with pytest.raises(ValueError, match="sum to the horizon"):
        block_map(6, [1, 2, 2])
    with pytest.raises(ValueError, match=">= 1 block"):
        block_map(6, 0)
    with pytest.raises(ValueError, match="sum to the horizon"):
        RTISolver(MPCProblem(MODEL, N=6), blocks=[3, 4])


@pytest.mark.parametrize("qp", ["c", "numpy"])
def test_move_blocking_is_the_blocked_gauss_newton_qp(qp):
    """One blocked RTI from a plan with gaps equals the multiple-shooting Gauss-Newton QP with
    the inputs held over blocks (``du_i = dv_blk(i)``), written out in CasADi and solved by
    qrqp; the inputs of each block come out equal."""
    if qp == "c" and blas_pointers() is None:
        pytest.skip("no SciPy BLAS pointers")
    N, nx, nu = 7, 24, 6
    p = MPCProblem(MODEL, N=N)
    blocks = [1, 2, 4]
    blk = block_map(N, blocks)
    rti = RTISolver(p, qp=qp, blocks=blocks)
    X, U, eta_d = _plan_with_gaps(p, N, seed=4)
    U = U[np.searchsorted(blk, blk)]             # a blocked warm start
    X_new, U_new, _ = rti.iterate(X.copy(), U.copy(), eta_d)
    Fd = MODEL.casadi_function(p.T_s)
    xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    jac = ca.Function("dFdz", [xs, us], [ca.jacobian(Fd(xs, us), ca.vertcat(xs, us))])
    dX = ca.MX.sym("dX", nx, N + 1)
    dV = ca.MX.sym("dV", nu, len(blocks))
    wx, wu = p.weights(N)
    obj, cons = 0, [dX[:, 0]]
    for i in range(N):
        Ji = np.asarray(jac(X[i], U[i]))
        d = np.asarray(Fd(X[i], U[i])).ravel() - X[i + 1]
        du = dV[:, int(blk[i])]
        cons.append(dX[:, i + 1] - (Ji[:, :nx] @ dX[:, i] + Ji[:, nx:] @ du + d))
        e = X[i + 1] + dX[:, i + 1] - eta_d
        eu = U[i] + du - p.u_hover
        obj += wx[i] * ca.sumsqr(np.sqrt(p.Q) * e) + wu[i] * ca.sumsqr(np.sqrt(p.R) * eu)
    qpd = {"x": ca.vertcat(ca.vec(dX), ca.vec(dV)), "f": obj, "g": ca.vertcat(*cons)}
    S = ca.qpsol("S", "qrqp", qpd, {"print_iter": False, "print_header": False,
                                    "error_on_fail": True})
    first = np.searchsorted(blk, np.arange(len(blocks)))
    lbx = np.concatenate([np.full(nx * (N + 1), -np.inf), (p.u_lo - U[first]).ravel()])
    ubx = np.concatenate([np.full(nx * (N + 1), np.inf), (p.u_hi - U[first]).ravel()])
    w = np.asarray(S(lbg=0, ubg=0, lbx=lbx, ubx=ubx)["x"]).ravel()
    dV_ref = w[nx * (N + 1):].reshape(len(blocks), nu)
    dX_ref = w[:nx * (N + 1)].reshape(N + 1, nx)
    assert p.slack(X) == 0.0
    assert np.allclose(U_new - U, dV_ref[blk], atol=1e-7)
    assert np.allclose(X_new - X, dX_ref, atol=1e-6)
    for b in range(len(blocks)):
        assert np.all(U_new[blk == b] == U_new[first[b]])


@needs_c
def test_blocked_c_equals_blocked_numpy_and_blocks_the_plan():
    """The C blocked step equals the NumPy blocked one (``E' H E``) along a receding horizon
    from a far-off state (bounds and soft box active), and every plan holds its inputs over the
    blocks; with as many blocks as stages it is the unblocked step."""
    p = MPCProblem(MODEL, N=12)
    eta = _state(offset=(1.7, 1.1), v=(-1.2, 1.2))
    eta_d = desired_state(eta, p.layout, 3.6)
    rc, rn = RTISolver(p, qp="c", blocks=4), RTISolver(p, qp="numpy", blocks=4)
    blk = block_map(12, 4)
    for _ in range(6):
        a, b = rc.step(eta, eta_d), rn.step(eta, eta_d)
        assert a.success and b.success
        assert np.allclose(a.U, b.U, atol=1e-9) and np.allclose(a.X, b.X, atol=1e-7)
        assert a.J == pytest.approx(b.J, rel=1e-10)
        for k in range(4):
            assert np.ptp(a.U[blk == k], axis=0).max() == 0.0
        eta = a.X[1]
    full, plain = RTISolver(p, blocks=12), RTISolver(p)
    x0 = _state()
    assert np.array_equal(full.solve(x0, eta_d).U, plain.solve(x0, eta_d).U)


# --- learned models' kernels ------------------------------------------------------------------
def _casadi_jacobian(model, eta, u):
    """F and dF/d[eta; u] from CasADi's automatic derivatives of the model's own graph."""
    F = model.casadi_function(T_S)
    x, v = ca.SX.sym("x", 24), ca.SX.sym("u", 6)
    y = F(x, v)
    f = ca.Function("fj", [x, v], [y, ca.jacobian(y, ca.vertcat(x, v))])
    out = [f(e, uu) for e, uu in zip(eta, u)]
    return (np.stack([np.asarray(a).ravel() for a, _ in out]),
            np.stack([np.asarray(b) for _, b in out]))


@needs_c
@pytest.mark.parametrize("name", ["PINN", "data-driven", "KNODE", "GP"])
def test_kernel_equals_casadi_derivatives_of_the_model(learned, name):
    model = learned[name]
    d = StageDerivatives(model, T_S)
    assert d.backend == "kernel"
    rng = np.random.default_rng(6)
    eta = np.stack([_state(offset=rng.uniform(-0.6, 0.6, 2), h=rng.uniform(2, 5))
                    for _ in range(4)])
    u = hover_input() + rng.normal(0, 0.5, (4, 6))
    F, J = d(eta, u)
    Fr, Jr = _casadi_jacobian(model, eta, u)
    assert np.allclose(F, np.asarray(model.step(eta, u, T_S)), rtol=1e-12, atol=1e-10)
    assert np.allclose(F, Fr, rtol=1e-12, atol=1e-10)
    assert np.allclose(J, Jr, rtol=1e-10, atol=1e-10 * np.abs(Jr).max())
    if name in ("PINN", "data-driven"):            # and the model's own closed form
        A, B = model.linearize(eta, u, T_S)
        assert np.allclose(J, np.concatenate([A, B], axis=2), rtol=1e-12, atol=1e-12)


@needs_c
def test_one_compiled_kernel_serves_every_model(learned, data, tmp_path, monkeypatch):
    """A newly trained network needs no compile: the kernel library and the nominal physics
    are built once, whatever the weights; two PINNs of different weights give their own
    derivatives from the same library."""
    D, P = data
    other = PINN(PINNConfig(hidden=(16, 16), max_iter=4, chunk=4, seed=3)).fit(D, physics=P,
                                                                              progress=False)
    for m in (learned["PINN"], learned["KNODE"], learned["GP"]):
        StageDerivatives(m, T_S)                   # built (or found on disk) once
    # forget everything this process holds: only the disk cache is left
    codegen._kernel_lib.cache_clear()
    monkeypatch.setattr(codegen, "_NOMINAL_FIELDS", {})
    monkeypatch.setattr(codegen, "_NOMINAL_FLOWS", {})
    calls = []
    real = codegen._build
    monkeypatch.setattr(codegen, "_build", lambda *a, **k: calls.append(a[2]) or real(*a, **k))
    D2 = transition_set(12, 10, seed=5)
    fresh = [other, KNODE(KNODEConfig(hidden=(16, 16), max_iter=3, chunk=3, seed=2)).fit(
        D2, progress=False), GPModel(GPConfig(n_inducing=30, train_iter=2, seed=1)).fit(D2)]
    for m in fresh:
        assert StageDerivatives(m, T_S).backend == "kernel"
    assert calls == []                             # new weights, no compile
    eta, u = _state()[None], hover_input()[None]
    F1, J1 = StageDerivatives(learned["PINN"], T_S)(eta, u)
    F2, J2 = StageDerivatives(other, T_S)(eta, u)
    assert not np.allclose(J1, J2)
    assert np.allclose(F2, other.step(eta, u, T_S), rtol=1e-12)


@needs_c
def test_the_included_header_is_part_of_the_compile_cache_key(tmp_path, monkeypatch):
    """A header's text is hashed with the source: a changed header is a new library (not the
    stale one from the cache), the same header is the cached one."""
    monkeypatch.setenv("PINNVS_CACHE", str(tmp_path / "cache"))
    src = '#include "k.h"\nint pinnvs_k(void) { return K; }\n'
    libs = [codegen._compile(src, "k", (("-O0",),), {"k.h": f"#define K {k}\n"}) for k in (1, 2)]
    assert libs[0] != libs[1]
    assert [ctypes.CDLL(str(p)).pinnvs_k() for p in libs] == [1, 2]
    assert codegen._compile(src, "k", (("-O0",),), {"k.h": "#define K 1\n"}) == libs[0]
    # a package source finds its headers beside it; without one it is not built
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "k.c").write_text(src)
    monkeypatch.setattr(codegen, "__file__", str(pkg / "codegen.py"))
    assert codegen.compile_package_source("k.c", "k", (("-O0",),)) is None
    (pkg / "k.h").write_text("#define K 3\n")
    assert ctypes.CDLL(str(codegen.compile_package_source("k.c", "k", (("-O0",),)))).pinnvs_k() == 3


def test_the_c_kernels_share_one_header_that_an_install_ships():
    """condense.c and model_kernels.c include one header (gemm_rm in one place), and the
    package data of pyproject.toml takes every header the package's C files include."""
    import fnmatch
    import re
    import tomllib

    here = Path(codegen.__file__).parent
    root = Path(__file__).resolve().parents[1]
    globs = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]["pinnvs"]
    for c in ("condense.c", "model_kernels.c"):
        text = (here / c).read_text()
        assert '#include "blas_rm.h"' in text and "static void gemm_rm" not in text
    pkg_root = Path(codegen.__file__).parents[2]
    for c in pkg_root.rglob("*.c"):
        for h in re.findall(r'#\s*include\s+"([^"]+)"', c.read_text()):
            rel = (c.parent / h).relative_to(pkg_root).as_posix()
            assert (c.parent / h).exists(), rel
            assert any(fnmatch.fnmatch(rel, g) for g in globs), rel


def test_a_model_of_another_form_is_not_given_the_kernel(learned):
    """The kernel is checked against the model when it is made: a PINN whose step is not the
    flow-map form the kernel knows gets the next backend (with a warning), or an error when the
    kernel is asked for."""
    base = learned["PINN"]

    class Shifted(PINN):
        def step(self, eta, u, T):
            return super().step(eta, u, T) + 0.1

    m = Shifted(base.config)
    for k in ("layers", "in_eta", "in_u", "out", "T_scale", "layout"):
        setattr(m, k, getattr(base, k))
    m.fitted = True
    if codegen._kernel_lib() is None or blas_pointers() is None:
        pytest.skip("no C kernel here")
    with pytest.warns(UserWarning, match="differs from the model"):
        assert model_kernel(m, T_S) is None
    with pytest.raises(RuntimeError, match="differs from the model"):
        StageDerivatives(m, T_S, "kernel")
    assert StageDerivatives(base, T_S).backend == "kernel"
    assert check_kernel(model_kernel(base, T_S), base, T_S) < codegen.KERNEL_CHECK_TOL


@needs_c
def test_rti_with_the_pinn_kernel_equals_the_numpy_path(learned):
    """The RTI on a PINN, kernel + C step, against the model's NumPy Jacobians + NumPy step,
    along a short receding horizon."""
    m = learned["PINN"]
    p = MPCProblem(m, N=8)
    a, b = RTISolver(p), RTISolver(p, derivatives="model", qp="numpy")
    assert a.derivs.backend == "kernel" and a.qp == "c"
    eta = _state()
    eta_d = desired_state(eta, p.layout, 3.6)
    for _ in range(4):
        pa, pb = a.step(eta, eta_d), b.step(eta, eta_d)
        assert pa.success and pb.success
        assert np.allclose(pa.U, pb.U, atol=1e-8) and pa.J == pytest.approx(pb.J, rel=1e-9)
        eta = pa.X[1]


@needs_c
def test_warm_active_set_gives_the_same_plans_in_fewer_factorisations():
    """Along a saturated receding horizon (far off, fast), the box QP started from the warm
    plan's saturated inputs ends at the same minimiser as the cold start (the QP is strictly
    convex), with no more Cholesky factors in all."""
    p = MPCProblem(MODEL, N=12)
    eta = _state(offset=(1.7, 1.1), v=(-1.2, 1.2))
    eta_d = desired_state(eta, p.layout, 3.6)
    warm, cold = RTISolver(p, warm_qp=True), RTISolver(p, warm_qp=False)
    nw = nc = saturated = 0
    for _ in range(8):
        a, b = warm.step(eta, eta_d), cold.step(eta, eta_d)
        assert a.success and b.success
        assert np.allclose(a.U, b.U, atol=1e-8) and a.J == pytest.approx(b.J, rel=1e-10)
        nw += a.info["qp_factorisations"]
        nc += b.info["qp_factorisations"]
        saturated += int(np.any(np.isclose(a.U, p.u_lo) | np.isclose(a.U, p.u_hi)))
        eta = a.X[1]
    assert saturated >= 4 and nw <= nc
