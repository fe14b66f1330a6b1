"""The data sets P (Eq. 16) and D (Eq. 18): envelope, sizes, seeds, cache, f_p, pairs, no truth."""
import numpy as np
import pytest

from pinnvs.augmented import advs_derivative
from pinnvs.frames import R_BODY_CAM_NOMINAL, euler_to_rotmat
from pinnvs.learn import cache as dcache
from pinnvs.learn.data import (Envelope, ParameterSpread, PhysicsConfig, TransitionConfig,
                               flight_logs, flight_plan, fly_flight, make_held_out_set,
                               make_physics_set, make_transition_set, skewed_sizes,
                               transitions_from_log)
from pinnvs.measured import marker_height_m
from pinnvs.params import CAMERA

# 2 s flights are all start-up: from an offset start the range ray lands beside the plate for
# the whole flight (refused, pinnvs.measured), so these start above the AGV
TINY_D = TransitionConfig(n_flights_per_source=2, n_held_out_per_source=1, duration_s=2.0,
                          altitudes_m=(4.0,), speeds_mps=(0.5,), start_offset_max_m=0.0)


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("pinnvs-data")


@pytest.fixture(scope="module")
def D(cache_dir):
    return make_transition_set(TINY_D, cache_dir=cache_dir, progress=False)


def test_physics_points_inside_the_image_and_the_envelope():
    env = Envelope()
    cfg = PhysicsConfig(N_p=600, T_max_s=0.05, envelope=env, seed=3)
    P = make_physics_set(cfg, use_cache=False)
    lay = P.layout
    r = P.eta[:, lay.r]
    m = env.image_margin_px
    assert np.all(np.abs(r[:, 0::2]) < CAMERA.width_px / 2 - m)
    assert np.all(np.abs(r[:, 1::2]) < CAMERA.height_px / 2 - m)
    assert np.all((P.eta[:, 0] >= env.h_m[0]) & (P.eta[:, 0] <= env.h_m[1]))
    assert np.all(np.abs(P.eta[:, 1]) <= env.v_z_max_mps)
    eul = P.eta[:, lay.euler]
    assert np.all(np.hypot(eul[:, 0], eul[:, 1]) <= env.tilt_max_rad)
    rates = P.eta[:, lay.euler_rates]
    assert np.all(np.abs(rates[:, :2]) <= env.rate_rp_max_radps)
    assert np.all(np.abs(rates[:, 2]) <= env.rate_yaw_max_radps)
    assert np.all((P.T_s > 0) & (P.T_s <= 0.05))
    mg = 1.5 * 9.8
    assert np.all(np.abs(P.u[:, 0] / mg - 1) <= env.thrust_frac)
    assert np.all(np.hypot(P.u[:, 1], P.u[:, 2]) <= env.u_xy_max_N)
    assert np.all(np.abs(P.u[:, 3:5]) <= env.moment_xy_max_Nm)
    inside = env.contains(P.eta, P.u)
    assert all(v.all() for v in inside.values())
    # the corners are a 0.5 m square seen from the pose: its apparent size and the attitude
    # give back the height (an independent reconstruction)
    for k in range(0, 600, 37):
        R_wc = euler_to_rotmat(*eul[k]) @ R_BODY_CAM_NOMINAL
        h = marker_height_m(r[k].reshape(4, 2), R_wc, CAMERA.f_px, CAMERA.marker_size_m)
        assert h == pytest.approx(P.eta[k, 0], rel=1e-9)
    # the envelope is used, not a corner of it: heights and pixels spread over it
    assert P.eta[:, 0].min() < 1.0 and P.eta[:, 0].max() > 5.5
    assert np.abs(r[:, 0::2]).max() > 0.8 * (CAMERA.width_px / 2)


