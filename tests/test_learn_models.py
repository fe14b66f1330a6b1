"""The learned models: the network on every backend, the PINN, KNODE, GP, data-driven net, and
the contract's surface (fit / step / score / save / load).

Truths come from outside the models: the nominal RK4 flow map, a known injected residual
(:class:`pinnvs.learn.synthetic.LinearDrag`), finite differences, gpytorch's own posterior and
the textbook GP formulas. Small networks and few iterations keep the file quick.
"""
from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
import torch

from pinnvs.learn.base import NominalADVSModel
from pinnvs.learn.flow import PINN, DataDrivenNet, PINNConfig
from pinnvs.learn.gp import GPConfig, GPModel, GPResidual
from pinnvs.learn.knode import KNODE, KNODEConfig
from pinnvs.learn import learned
from pinnvs.learn.learned import StaleModelError, one_step_loss, rate_scale_of
from pinnvs.learn.mlp import init_layers, layers_to_numpy, mlp_forward, mlp_forward_tangent, \
    mlp_jacobian
from pinnvs.learn.synthetic import LinearDrag, physics_set, sample_inputs, sample_states, \
    transition_set, truth_rate

torch.set_num_threads(1)
NX = 24
SMALL = dict(hidden=(32, 32), max_iter=150, chunk=50)


def _fd_jacobian(f, x, h=1e-6):
    """Central differences of ``f: (n,) -> (m,)``."""
    cols = []
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h * max(1.0, abs(x[i]))
        cols.append((f(x + e) - f(x - e)) / (2 * e[i]))
    return np.stack(cols, axis=1)


# --- the network over the backend shim --------------------------------------------------------
def test_mlp_same_on_numpy_torch_casadi_and_jacobian_against_fd():
    layers = layers_to_numpy(init_layers((7, 16, 16, 5), seed=3, final_scale=1.0))
    rng = np.random.default_rng(0)
    x = rng.normal(size=(20, 7))
    y_np = mlp_forward(layers, x)
    y_t = mlp_forward(layers, torch.tensor(x)).numpy()
    xs = ca.SX.sym("x", 7)
    F = ca.Function("F", [xs], [mlp_forward(layers, xs)])
    y_ca = np.asarray(F(x.T)).T
    np.testing.assert_allclose(y_t, y_np, rtol=0, atol=1e-10)
    np.testing.assert_allclose(y_ca, y_np, rtol=0, atol=1e-10)
    # CasADi's Jacobian against finite differences, and the closed form against both
    J = ca.Function("J", [xs], [ca.jacobian(F(xs), xs)])
    _, J_closed = mlp_jacobian(layers, x)
    for k in range(3):
        J_ca = np.asarray(J(x[k]))
        J_fd = _fd_jacobian(lambda v: mlp_forward(layers, v), x[k])
        np.testing.assert_allclose(J_ca, J_fd, atol=1e-7)
        np.testing.assert_allclose(J_closed[k], J_ca, atol=1e-12)


def test_forward_tangent_equals_torch_jvp():
    layers = init_layers((5, 8, 8, 3), seed=1, final_scale=1.0)
    x = torch.randn(10, 5, dtype=torch.float64)
    dx = torch.randn(5, dtype=torch.float64)
    y, dy = mlp_forward_tangent(layers, x, dx)
    y_ref, dy_ref = torch.func.jvp(lambda v: mlp_forward(layers, v), (x,), (dx.expand(10, 5),))
    torch.testing.assert_close(y, y_ref, rtol=0, atol=1e-12)
    torch.testing.assert_close(dy, dy_ref, rtol=0, atol=1e-12)


# --- shared small fits ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sets():
    """P over a small envelope; D and a held-out set of one-step transitions of the truth
    ``f_N + linear drag`` from random states (full coverage); short flights to score."""
    P = physics_set(400, seed=1, T_max_s=0.02)
    D = transition_set(400, 1, seed=2)
    H = transition_set(300, 1, seed=3)
    flights = transition_set(3, 55, seed=4)
    return P, D, H, flights


@pytest.fixture(scope="module")
def pinn(sets):
    P, D, _, _ = sets
    # noise-free transitions from independently drawn states and inputs: the paper's data
    # weight 1 (the default, 0.02, is for D's closed-loop PID flights, whose inputs follow
    # their states)
    return PINN(PINNConfig(**SMALL, data_weight=1.0)).fit(D, physics=P, progress=False)


