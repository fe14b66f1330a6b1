"""Estimator and AGV-odometry noise of the simulator: white and Gauss-Markov errors.

The statistics are recovered from long seeded sequences: stationary standard deviations within
5 % and lag-1 autocorrelations within 0.03 of ``exp(-dt / tau)`` (several standard errors
wide, and far from what a white or a wrongly discretised process would give).
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from pinnvs.sim.plant import (EstimatorNoise, Plant, TargetOdometryNoise, gauss_markov_step,
                              target_odometry_rng)
from pinnvs.sim.runner import LOG_COLUMNS, fly

TARGET = ["tx", "ty", "tz", "tvx", "tvy"]
OTHER = [c for c in LOG_COLUMNS if c not in TARGET]


def _bits(df: pd.DataFrame) -> np.ndarray:
    """A log's values as their bit patterns (bit-identical, -0.0 and NaN payloads included)."""
    return np.ascontiguousarray(df.to_numpy(dtype=float)).view(np.uint64)


def _lag1(e: np.ndarray) -> np.ndarray:
    """Lag-1 autocorrelation of each column of a zero-mean sequence (n, k)."""
    return (e[1:] * e[:-1]).sum(axis=0) / (e * e).sum(axis=0)


def _rotvec(q_true: np.ndarray, q_meas: np.ndarray) -> np.ndarray:
    """Body rotation vectors ``delta`` with ``q_meas = q_true (x) exp(delta / 2)``, (n, 3) [rad]."""
    w1, v1 = q_true[:, :1], q_true[:, 1:]
    w2, v2 = q_meas[:, :1], q_meas[:, 1:]
    dw = w1 * w2 + (v1 * v2).sum(axis=1, keepdims=True)         # conj(q_true) (x) q_meas
    dv = w1 * v2 - w2 * v1 - np.cross(v1, v2)
    dv *= np.sign(dw)
    s = np.linalg.norm(dv, axis=1, keepdims=True)
    ang = 2.0 * np.arctan2(s, np.abs(dw))
    return np.where(s > 0, dv / np.where(s > 0, s, 1.0) * ang, 0.0)


# -- the process itself -------------------------------------------------------------------------
def test_gauss_markov_step_closed_form():
    n = np.array([0.3, -1.2, 2.0])
    assert np.array_equal(gauss_markov_step(None, n, 0.5, 0.1, 1.0), 0.5 * n)   # stationary start
    e = np.array([0.1, 0.2, -0.3])
    assert np.array_equal(gauss_markov_step(e, n, 0.5, 0.0, 1.0), e)        # no time: no change
    assert np.allclose(gauss_markov_step(e, n, 0.5, 1e3, 1.0), 0.5 * n)     # forgets its past
    phi = math.exp(-0.25)
    assert np.allclose(gauss_markov_step(e, n, 0.5, 0.5, 2.0),
                       phi * e + math.sqrt(1 - phi ** 2) * 0.5 * n, rtol=1e-15, atol=0)


# -- the estimator --------------------------------------------------------------------------------
def _hover_errors(en: EstimatorNoise, holds_s, seed: int = 11):
    """Estimator errors of a hovering plant measured after each hold of ``holds_s`` [s]:
    position, velocity, attitude (rotation vector), rate (n, 3) each, range (n,)."""
    plant = Plant(estimator_noise=en, seed=seed)
    d, T = plant.data, plant.params.hover_thrust_N
    n = len(holds_s)
    p, v, w = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    q, qt, r = np.empty((n, 4)), np.empty((n, 4)), np.empty(n)
    for i, h in enumerate(holds_s):
        plant.step_n(T, 0.0, 0.0, 0.0, int(round(h * plant.physics_hz)))
        m = plant.measure()
        p[i], v[i], w[i] = m.p_world - d.qpos[0:3], m.v_world - d.qvel[0:3], m.w_body - d.qvel[3:6]
        q[i], qt[i] = m.q_wb, d.qpos[3:7]
        r[i] = m.range_m - d.sensor("range").data[0]
    plant.close()
    return p, v, _rotvec(qt, q), w, r