def test_physics_target_and_groups():
    cfg = PhysicsConfig(N_p=300, spread=ParameterSpread(n_groups=3), seed=1)
    P = make_physics_set(cfg, use_cache=False)
    assert len(P.physics) == 3 and set(np.unique(P.group)) == {0, 1, 2}
    f_px = [m.f_px for m in P.physics]
    assert all(0.3 * CAMERA.f_px <= f <= 1.7 * CAMERA.f_px for f in f_px) and len(set(f_px)) == 3
    f = P.vector_field()
    for k, m in enumerate(P.physics):
        i = np.flatnonzero(P.group == k)[:5]
        ref = advs_derivative(P.eta[i], P.u[i], model="paper", params=m.params, f_px=m.f_px)
        np.testing.assert_allclose(f[i], ref, rtol=1e-12)
    torch = pytest.importorskip("torch")
    ft = P.vector_field(torch.tensor(P.eta), torch.tensor(P.u))
    np.testing.assert_allclose(ft.numpy(), f, rtol=1e-10, atol=1e-10)


def test_paper_f_p_statistics():
    cfg = PhysicsConfig(N_p=2000, paper_f_p=True, seed=5)
    P = make_physics_set(cfg, use_cache=False)
    assert P.f_p.shape == (2000, 24)
    assert abs(P.f_p.mean()) < 4.0 / np.sqrt(P.f_p.size)
    assert P.f_p.std() == pytest.approx(1.0, abs=0.02)
    assert np.all(np.abs(P.f_p.mean(axis=0)) < 4.0 / np.sqrt(2000))
    # independent of the state: no correlation with the height or the pixels
    assert abs(np.corrcoef(P.f_p[:, 3], P.eta[:, 0])[0, 1]) < 0.1
    np.testing.assert_allclose(P.vector_field() - P.vector_field(with_f_p=False), P.f_p)
    # off by default; the states are the same draws either way
    P0 = make_physics_set(cfg.replace(paper_f_p=False), use_cache=False)
    assert P0.f_p is None and np.array_equal(P0.eta, P.eta)


def test_sizes_from_skewness_and_bad_configs():
    assert skewed_sizes(4000, 1.0) == (2000, 2000)
    assert skewed_sizes(4000, 1 / 32) == (3879, 121)
    assert sum(skewed_sizes(4000, 1 / 8)) == 4000
    for eps in (0.0, -0.5, 1.5, float("nan")):
        with pytest.raises(ValueError, match="epsilon"):
            skewed_sizes(4000, eps)
    with pytest.raises(ValueError, match="N_p \\+ N_r"):
        skewed_sizes(0, 1.0)
    with pytest.raises(ValueError, match="T_max_s"):
        PhysicsConfig(T_max_s=0.0)
    with pytest.raises(ValueError, match="N_p"):
        PhysicsConfig(N_p=0)
    with pytest.raises(ValueError, match="N_r = 0"):
        TransitionConfig(n_flights_per_source=0, n_held_out_per_source=0)
    with pytest.raises(ValueError, match="steps"):
        TransitionConfig(steps=(0,))
    with pytest.raises(ValueError, match="gazebo_fraction"):
        TransitionConfig(gazebo_fraction=1.5)


def test_same_seed_same_sets(D, tmp_path):
    a = make_physics_set(PhysicsConfig(N_p=200, seed=7), use_cache=False)
    b = make_physics_set(PhysicsConfig(N_p=200, seed=7), use_cache=False)
    c = make_physics_set(PhysicsConfig(N_p=200, seed=8), use_cache=False)
    assert np.array_equal(a.eta, b.eta) and np.array_equal(a.u, b.u)
    assert np.array_equal(a.T_s, b.T_s) and not np.array_equal(a.eta, c.eta)
    one = TransitionConfig(n_flights_per_source=1, n_held_out_per_source=0, duration_s=1.0)
    d1 = make_transition_set(one, use_cache=False, progress=False)
    d2 = make_transition_set(one, use_cache=False, progress=False)
    assert np.array_equal(d1.eta, d2.eta) and np.array_equal(d1.eta_next, d2.eta_next)


