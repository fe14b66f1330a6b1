"""The stability chapter's lemmas and one short closed loop of the NMPC on the nominal model."""
import numpy as np
import pytest

from pinnvs.control.mpc import stability as S
from pinnvs.control.mpc.horizon import AdaptiveHorizon
from pinnvs.control.mpc.ipopt import IpoptSolver


@pytest.fixture(scope="module")
def problems():
    return {w: S.stability_problem(weighting=w) for w in ("state", "paper")}


def random_terms(rng, N):
    """Non-negative stage terms (q, r, s) of an N-stage plan."""
    return tuple(rng.exponential(1.0, N) * rng.choice([0.0, 1.0], N, p=[0.2, 0.8])
                 for _ in range(3))


# --- the three lemmas on arbitrary stage terms (both weightings of Eq. 20) -------------------
@pytest.mark.parametrize("weighting", ["state", "paper"])
def test_lemma1_shift_identity(problems, weighting):
    """Unchanged N: candidate = V_N - D_N + tail, exactly (weights of the last stage are 1)."""
    P, rng = problems[weighting], np.random.default_rng(0)
    for N in (2, 3, 7, 20):
        for _ in range(20):
            t = random_terms(rng, N)
            tail = tuple(rng.exponential(1.0, 1) for _ in range(3))
            cand = S.candidate_cost(P, t, N, [tail])
            V = S.weighted_cost(P, t)
            D = S.monotone_decrease(P, t)
            assert cand == pytest.approx(V - D + sum(float(x[0]) for x in tail), rel=1e-12)
            assert D >= 0


@pytest.mark.parametrize("weighting", ["state", "paper"])
def test_lemma2_shortening_never_raises_the_cost(problems, weighting):
    """N -> N-1: candidate <= V_N - (first stage, weighted), whatever the terms."""
    P, rng = problems[weighting], np.random.default_rng(1)
    for N in (2, 3, 5, 12, 30):
        wx, wu = P.weights(N)
        for _ in range(30):
            t = random_terms(rng, N)
            first = wx[0] * t[0][0] + wu[0] * t[1][0] + t[2][0]
            assert S.candidate_cost(P, t, N - 1) <= S.weighted_cost(P, t) - first + 1e-12


@pytest.mark.parametrize("weighting", ["state", "paper"])
def test_lemma3_extension_bound(problems, weighting):
    """N -> N+1: candidate <= V_N - D_N + tail1 + tail2 (D+ >= D)."""
    P, rng = problems[weighting], np.random.default_rng(2)
    for N in (2, 4, 10):
        for _ in range(30):
            t = random_terms(rng, N)
            tails = [tuple(rng.exponential(1.0, 1) for _ in range(3)) for _ in range(2)]
            cand = S.candidate_cost(P, t, N + 1, tails)
            tau = sum(float(x[0]) for tl in tails for x in tl)
            assert cand <= S.weighted_cost(P, t) - S.monotone_decrease(P, t) + tau + 1e-12


def test_paper_weighting_sheds_at_least_delta_N(problems):
    """With (i/N)^m on both terms and no soft bound violated, D_N >= delta_N V_N; the slack
    penalty (weight 1 at every stage) is not covered."""
    P, rng = problems["paper"], np.random.default_rng(3)
    for N in (2, 5, 10, 25):
        dN = S.min_weight_decrease(N, P.m)
        assert dN == pytest.approx(1 - (1 - 1 / N) ** 3)
        for _ in range(30):
            q, r, _ = random_terms(rng, N)
            t = (q, r, np.zeros(N))
            assert S.monotone_decrease(P, t) >= dN * S.weighted_cost(P, t) - 1e-12
        t = (np.zeros(N), np.zeros(N), np.r_[0.0, np.ones(N - 1)])   # slack only, late
        assert S.monotone_decrease(P, t) == 0.0


def test_candidate_needs_the_right_tails(problems):
    P = problems["state"]
    t = random_terms(np.random.default_rng(4), 5)
    with pytest.raises(ValueError, match="needs 1 tail"):
        S.candidate_cost(P, t, 5)
    with pytest.raises(ValueError, match="N - 1, N or N \\+ 1"):
        S.candidate_cost(P, t, 7, [])


# --- the pieces against the solver's own objective ------------------------------------------
def test_stage_terms_reproduce_the_solvers_cost(problems):
    P = problems["state"]
    solver = IpoptSolver(P, tol=1e-10)
    eta0 = S.initial_state(P.layout, (60.0, -30.0), 4.5, (0.4, -0.2, 0.1))
    eta_d = S.static_target(P, eta0, 4.0)
    plan = solver.solve(eta0, eta_d, N=6)
    assert plan.success
    terms = S.stage_terms(P, plan.X, plan.U, eta_d)
    assert S.weighted_cost(P, terms) == pytest.approx(plan.J, rel=1e-9)
    assert S.weighted_cost(P, terms) == pytest.approx(P.cost(plan.X, plan.U, eta_d), rel=1e-12)