@pytest.fixture(scope="module")
def pinn_raw(sets):
    """The PINN fed ``eta`` and ``u`` as they are (``features="raw"``)."""
    P, D, _, _ = sets
    return PINN(PINNConfig(**SMALL, data_weight=1.0, features="raw")).fit(D, physics=P,
                                                                           progress=False)


@pytest.fixture(scope="module")
def knode(sets):
    _, D, _, _ = sets
    return KNODE(KNODEConfig(hidden=(32, 32), max_iter=100, chunk=50)).fit(D, progress=False)


@pytest.fixture(scope="module")
def gp(sets):
    _, D, _, _ = sets
    return GPModel(GPConfig(n_inducing=150, train_iter=60)).fit(D)


def test_phi_at_zero_step_is_the_state_exactly(pinn, sets):
    P, _, _, _ = sets
    out = pinn.phi(0.0, P.eta, P.u)
    assert np.array_equal(out, P.eta)
    out_t = pinn.phi(torch.zeros(len(P.T_s), dtype=torch.float64), torch.tensor(P.eta),
                     torch.tensor(P.u))
    assert torch.equal(out_t, torch.tensor(P.eta))


@pytest.fixture(scope="module")
def physics_only():
    """A PINN trained on P alone (no data) over the small synthetic envelope, T <= 20 ms."""
    P = physics_set(600, seed=5, T_max_s=0.02)
    return PINN(PINNConfig(hidden=(32, 32), max_iter=400, chunk=100)).fit(None, physics=P,
                                                                          progress=False)


def test_physics_only_pinn_reproduces_the_nominal_flow_map(physics_only):
    """No data: the PINN trained on P alone matches the nominal RK4 flow map at T = 20 ms within
    8 % of the state change (RMS over components, each scaled by its own increment; a model
    that predicts no change scores 100 %). Longer training lowers it (5 % at 600 iterations)."""
    m = physics_only
    rng = np.random.default_rng(6)
    eta, u = sample_states(300, rng), sample_inputs(300, rng)
    nom = NominalADVSModel()
    inc = nom.step(eta, u, 0.02) - eta
    err = m.step(eta, u, 0.02) - nom.step(eta, u, 0.02)
    rel = np.sqrt(np.mean(err ** 2, axis=0)) / np.maximum(np.sqrt(np.mean(inc ** 2, axis=0)),
                                                          1e-9)
    assert np.sqrt(np.mean(rel ** 2)) < 0.08, rel


def test_physics_only_pinn_input_jacobian_is_the_nominal_B(physics_only):
    """The NMPC steers with B = dPhi/du at T = 20 ms: a physics-only PINN's B (closed form from
    the weights) must be the nominal model's (CasADi's derivative of RK4), per input, within
    25 % (state rows scaled by their spread; :func:`pinnvs.learn.scoring.input_jacobian_errors`).
    This small, short fit reaches 6-12 %; 25 % leaves room for its seed and precision while an
    error that size still leaves every input's effect of the right sign and nearly the right
    size, so an NMPC step computed with it still moves the plan the right way. A PINN that
    learned the flow map but not how the inputs move it fails, and so does an untrained one
    (about 100 %)."""
    from pinnvs.learn.scoring import input_jacobian_errors

    rng = np.random.default_rng(9)
    eta, u = sample_states(200, rng), sample_inputs(200, rng)
    err = input_jacobian_errors(physics_only, NominalADVSModel(), eta, u, 0.02)
    assert err["max"] < 0.25, err
    untrained = PINN(PINNConfig(hidden=(32, 32), max_iter=1, chunk=1)).fit(
        None, physics=physics_set(50, seed=1, T_max_s=0.02), progress=False)
    assert input_jacobian_errors(untrained, NominalADVSModel(), eta, u, 0.02)["max"] > 0.5