def test_correlated_estimator_errors_are_gauss_markov_at_the_plant_time():
    tau = 0.05
    en = EstimatorNoise(sigma_p_m=0.05, sigma_v_mps=0.1, sigma_att_rad=0.01,
                        sigma_w_radps=0.02, sigma_range_m=0.03, correlation_s=tau)
    holds = np.tile([0.01, 0.03], 20000)           # uneven times between measure() calls [s]
    p, v, att, w, r = _hover_errors(en, holds)
    for e, sigma in ((p, 0.05), (v, 0.1), (att, 0.01)):
        assert np.allclose(e.std(axis=0), sigma, rtol=0.05), (e.std(axis=0), sigma)
        # pairs (k, k + 1) a short (0.01 s) or a long (0.03 s) hold apart: phi = exp(-dt / tau)
        for first, dt in ((0, 0.03), (1, 0.01)):   # holds[k + 1] is the interval k -> k + 1
            a, b = e[first:-1:2], e[first + 1::2]
            m = min(len(a), len(b))
            rho = (a[:m] * b[:m]).sum(axis=0) / (a[:m] ** 2).sum(axis=0)
            assert np.allclose(rho, math.exp(-dt / tau), atol=0.03), (rho, dt)
    # the gyro and the rangefinder stay white
    assert np.allclose(w.std(axis=0), 0.02, rtol=0.05)
    assert np.all(np.abs(_lag1(w)) < 0.05)
    assert abs(r.std() / 0.03 - 1) < 0.05 and abs(_lag1(r[:, None])[0]) < 0.05