def test_static_target_is_an_equilibrium_with_the_hover_input(problems):
    """Assumption 3 in error coordinates: F(eta_d, u_hover) = eta_d (and F(0, 0) != 0)."""
    P = problems["state"]
    eta0 = S.initial_state(P.layout, (60.0, -30.0), 4.5)
    eta_d = S.static_target(P, eta0, 4.0)
    step = np.asarray(P.model.step(eta_d, P.u_hover, P.T_s))
    assert np.max(np.abs(step - eta_d)) < 1e-12
    free_fall = np.asarray(P.model.step(eta_d, np.zeros(6), P.T_s))
    assert free_fall[P.layout.h] < eta_d[P.layout.h] - 0.04      # -g T^2 / 2 = -0.049 m


# --- one short closed loop: every case, decrease and the chapter's kappa bounds -------------
@pytest.fixture(scope="module")
def loop(problems):
    P = problems["state"]
    solver = IpoptSolver(P, tol=1e-10, options={"mu_init": 1e-3})
    eta0 = S.initial_state(P.layout, (50.0, -30.0), 4.6, (0.5, 0.3, 0.1))
    eta_d = S.static_target(P, eta0, 4.0)
    hz = AdaptiveHorizon(n_min=3, n_max=8, n_init=5, kappa_min=0.27, kappa_max=0.33)
    return S.closed_loop(P, solver, eta0, eta_d, hz, steps=14)


def test_loop_value_decreases_where_the_proof_says(loop):
    assert loop.success.all()
    judged = loop.judged
    assert judged.sum() >= 12
    cases = set(loop.case[judged])
    assert {"decreasing", "unchanged", "increasing"} <= cases, cases
    # the optimum is no worse than the proof's candidate (up to the solver's tolerance) ...
    b = loop.bound[judged]
    assert np.all(loop.W[1:][judged] <= b + 1e-6 * np.maximum(1, b))
    # ... and the candidate lies below W_k: the relaxed DP decrease with alpha > 0
    assert np.all(loop.dW[judged] < 0)
    assert np.all(loop.alpha[judged] > 0)


def test_loop_kappa_where_the_chapter_says(loop):
    """kappa_f in (0, 1) and, where the horizon is kept, at least (D - tau) / W (Lemma 1)."""
    k = np.flatnonzero(loop.judged)
    kap = loop.kappa[k + 1]
    assert np.all((kap > 0) & (kap < 1))
    same = loop.case[k] == "unchanged"
    lower = (loop.D[k] - loop.tau1[k]) / loop.W[k]
    assert np.all(kap[same] >= lower[same] - 1e-6)
    assert np.all(lower[same] > 0)                      # the tail condition theta < 1


# --- the converged Gauss-Newton SQP against IPOPT (the 20 ms and learned-model checks) -------
@pytest.mark.parametrize("T_s, N, accelerate", [(0.1, 6, 0), (0.02, 30, 0), (0.1, 6, 3)])
def test_converged_sqp_reaches_ipopts_optimum(T_s, N, accelerate):
    """Two different solvers of the same problem: IPOPT (exact Hessian, interior point) and
    the RTI's Gauss-Newton step with a line search, iterated (plain, or Anderson-accelerated);
    same optimum, from a cold start and from a warm one."""
    P = S.stability_problem(T_s=T_s, N=N)
    ipopt = IpoptSolver(P, tol=1e-10, options={"mu_init": 1e-3})
    sqp = S.ConvergedSQP(P, accelerate=accelerate)
    for off, h, v in (((60.0, -30.0), 4.5, (0.4, -0.2, 0.1)), ((-110.0, 70.0), 6.0, (1.0, 0.5, -0.3))):
        eta0 = S.initial_state(P.layout, off, h, v)
        eta_d = S.static_target(P, eta0, 4.0)
        a, b = ipopt.solve(eta0, eta_d, N=N), sqp.solve(eta0, eta_d, N=N)
        assert a.success and b.success
        assert b.J == pytest.approx(a.J, rel=1e-7)
        assert np.max(np.abs(b.U - a.U) / (P.u_hi - P.u_lo)) < 1e-3
        assert b.J == pytest.approx(P.cost(b.X, b.U, eta_d), rel=1e-12)   # a true rollout
        assert np.allclose(b.X, P.rollout(eta0, b.U))
        warm = sqp.solve(b.X[1], eta_d, N=N, warm=b.shifted())
        cold = ipopt.solve(b.X[1], eta_d, N=N)
        assert warm.success and warm.J == pytest.approx(cold.J, rel=1e-7)