def test_cache_reuses_and_refuses_stale(tmp_path):
    cfg = PhysicsConfig(N_p=100, seed=2)
    P1 = make_physics_set(cfg, cache_dir=tmp_path)
    files = list(tmp_path.glob("P-*.parquet"))
    assert len(files) == 1
    mtime = files[0].stat().st_mtime_ns
    P2 = make_physics_set(cfg, cache_dir=tmp_path)
    assert files[0].stat().st_mtime_ns == mtime and np.array_equal(P1.eta, P2.eta)
    calls = []

    def build():
        calls.append(1)
        return {"x": np.arange(3.0)}
    cols, hit = dcache.cached("P", cfg, build, tmp_path)
    assert hit and not calls and np.array_equal(cols["eta.h"], P1.eta[:, 0])
    # another config, another code: not reused
    _, hit = dcache.cached("P", cfg.replace(seed=3), build, tmp_path)
    assert not hit and len(calls) == 1
    _, hit = dcache.cached("P", cfg, build, tmp_path, code="other code")
    assert not hit and len(calls) == 2
    # a stored file made by other code is refused by name
    path = dcache.cache_path("P", cfg, tmp_path)
    with pytest.raises(dcache.StaleCacheError, match="code_hash"):
        dcache.load_table(path, {"code_hash": "other code"})
    # a stale file under the key's name (here: other config written there) is rebuilt
    dcache.save_table(path, {"x": np.zeros(2)}, {"kind": "P", "config": {}, "code_hash": "?"})
    P3 = make_physics_set(cfg, cache_dir=tmp_path)
    assert np.array_equal(P3.eta, P1.eta)
    assert not list(tmp_path.glob("*.tmp"))


def test_pairs_are_consecutive_valid_samples(D, cache_dir):
    assert len(D) > 200
    assert set(D.source) == {"gazebo", "real"}
    assert np.allclose(D.T_s, 0.02)
    assert np.isfinite(D.eta).all() and np.isfinite(D.eta_next).all()
    nxt = (D.flight[1:] == D.flight[:-1]) & (D.j[1:] == D.j[:-1] + 1)
    assert nxt.sum() > 0.8 * len(D)
    assert np.array_equal(D.eta_next[:-1][nxt], D.eta[1:][nxt])
    # held-out flights are never in the pool
    H = make_held_out_set(TINY_D, cache_dir=cache_dir, progress=False)
    assert len(H) > 0 and not set(H.flight) & set(D.flight)
    assert all(D.flights[i].held_out for i in set(H.flight))
    # windows for open-loop checks
    eta, u, dt, fl = D.windows(5)
    assert eta.shape[1:] == (6, 24) and u.shape[1:] == (5, 6) and dt == pytest.approx(0.02)
    # subsets and splits
    n_g = int(np.sum(D.source == "gazebo"))
    s = D.subset(100, seed=1, gazebo_fraction=0.3)
    assert len(s) == 100 and np.sum(s.source == "gazebo") == 30
    with pytest.raises(ValueError, match="Gazebo"):
        D.subset(n_g + 1, gazebo_fraction=1.0)
    a, b = D.split_by_flight(0.5, seed=0)
    assert len(a) + len(b) == len(D) and not set(a.flight) & set(b.flight)


def test_no_truth_crosses_into_D():
    cfg = TransitionConfig(n_flights_per_source=1, n_held_out_per_source=0, duration_s=1.5)
    spec = [s for s in flight_plan(cfg) if s.source == "real"][0]
    log = fly_flight(spec, cfg)
    log_t = fly_flight(spec, cfg, truth=True)
    # the truth differs from the estimate (EKF-like errors) ...
    assert not np.allclose(log_t.truth.p_world, log_t.p_world, atol=1e-4)
    a = transitions_from_log(log)
    b = transitions_from_log(log_t)
    for k in a:                      # ... and D is the same with or without it
        assert np.array_equal(a[k], b[k])


def test_flight_logs_are_cached_beside_D(D, cache_dir):
    logs = flight_logs(TINY_D, held_out=True, cache_dir=cache_dir)
    assert [s.held_out for s, _ in logs] == [True, True]
    spec, log = logs[0]
    assert spec.trajectory == "lemniscate" and spec.radius_m == 1.0 and spec.speed_mps == 0.5
    assert log.meta["effects"] == "hidden" and not hasattr(log, "truth")


def test_cached_arrays_are_writable(tmp_path):
    cfg = PhysicsConfig(N_p=50, seed=4)
    make_physics_set(cfg, cache_dir=tmp_path)
    P = make_physics_set(cfg, cache_dir=tmp_path)        # from the cache
    for a in (P.T_s, P.eta, P.u, P.group):
        assert a.flags.writeable