def test_yaw_frame_features_see_what_the_physics_sees():
    """Turning the yaw by d and the world force by R_z(d) leaves the nominal vector field's
    every component unchanged (the level camera turns with the yaw): a closed-form symmetry of
    Eq. 10-15 that :func:`~pinnvs.learn.flow.yaw_frame_inputs` must share, so that in its
    coordinates the pixels' response to the force is the same at every yaw. Its Jacobian
    against finite differences. A sign slip in the turn fails both."""
    from pinnvs.augmented import StateLayout, advs_derivative
    from pinnvs.learn.flow import yaw_frame_inputs, yaw_frame_jacobian

    lay = StateLayout(4)
    rng = np.random.default_rng(11)
    eta, u = sample_states(40, rng), sample_inputs(40, rng)
    d = rng.uniform(-np.pi, np.pi, 40)
    k = lay.euler.start + 2
    eta2, u2 = eta.copy(), u.copy()
    eta2[:, k] += d
    c, s = np.cos(d), np.sin(d)
    u2[:, 1], u2[:, 2] = c * u[:, 1] - s * u[:, 2], s * u[:, 1] + c * u[:, 2]
    f1, f2 = advs_derivative(eta, u), advs_derivative(eta2, u2)
    np.testing.assert_allclose(f2, f1, atol=1e-9 * np.abs(f1).max())
    gu1, gu2 = yaw_frame_inputs(eta, u, lay)[1], yaw_frame_inputs(eta2, u2, lay)[1]
    np.testing.assert_allclose(gu2, gu1, atol=1e-12)
    ge = yaw_frame_inputs(eta, u, lay)[0]
    assert ge.shape == (40, NX + 1)
    np.testing.assert_allclose(ge[:, k] ** 2 + ge[:, k + 1] ** 2, 1.0, atol=1e-12)
    G = yaw_frame_jacobian(eta[:3], u[:3], lay)
    for i in range(3):
        fd = _fd_jacobian(lambda z: np.concatenate(
            yaw_frame_inputs(z[None, :NX], z[None, NX:], lay), axis=1)[0], np.r_[eta[i], u[i]])
        np.testing.assert_allclose(G[i], fd, atol=1e-6)


def test_printed_residual_is_an_euler_step_and_flow_residual_is_not():
    """Eq. 16 as printed (f at the initial state) makes Phi the explicit-Euler step; the flow
    residual (f at Phi) tracks RK4. Compared at T = 0.1 s where the two differ."""
    P = physics_set(600, seed=7, T_max_s=0.1)
    rng = np.random.default_rng(8)
    eta, u = sample_states(200, rng), sample_inputs(200, rng)
    nom = NominalADVSModel()
    rk = nom.step(eta, u, 0.1)
    euler = eta + 0.1 * truth_rate(eta, u, None)
    cfg = PINNConfig(hidden=(32, 32), max_iter=300, chunk=100)
    flow = PINN(cfg).fit(None, physics=P, progress=False).step(eta, u, 0.1)
    printed = PINN(replace(cfg, residual="printed")).fit(None, physics=P,
                                                        progress=False).step(eta, u, 0.1)
    d_flow_rk, d_flow_eu = np.abs(flow - rk).mean(), np.abs(flow - euler).mean()
    d_pr_rk, d_pr_eu = np.abs(printed - rk).mean(), np.abs(printed - euler).mean()
    assert d_flow_rk < d_flow_eu and d_pr_eu < d_pr_rk, (d_flow_rk, d_flow_eu, d_pr_rk, d_pr_eu)


def test_data_driven_net_recovers_an_injected_drag(sets):
    """Trained on D alone, the net's one-step error against the truth (nominal + drag) on
    held-out states is well under the nominal model's (which lacks the drag)."""
    _, D, H, _ = sets
    m = DataDrivenNet(PINNConfig(hidden=(32, 32), max_iter=300, chunk=100)).fit(D, progress=False)
    scale = rate_scale_of(H)
    assert one_step_loss(m, H, scale) < 0.3 * one_step_loss(NominalADVSModel(), H, scale)


def test_knode_recovers_the_injected_drag(knode, sets):
    """KNODE's learned residual field equals the drag on held-out states (R^2 > 0.9)."""
    _, _, H, _ = sets
    drag = LinearDrag()
    learned_res = knode.vector_field(H.eta, H.u) - truth_rate(H.eta, H.u, None)
    true_res = drag.rate(H.eta)
    lay = knode.layout
    vel = np.r_[lay.h_dot, np.arange(lay.r_dot.start, lay.r_dot.stop),
                np.arange(lay.euler_rates.start, lay.euler_rates.stop)]
    a, b = learned_res[:, vel], true_res[:, vel]
    r2 = 1 - ((a - b) ** 2).sum() / ((b - b.mean(0)) ** 2).sum()
    assert r2 > 0.9, r2


