"""The open-loop data factor: the search finds a known crossing of a stand-in error curve, says
"not reached" when there is none, and on real nets is seeded and consistent with what it tried."""
import math

import numpy as np
import pytest
import torch

from pinnvs.learn.base import NominalADVSModel
from pinnvs.learn.data import PhysicsConfig, TransitionConfig, make_held_out_set, \
    make_physics_set, make_transition_set
from pinnvs.learn.datafactor import open_loop_data_factor
from pinnvs.learn.flow import PINNConfig
from pinnvs.learn.scoring import open_loop_errors

# 2 s flights are all start-up: from an offset start the range ray lands beside the plate for
# the whole flight (refused, pinnvs.measured), so these start above the AGV
TINY_D = TransitionConfig(n_flights_per_source=2, n_held_out_per_source=1, duration_s=2.0,
                          altitudes_m=(4.0,), speeds_mps=(0.5,), start_offset_max_m=0.0)
TINY_NET = PINNConfig(hidden=(8, 8), max_iter=15, chunk=5)


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    torch.set_num_threads(1)
    cache = tmp_path_factory.mktemp("pinnvs-df")
    D = make_transition_set(TINY_D, cache_dir=cache, progress=False)
    H = make_held_out_set(TINY_D, cache_dir=cache, progress=False)
    P = make_physics_set(PhysicsConfig(N_p=60), use_cache=False)
    return P, D, H


def test_finds_the_crossing_of_a_known_error_curve(sets):
    P, D, H = sets
    nominal = NominalADVSModel()
    target = open_loop_errors(nominal, H, (0.5,))["pixel_rms_px"][0]   # a real measured error
    n_true = 130
    curve = lambda n: target * math.sqrt(n_true / n)                   # falls through target at 130
    r = open_loop_data_factor(P, D, H, total=40, horizon_s=0.5, rel_tol=0.05, pinn=nominal,
                              error_at=curve)
    assert r.pinn_px == pytest.approx(target)
    assert n_true <= r.n_star <= n_true * 1.05 + 1
    assert r.K_percent == pytest.approx(100 * (r.n_star / 40 - 1))
    assert r.evaluations[:3] == [(40, curve(40)), (80, curve(80)), (160, curve(160))]
    assert r.n_cap == len(D) and r.reached and "N* =" in r.summary()


def test_not_reached_within_the_cap(sets):
    P, D, H = sets
    nominal = NominalADVSModel()
    r = open_loop_data_factor(P, D, H, total=40, n_max=200, pinn=nominal,
                              error_at=lambda n: 1e9 / n)
    assert r.n_star is None and math.isinf(r.K_percent) and not r.reached
    assert r.evaluations[-1][0] == 200 == r.n_cap
    assert "not reached within the cap" in r.summary()


def test_real_nets_are_seeded_and_consistent(sets):
    P, D, H = sets
    kw = dict(config=TINY_NET, total=40, horizon_s=0.5, n_max=160, rel_tol=0.3)
    a = open_loop_data_factor(P, D, H, **kw)
    b = open_loop_data_factor(P, D, H, **kw)
    assert a == b                                     # same seed, same factor and errors
    assert (a.n_p, a.n_r) == (20, 20) and a.evaluations[0][0] == 40
    assert all(np.isfinite(e) for _, e in a.evaluations) and np.isfinite(a.pinn_px)
    meets = [n for n, e in a.evaluations if e <= a.pinn_px]
    assert a.n_star == (min(meets) if meets else None)


def test_bad_input_is_named(sets):
    P, D, H = sets
    with pytest.raises(ValueError, match="transition pool D has"):
        open_loop_data_factor(P, D, H, total=len(D) + 2, pinn=NominalADVSModel(),
                              error_at=lambda n: 0.0)
    with pytest.raises(ValueError, match="horizon_s"):
        open_loop_data_factor(P, D, H, total=40, horizon_s=0.0, pinn=NominalADVSModel(),
                              error_at=lambda n: 0.0)
