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