def test_knode_residual_leaves_the_kinematic_identities_alone(knode, sets):
    """``d h/dt = h_dot``, ``d r/dt = r_dot`` and the Euler kinematics are identities of the
    state: KNODE's residual (``residual="accelerations"``, the default) is exactly zero there
    and nonzero on the accelerations, and it does not depend on the input
    (``residual_inputs="state"``); with ``"all"`` and ``"state_and_input"`` it acts everywhere
    and on the input."""
    from pinnvs.learn.flow import _rate_of

    _, D, H, _ = sets
    lay = knode.layout
    kin = [lay.h] + list(range(lay.r.start, lay.r.stop)) + list(range(lay.euler.start,
                                                                      lay.euler.stop))
    res = knode.vector_field(H.eta[:50], H.u[:50]) - _rate_of(knode.nominal, H.eta[:50],
                                                              H.u[:50])
    assert np.all(res[:, kin] == 0.0)
    assert np.all(np.abs(res[:, lay.r_dot]).max(axis=0) > 0)
    # the residual sees the state only: the inputs act as in the nominal model
    u2 = H.u[:50] + np.random.default_rng(3).normal(size=H.u[:50].shape)
    res2 = knode.vector_field(H.eta[:50], u2) - _rate_of(knode.nominal, H.eta[:50], u2)
    np.testing.assert_allclose(res2, res, rtol=0, atol=1e-9 * np.abs(res).max())
    every = KNODE(KNODEConfig(hidden=(16, 16), max_iter=20, chunk=20, residual="all",
                              residual_inputs="state_and_input")).fit(D, progress=False)
    res_all = every.vector_field(H.eta[:50], H.u[:50]) - _rate_of(every.nominal, H.eta[:50],
                                                                  H.u[:50])
    assert np.abs(res_all[:, kin]).max() > 0
    res_all2 = every.vector_field(H.eta[:50], u2) - _rate_of(every.nominal, H.eta[:50], u2)
    assert np.abs(res_all2 - res_all).max() > 0


def test_pinn_beats_nominal_where_data_carry_the_drag(pinn, sets):
    _, _, H, _ = sets
    scale = rate_scale_of(H)
    assert one_step_loss(pinn, H, scale) < one_step_loss(NominalADVSModel(), H, scale)


# --- GP -----------------------------------------------------------------------------------------
def test_gp_posterior_mean_and_variance_against_closed_form_and_gpytorch():
    import gpytorch

    rng = np.random.default_rng(0)
    X = rng.uniform(-3, 3, (25, 1))
    Y = np.sin(X) + 0.05 * rng.normal(size=X.shape)
    ls, s2, noise = 0.8, 1.3, 0.01
    g = GPResidual().from_hyper(X, Y, ls, s2, noise)
    xs = np.linspace(-3, 3, 40)[:, None]
    # textbook formulas
    k = lambda a, b: s2 * np.exp(-0.5 * (a - b.T) ** 2 / ls ** 2)  # noqa: E731
    Kinv = np.linalg.inv(k(X, X) + noise * np.eye(len(X)))
    mean_ref = k(xs, X) @ Kinv @ Y
    var_ref = s2 - np.einsum("ij,jk,ik->i", k(xs, X), Kinv, k(xs, X))
    np.testing.assert_allclose(g.mean(xs), mean_ref, atol=1e-6)
    np.testing.assert_allclose(g.variance(xs)[:, 0], var_ref, atol=1e-6)
    # gpytorch's posterior with the same hyperparameters
    tx, ty = torch.tensor(X), torch.tensor(Y[:, 0])

    class M(gpytorch.models.ExactGP):
        def __init__(self):
            lik = gpytorch.likelihoods.GaussianLikelihood()
            super().__init__(tx, ty, lik)
            self.mean_module = gpytorch.means.ZeroMean()
            self.covar_module = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel())

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(self.mean_module(x),
                                                             self.covar_module(x))

    m = M().double()
    m.covar_module.base_kernel.lengthscale = ls
    m.covar_module.outputscale = s2
    m.likelihood.noise = noise
    m.eval()
    with torch.no_grad(), gpytorch.settings.fast_pred_var(False):
        post = m(torch.tensor(xs))
    np.testing.assert_allclose(g.mean(xs)[:, 0], post.mean.numpy(), atol=1e-6)
    np.testing.assert_allclose(g.variance(xs)[:, 0], post.variance.numpy(), atol=1e-6)
    # the mean in CasADi
    x = ca.SX.sym("x", 1)
    F = ca.Function("m", [x], [g.mean(x)])
    np.testing.assert_allclose(np.asarray(F(xs.T)).ravel(), mean_ref.ravel(), atol=1e-8)