def test_correlated_estimator_starts_stationary():
    """The first measurement's errors are stationary draws: those of the white estimator of the
    same magnitudes (same stream, same order); the next ones are not."""
    kw = dict(sigma_p_m=0.05, sigma_v_mps=0.1, sigma_att_rad=0.01, sigma_w_radps=0.02,
              sigma_range_m=0.03)
    white = Plant(estimator_noise=EstimatorNoise(**kw), seed=9)
    gm = Plant(estimator_noise=EstimatorNoise(**kw, correlation_s=0.5), seed=9)
    a, b = white.measure(), gm.measure()
    for f in ("p_world", "v_world", "q_wb", "w_body"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert a.range_m == b.range_m
    for p in (white, gm):
        p.step_n(p.params.hover_thrust_N, 0.0, 0.0, 0.0, 10)
    a, b = white.measure(), gm.measure()
    assert not np.allclose(a.p_world, b.p_world)
    assert np.array_equal(a.w_body, b.w_body)      # the gyro's white draws: the same stream


def test_white_estimator_errors_are_white_and_unchanged():
    en = EstimatorNoise(sigma_p_m=0.05, sigma_v_mps=0.1, sigma_att_rad=0.01,
                        sigma_w_radps=0.02, sigma_range_m=0.03)
    plant = Plant(estimator_noise=en, seed=4)
    P = np.array([plant.measure().p_world for _ in range(20000)]) - [0.0, 0.0, 4.0]
    assert np.allclose(P.std(axis=0), 0.05, rtol=0.05)
    assert np.all(np.abs(_lag1(P)) < 0.05)
    # the white draws as they always were: p, v, w, attitude, range from the estimator's stream
    plant = Plant(estimator_noise=en, seed=4)
    g = np.random.default_rng([4, 0x45535449])
    for _ in range(3):
        m, d = plant.measure(), plant.data
        assert np.array_equal(m.p_world, d.qpos[0:3] + g.normal(0.0, 0.05, 3))
        assert np.array_equal(m.v_world, d.qvel[0:3] + g.normal(0.0, 0.1, 3))
        assert np.array_equal(m.w_body, d.qvel[3:6] + g.normal(0.0, 0.02, 3))
        g.normal(0.0, 0.01, 3)                                          # the attitude's draw
        assert m.range_m == d.sensor("range").data[0] + float(g.normal(0.0, 0.03))
    plant.close()


def test_correlated_estimator_is_seeded_and_restarts_on_reset():
    en = EstimatorNoise.ekf_like()
    assert en.correlation_s == 0.5 and en.sigma_p_m == EstimatorNoise.typical().sigma_p_m

    def run(seed):
        plant = Plant(estimator_noise=en, seed=seed)
        out = []
        for _ in range(2):
            plant.reset()
            seq = []
            for _ in range(20):
                plant.step_n(plant.params.hover_thrust_N, 0.0, 0.0, 0.0, 10)
                m = plant.measure()
                seq.append(np.concatenate([m.p_world, m.v_world, m.q_wb, m.w_body]))
            out.append(np.array(seq))
        plant.close()
        return out

    a1, a2 = run(3)
    assert np.array_equal(a1, a2)                       # reset: the same errors again
    assert np.array_equal(a1, run(3)[0])
    assert not np.allclose(a1, run(4)[0])


# -- the AGV odometry -----------------------------------------------------------------------------
def test_target_odometry_errors_white_and_gauss_markov():
    sig = np.array([0.04] * 3 + [0.1] * 2)
    t = np.arange(40000) * 0.02
    e = TargetOdometryNoise(sigma_p_m=0.04, sigma_v_mps=0.1).errors(t, np.random.default_rng(1))
    assert np.allclose(e.std(axis=0), sig, rtol=0.05)
    assert np.all(np.abs(_lag1(e)) < 0.05)
    tau = 0.1
    e = TargetOdometryNoise(0.04, 0.1, correlation_s=tau).errors(t, np.random.default_rng(1))
    assert np.allclose(e.std(axis=0), sig, rtol=0.05)
    assert np.allclose(_lag1(e), math.exp(-0.02 / tau), atol=0.03)
    # a shorter log gets the first rows of a longer one's errors
    e_short = TargetOdometryNoise(0.04, 0.1, tau).errors(t[:50], np.random.default_rng(1))
    assert np.array_equal(e_short, e[:50])
    with pytest.raises(ValueError, match="increasing"):
        TargetOdometryNoise(0.04).errors([0.0, 0.02, 0.01], np.random.default_rng(0))


@pytest.mark.parametrize("tn", [TargetOdometryNoise(sigma_p_m=0.03, sigma_v_mps=0.05),
                                TargetOdometryNoise(0.03, 0.05, correlation_s=0.5)])
def test_target_noise_leaves_the_flight_unchanged(tn):
    kw = dict(duration_s=2.0, seed=6, estimator_noise=EstimatorNoise.ekf_like())
    clean = fly(**kw).data
    noisy = fly(**kw, target_noise=tn).data
    # the controller never sees it: every other column bit for bit
    pd.testing.assert_frame_equal(noisy[OTHER], clean[OTHER], check_exact=True)
    assert np.array_equal(_bits(noisy[OTHER]), _bits(clean[OTHER]))
    # the target columns: the exact ones plus the errors of the seed's own stream
    e = tn.errors(clean["t"].to_numpy(), target_odometry_rng(6))
    assert np.array_equal(noisy[TARGET].to_numpy(), clean[TARGET].to_numpy() + e)
    assert np.all(np.abs(e) > 0)
    assert np.array_equal(fly(**kw, target_noise=tn).data.to_numpy(), noisy.to_numpy())
    other_seed = fly(**{**kw, "seed": 7}, target_noise=tn).data
    d_other = other_seed[TARGET].to_numpy() - fly(**{**kw, "seed": 7}).data[TARGET].to_numpy()
    assert not np.allclose(d_other, e)


def test_white_correlation_zero_is_the_white_estimator_and_switching_off_is_exact():
    kw = dict(duration_s=1.5, seed=2)
    white = dict(sigma_p_m=0.03, sigma_v_mps=0.02, sigma_att_rad=0.004, sigma_w_radps=0.006,
                 sigma_range_m=0.01)
    a = fly(**kw, estimator_noise=EstimatorNoise(**white)).data
    b = fly(**kw, estimator_noise=EstimatorNoise(**white, correlation_s=0.0)).data
    c = fly(**kw, estimator_noise=EstimatorNoise(**white, correlation_s=0.5)).data
    assert np.array_equal(_bits(a), _bits(b))
    assert not np.allclose(a[["x", "y"]], c[["x", "y"]])
    # noise objects that add nothing: the exact flight
    base = fly(**kw).data
    for kw_off in (dict(target_noise=TargetOdometryNoise()),
                   dict(target_noise=TargetOdometryNoise(correlation_s=1.0)),
                   dict(estimator_noise=EstimatorNoise(correlation_s=1.0))):
        assert np.array_equal(_bits(fly(**kw, **kw_off).data), _bits(base))


@pytest.mark.parametrize("cls,field", [(EstimatorNoise, "sigma_att_rad"),
                                       (EstimatorNoise, "correlation_s"),
                                       (TargetOdometryNoise, "sigma_p_m"),
                                       (TargetOdometryNoise, "sigma_v_mps"),
                                       (TargetOdometryNoise, "correlation_s")])
@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf, "0.1"])
def test_bad_noise_values_name_the_field(cls, field, bad):
    with pytest.raises(ValueError, match=f"{cls.__name__}.{field}"):
        cls(**{field: bad})


def test_fly_rejects_a_wrong_target_noise():
    with pytest.raises(TypeError, match="TargetOdometryNoise"):
        fly(duration_s=0.1, target_noise={"sigma_p_m": 0.02})