def test_converged_sqp_reports_a_model_returning_nan():
    from pinnvs.learn.base import NominalADVSModel

    class NaNModel(NominalADVSModel):
        def step(self, eta, u, T):
            return super().step(eta, u, T) * float("nan")

    P = S.stability_problem(model=NaNModel("paper", rk4_steps_per_s=50.0), N=4)
    eta0 = S.initial_state(P.layout, (10.0, 5.0), 4.2)
    plan = S.ConvergedSQP(P, derivatives="casadi").solve(eta0, S.static_target(P, eta0, 4.0))
    assert not plan.success and np.isnan(plan.J)


def test_substeps_compose_the_flow_map_and_its_jacobians():
    """Five 20 ms steps of the nominal model are its 0.1 s RK4 step (5 sub-steps at 50 /s),
    and the chained Jacobians equal the model's own."""
    from pinnvs.learn.base import NominalADVSModel

    nom = NominalADVSModel("paper", rk4_steps_per_s=50.0)
    m = S.SubSteps(nom, 0.02)
    P = S.stability_problem(model=m)
    eta = S.initial_state(P.layout, (60.0, -30.0), 4.5, (0.4, -0.2, 0.1))
    u = P.u_hover + np.array([1.0, 0.3, -0.2, 0.01, -0.02, 0.005])
    assert np.allclose(m.step(eta, u, 0.1), nom.step(eta, u, 0.1), atol=1e-12, rtol=0)
    A, B = m.linearize(eta[None], u[None], 0.1)
    A0, B0 = nom.linearize(eta[None], u[None], 0.1)
    assert np.allclose(A, A0, atol=1e-10) and np.allclose(B, B0, atol=1e-10)
    assert np.allclose(np.asarray(P.F(eta, u)).ravel(), nom.step(eta, u, 0.1), atol=1e-12)
    with pytest.raises(ValueError, match="dt_s"):
        S.SubSteps(nom, 0.0)


def test_sqp_rollout_is_the_problems_rollout():
    """The converged SQP's rollout (the step accumulated over the stages in one CasADi call)
    is the problem's stage-by-stage rollout, for every horizon it is asked."""
    P = S.stability_problem(N=6)
    ro = S._Rollout(P)
    eta0 = S.initial_state(P.layout, (60.0, -30.0), 4.5, (0.4, -0.2, 0.1))
    rng = np.random.default_rng(3)
    for N in (1, 6, 9):
        U = P.u_hover + rng.normal(0.0, 0.5, (N, P.nu))
        assert np.allclose(ro(eta0, U), P.rollout(eta0, U), rtol=1e-14, atol=1e-12)


def test_substeps_of_a_learned_model_use_its_kernel_and_match_numpy():
    """For a PINN the chained Jacobians come from its C kernel (F and [A, B] in one call);
    they equal the chain of the network's own NumPy step and closed-form linearize, and
    step_and_linearize's F is the composed step."""
    from pinnvs.control.mpc import codegen
    from pinnvs.learn.flow import PINN, PINNConfig
    from pinnvs.learn.synthetic import physics_set, transition_set

    pinn = PINN(PINNConfig(hidden=(16, 16), max_iter=4, chunk=4)).fit(
        transition_set(12, 10, seed=2), physics=physics_set(200, seed=1, T_max_s=0.02),
        progress=False)
    m = S.SubSteps(pinn, 0.02)
    P = S.stability_problem(model=m)
    rng = np.random.default_rng(5)
    eta = np.stack([S.initial_state(P.layout, rng.uniform(-80, 80, 2), rng.uniform(3, 6),
                                    rng.uniform(-0.5, 0.5, 3)) for _ in range(4)])
    u = P.u_hover + rng.normal(0.0, 0.3, (4, P.nu))
    F, A, B = m.step_and_linearize(eta, u, 0.1)
    if codegen._kernel_lib() is not None:
        assert m._kernel(0.02) is not None
    numpy_only = S.SubSteps(pinn, 0.02)
    numpy_only._kernels = {0.02: None}
    F0, A0, B0 = numpy_only.step_and_linearize(eta, u, 0.1)
    assert np.allclose(F, m.step(eta, u, 0.1), rtol=1e-12, atol=1e-10)
    assert np.allclose(F, F0, rtol=1e-12, atol=1e-10)
    assert np.allclose(A, A0, rtol=1e-10, atol=1e-10) and np.allclose(B, B0, rtol=1e-10, atol=1e-12)
    assert np.allclose(m.linearize(eta, u, 0.1)[0], A)