def test_gp_model_improves_on_nominal(gp, sets):
    _, _, H, _ = sets
    scale = rate_scale_of(H)
    assert one_step_loss(gp, H, scale) < 0.7 * one_step_loss(NominalADVSModel(), H, scale)
    var = gp.acceleration_variance(H.eta[:5], H.u[:5])
    assert var.shape == (5, 12) and np.all(var >= 0)


# --- the contract on every model ------------------------------------------------------------
@pytest.mark.parametrize("which", ["pinn", "pinn_raw", "knode", "gp"])
def test_casadi_export_equals_numpy_and_torch_and_jacobians_fd(which, request, sets):
    model = request.getfixturevalue(which)
    _, _, H, _ = sets
    T = 0.02
    eta, u = H.eta[:6], H.u[:6]
    ref = model.step(eta, u, T)
    F = model.casadi_function(T)
    np.testing.assert_allclose(np.asarray(F(eta.T, u.T)).T, ref, rtol=1e-10, atol=1e-10)
    if which != "gp":
        got_t = model.step(torch.tensor(eta), torch.tensor(u), T).numpy()
        np.testing.assert_allclose(got_t, ref, rtol=1e-10, atol=1e-10)
    # MX symbols too
    e, v = ca.MX.sym("e", NX), ca.MX.sym("v", 6)
    G = ca.Function("G", [e, v], [model.step(e, v, T)])
    np.testing.assert_allclose(np.asarray(G(eta[0], u[0])).ravel(), ref[0], atol=1e-10)
    # Jacobians: linearize (closed form for the PINN) against CasADi's and finite differences
    A, B = model.linearize(eta, u, T)
    Jf = ca.Function("J", [e, v], [ca.jacobian(model.step(e, v, T), ca.vertcat(e, v))])
    for k in range(2):
        J_ca = np.asarray(Jf(eta[k], u[k]))
        np.testing.assert_allclose(np.hstack([A[k], B[k]]), J_ca, atol=1e-9)
        xu = np.r_[eta[k], u[k]]
        J_fd = _fd_jacobian(lambda z: model.step(z[:NX], z[NX:], T), xu)
        np.testing.assert_allclose(J_ca, J_fd, atol=1e-5 * max(1.0, np.abs(J_ca).max()))


@pytest.mark.parametrize("which", ["pinn", "knode", "gp"])
def test_save_load_identical_and_stale_refused(which, request, sets, tmp_path, monkeypatch):
    model = request.getfixturevalue(which)
    P, D, H, flights = sets
    fit_sets = (P, D) if which == "pinn" else (D,)
    path = model.save(tmp_path / f"{which}.npz")
    back = type(model).load(path, data=fit_sets)
    assert np.array_equal(back.predict(H), model.predict(H))
    assert back.config == model.config
    s1, s2 = model.score(flights), back.score(flights)
    assert s1 == s2 and len(s1["pixel_rms_px"]) == 4
    # other data: refused
    with pytest.raises(StaleModelError, match="other data"):
        type(model).load(path, data=(H,) if which != "pinn" else (P, H))
    # other code: a file the hash covers changes after saving
    src = tmp_path / "code.py"
    src.write_text("x = 1\n")
    monkeypatch.setattr(learned, "CODE_FILES", learned.CODE_FILES + (str(src),))
    path2 = model.save(tmp_path / f"{which}2.npz")
    type(model).load(path2)
    src.write_text("x = 2\n")
    with pytest.raises(StaleModelError, match="other code"):
        type(model).load(path2)


def test_save_is_atomic_and_keeps_the_old_file_on_failure(pinn, tmp_path, monkeypatch):
    path = pinn.save(tmp_path / "m.npz")
    before = path.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError):
        pinn.save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.npz"]


def test_same_seed_same_weights_other_seed_other(sets):
    P, D, _, _ = sets
    cfg = PINNConfig(hidden=(16,), max_iter=20, chunk=10)
    a = PINN(cfg).fit(D, physics=P, progress=False)
    b = PINN(cfg).fit(D, physics=P, progress=False)
    c = PINN(replace(cfg, seed=1)).fit(D, physics=P, progress=False)
    assert all(np.array_equal(x[0], y[0]) for x, y in zip(a.layers, b.layers))
    assert not np.array_equal(a.layers[0][0], c.layers[0][0])


