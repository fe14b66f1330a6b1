"""The adaptive horizon (Eqs. 22-23, Remark 2) on scripted optimal-cost sequences."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pinnvs.control.mpc.horizon import BRANCHES, AdaptiveHorizon, contraction_factor


def make(**kw):
    args = dict(n_min=5, n_max=12, n_init=8, kappa_min=0.05, kappa_max=0.3)
    args.update(kw)
    return AdaptiveHorizon(**args)


def geometric(J0, kappa, K):
    """Costs whose every contraction factor is ``kappa``: J_k = J0 (1 - kappa)^k."""
    return [J0 * (1.0 - kappa) ** k for k in range(K)]


# --- Eq. 22 ---------------------------------------------------------------------------------
def test_contraction_factor_values():
    assert contraction_factor(4.0, 3.0) == pytest.approx(0.25)
    assert contraction_factor(4.0, 5.0) == pytest.approx(-0.25)    # expansion: negative
    assert contraction_factor(4.0, 0.0) == 1.0                      # reached the target
    assert contraction_factor(3.0, 3.0) == 0.0


def test_contraction_factor_at_the_equilibrium():
    assert math.isnan(contraction_factor(0.0, 0.0))
    assert contraction_factor(0.0, 1e-3) == -math.inf
    assert math.isnan(contraction_factor(float("nan"), 1.0))


def test_contraction_factor_rejects_negative_costs():
    with pytest.raises(ValueError, match="J_prev"):
        contraction_factor(-1.0, 1.0)
    with pytest.raises(ValueError, match="J_now"):
        contraction_factor(1.0, -1e-9)


# --- settings -------------------------------------------------------------------------------
@pytest.mark.parametrize("kw, match", [
    (dict(n_min=13), r"n_min .* > n_max"),
    (dict(n_min=0, n_init=5), r"n_min .* >= 1"),
    (dict(n_init=4), r"n_init = 4 outside \[n_min, n_max\] = \[5, 12\]"),
    (dict(n_init=13), r"n_init = 13 outside"),
    (dict(kappa_min=0.3), r"kappa_min = 0.3 must be < kappa_max"),
    (dict(kappa_min=0.5), r"kappa_min = 0.5 must be < kappa_max"),
    (dict(kappa_max=float("inf")), r"finite"),
])
def test_bad_settings_name_what_is_wrong(kw, match):
    with pytest.raises(ValueError, match=match):
        make(**kw)


def test_non_integer_horizon_rejected():
    with pytest.raises(TypeError, match="n_init"):
        make(n_init=8.5)


def test_negative_cost_rejected_by_update():
    h = make()
    with pytest.raises(ValueError, match="J_star"):
        h.update(-2.0)


# --- Remark 2 -------------------------------------------------------------------------------
def test_remark2_horizon_fixed_for_k1_k2_first_change_at_k3():
    h = make()
    assert h.n == 8 and math.isnan(h.kappa)
    assert h.update(100.0) == 8 and math.isnan(h.kappa)        # k = 1: T_2 = T_1
    assert h.update(50.0) == 7                                   # k = 2: kappa 0.5 -> T_3 = 7
    assert h.kappa == pytest.approx(0.5)
    a = h.history_arrays()
    assert list(a["n_used"]) == [8, 8]                           # T_1 = T_2 = n_init
    assert list(a["branch"]) == ["start", "shorten"]
    h.update(49.0)
    assert h.history[-1].n_used == 7                             # the change lands at k = 3


# --- each branch of Eq. 23 ------------------------------------------------------------------
def test_fast_contraction_shortens_to_t_min_and_holds():
    h = make()
    ns = [h.update(J) for J in geometric(1e4, 0.5, 12)]
    assert ns[:6] == [8, 7, 6, 5, 5, 5]
    a = h.history_arrays()
    assert list(a["branch"][1:4]) == ["shorten"] * 3
    assert set(a["branch"][4:]) == {"held_at_min"}
    assert np.allclose(a["kappa"][1:], 0.5)


def test_slow_contraction_lengthens_to_t_max_and_holds():
    h = make()
    ns = [h.update(J) for J in geometric(1e4, 0.01, 10)]
    assert ns == [8, 9, 10, 11, 12, 12, 12, 12, 12, 12]
    assert set(h.history_arrays()["branch"][5:]) == {"held_at_max"}


def test_expansion_lengthens():
    h = make()
    h.update(10.0)
    assert h.update(12.0) == 9 and h.kappa == pytest.approx(-0.2)
    assert h.history[-1].branch == "lengthen"


def test_contraction_inside_the_band_keeps():
    h = make()
    ns = [h.update(J) for J in geometric(1e4, 0.1, 10)]
    assert ns == [8] * 10
    assert set(h.history_arrays()["branch"][1:]) == {"keep"}


@pytest.mark.parametrize("kappa", [0.25, 0.5])
def test_kappa_exactly_on_a_bound_keeps(kappa):
    h = make(kappa_min=0.25, kappa_max=0.5)
    h.update(1.0)                      # dyadic numbers: kappa_f = 1 - J_now exactly
    assert h.update(1.0 - kappa) == 8
    assert h.kappa == kappa and h.history[-1].branch == "keep"


def test_equilibrium_keeps_then_a_push_lengthens():
    h = make()
    h.update(0.0)
    assert h.update(0.0) == 8 and math.isnan(h.kappa)
    assert h.history[-1].branch == "equilibrium"
    assert h.update(1e-6) == 9 and h.kappa == -math.inf          # pushed off the target


def test_failed_solve_keeps_and_restarts_remark2():
    h = make()
    h.update(100.0)
    assert h.update(float("nan")) == 8 and h.history[-1].branch == "failed"
    assert h.update(10.0) == 8 and h.history[-1].branch == "start"   # no predecessor
    assert h.update(1.0) == 7                                         # kappa 0.9: shorten


def test_reset_forgets():
    h = make()
    for J in geometric(1e4, 0.5, 6):
        h.update(J)
    h.reset()
    assert h.n == 8 and h.k == 0 and h.history == [] and math.isnan(h.kappa)
    assert h.update(5.0) == 8 and h.history[-1].branch == "start"


# --- against a second implementation, on random sequences -----------------------------------
def reference_rule(costs, n_min, n_max, n_init, kmin, kmax):
    """Eq. 23 read directly off the paper, with the chapter's decisions for the gaps."""
    T, out = n_init, []
    for k in range(len(costs)):
        if k >= 1:
            kf = (costs[k - 1] - costs[k]) / costs[k - 1]
            if kf > kmax and T > n_min:
                T -= 1
            elif kf < kmin and T < n_max:
                T += 1
        out.append(T)
    return out


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(1e-3, 1e3), min_size=1, max_size=60),
       st.integers(1, 10), st.integers(0, 10), st.data())
def test_bounds_never_left_and_rule_matches_reference(costs, n_min, width, data):
    n_max = n_min + width
    n_init = data.draw(st.integers(n_min, n_max))
    kmin = data.draw(st.floats(-1.0, 0.9))
    kmax = data.draw(st.floats(kmin + 1e-3, 1.0))
    h = AdaptiveHorizon(n_min, n_max, n_init, kmin, kmax)
    ns = [h.update(J) for J in costs]
    assert ns == reference_rule(costs, n_min, n_max, n_init, kmin, kmax)
    a = h.history_arrays()
    assert np.all((a["n_used"] >= n_min) & (a["n_used"] <= n_max))
    assert np.all(np.abs(np.diff(np.r_[n_init, a["n_next"]])) <= 1)
    assert np.array_equal(a["n_used"][1:], a["n_next"][:-1])
    assert set(a["branch"]) <= set(BRANCHES)
    if len(costs) >= 2:                                  # Remark 2: T_2 = T_1
        assert a["n_used"][0] == a["n_used"][1] == n_init