def test_bad_inputs_give_clear_errors(sets):
    P, D, _, _ = sets
    with pytest.raises(ValueError, match="N_p \\+ N_r = 0"):
        PINN(PINNConfig(**SMALL)).fit(None, physics=None)
    with pytest.raises(ValueError, match="N_p = 0"):
        PINN(PINNConfig(**SMALL)).fit(D, physics=None)
    bad = replace(D, T_s=np.where(np.arange(len(D.T_s)) == 7, 0.0, D.T_s))
    with pytest.raises(ValueError, match="row 7"):
        KNODE().fit(bad)
    nan = replace(D, eta=np.where(np.arange(len(D.T_s))[:, None] == 3, np.nan, D.eta))
    with pytest.raises(ValueError, match="eta is not finite at row 3"):
        DataDrivenNet().fit(nan)
    with pytest.raises(ValueError, match="T must be > 0"):
        NominalADVSModel().step(D.eta[0], D.u[0], 0.0)
    with pytest.raises(ValueError, match="residual"):
        PINNConfig(residual="euler")
    with pytest.raises(RuntimeError, match="fit"):
        PINN().step(D.eta[0], D.u[0], 0.02)


def test_skewness_and_sizes_are_checked():
    data = pytest.importorskip("pinnvs.learn.data")
    for eps in (0.0, -0.5, 1.5):
        with pytest.raises(ValueError):
            data.skewed_sizes(4000, eps)
    with pytest.raises(ValueError):
        data.skewed_sizes(0, 1.0)
    assert data.skewed_sizes(4000, 1.0) == (2000, 2000)


# --- the training loop -------------------------------------------------------------------------
def test_lbfgs_minimises_a_quadratic_and_restores_the_best_heldout_weights():
    from pinnvs.learn.train import lbfgs_fit

    A = torch.tensor([[3.0, 1.0], [1.0, 2.0]], dtype=torch.float64)
    b = torch.tensor([1.0, -1.0], dtype=torch.float64)
    x = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    x_star = torch.linalg.solve(A, b)

    def loss_fn():
        loss = 0.5 * x @ A @ x - b @ x
        return loss, {"q": float(loss.detach())}

    h = lbfgs_fit([x], loss_fn, max_iter=50, chunk=5, progress=False)
    torch.testing.assert_close(x.detach(), x_star, atol=1e-8, rtol=0)
    assert h.stopped.startswith("converged") and h.iteration[-1] < 50
    # a held-out loss that prefers the start: the start's weights come back
    y = torch.zeros(2, dtype=torch.float64, requires_grad=True)

    def loss_y():
        loss = 0.5 * y @ A @ y - b @ y
        return loss, {}

    h = lbfgs_fit([y], loss_y, max_iter=40, chunk=1, progress=False,
                  heldout_fn=lambda: float(torch.linalg.norm(y.detach() - 0.1 * x_star)),
                  patience=3, restore_best=True)
    assert "restored" in h.stopped
    best = int(np.argmin(h.heldout))
    assert h.heldout[best] == min(h.heldout)
    assert float(torch.linalg.norm(y.detach() - 0.1 * x_star)) == pytest.approx(h.heldout[best])


def test_paper_additive_f_p_enters_the_physics_target_as_written():
    """Eq. 16's f_p: one sample a point and component, added to f_N in the target."""
    from pinnvs.learn.flow import _physics_rate_numpy

    P = physics_set(50, seed=9, f_p_std=1.0)
    P0 = replace(P, f_p=None)
    np.testing.assert_allclose(_physics_rate_numpy(P) - _physics_rate_numpy(P0), P.f_p,
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(_physics_rate_numpy(P0), truth_rate(P.eta, P.u, None),
                               rtol=1e-12, atol=1e-9)
    m = PINN(PINNConfig(hidden=(8,), max_iter=3, chunk=3)).fit(None, physics=P, progress=False)
    m0 = PINN(PINNConfig(hidden=(8,), max_iter=3, chunk=3)).fit(None, physics=P0,
                                                               progress=False)
    assert m.history.parts[0]["physics"] != m0.history.parts[0]["physics"]
