"""The rigid body behind Eq. 4, multi-step rollouts and regime binning, on logs made here."""
import numpy as np
import pytest

from pinnvs.diagnose import NominalModel, error_by_regime, prepare, residuals, rollout_errors
from pinnvs.diagnose.compare import rms
from pinnvs.frames import euler_to_rotmat, quat_multiply, quat_normalize, quat_to_rotmat
from pinnvs.logs import FlightLog
from pinnvs.nominal import (auxiliary_from_thrust, nominal_accelerations,
                            rigid_body_accelerations)
from pinnvs.params import TABLE_I

M, G, J = 1.5, 9.8, np.array([0.015, 0.015, 0.03])


def test_rigid_body_matches_eq4_at_small_angles():
    rng = np.random.default_rng(0)
    for _ in range(20):
        phi, theta, psi = rng.uniform(-1e-3, 1e-3, 2).tolist() + [rng.uniform(-np.pi, np.pi)]
        rates = rng.uniform(-1e-3, 1e-3, 3)
        T, Mb = rng.uniform(10, 20), rng.normal(0, 0.05, 3)
        a, wd = rigid_body_accelerations(euler_to_rotmat(phi, theta, psi), T, Mb, rates)
        u = list(auxiliary_from_thrust(T, phi, theta, psi)) + list(Mb)
        ref = np.array(nominal_accelerations(rates, u, TABLE_I))
        np.testing.assert_allclose(a, ref[:3], atol=1e-12)
        # Euler rates = body rates up to O(angle x rate) at small angles
        np.testing.assert_allclose(wd, ref[3:], atol=1e-5)


def test_zero_moments_conserve_angular_momentum_and_energy():
    Jz = np.array([0.01, 0.02, 0.03])               # asymmetric: the coupling is at work
    w = np.array([1.0, 0.3, -0.7])
    L0, E0 = np.linalg.norm(Jz * w), w @ (Jz * w)
    dt = 1e-3
    for _ in range(2000):                          # 2 s of RK4 on Euler's equation
        f = lambda x: rigid_body_accelerations(np.eye(3), 0.0, np.zeros(3), x, 1.0, Jz)[1]
        k1 = f(w); k2 = f(w + dt / 2 * k1); k3 = f(w + dt / 2 * k2); k4 = f(w + dt * k3)
        w = w + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert np.linalg.norm(Jz * w) == pytest.approx(L0, rel=1e-9)
    assert w @ (Jz * w) == pytest.approx(E0, rel=1e-9)
    assert not np.allclose(w, [1.0, 0.3, -0.7])    # it did move


def rigid_body_log(k_drag=0.0, rate_hz=50.0, duration_s=20.0, sub=20):
    """A log of the rigid body itself (fine Euler-Rodrigues steps, commands held per row):
    smooth thrust and moment commands, optional rotor drag ``-k R diag(1,1,0) R^T v``."""
    dt = 1.0 / rate_hz
    n = int(duration_s * rate_hz)
    p, v, q, w = np.array([0, 0, 4.0]), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3)
    rows = []
    for k in range(n):
        t = k * dt
        R = quat_to_rotmat(q)
        att = np.array([0.15 * np.sin(0.9 * t), 0.12 * np.sin(1.3 * t + 1), 0.0])
        from pinnvs.frames import rotmat_to_euler
        e = rotmat_to_euler(R)
        Mb = J * (-25 * (e - att) - 8 * w)            # a stabilising attitude loop
        T = M * G / max(R[2, 2], 0.5) + 0.8 * np.sin(2.1 * t) - 2.0 * v[2]
        rows.append([t, *p, *v, *q, *w, T, *Mb])
        h = dt / sub
        for _ in range(sub):
            R = quat_to_rotmat(q)
            a, wd = rigid_body_accelerations(R, T, Mb, w, M, J, G)
            a = a - k_drag * (R @ (np.array([1.0, 1.0, 0.0]) * (R.T @ v))) / M
            p = p + v * h + 0.5 * a * h * h
            v = v + a * h
            wm = w + 0.5 * wd * h
            ang = np.linalg.norm(wm) * h
            ax = wm / max(np.linalg.norm(wm), 1e-12)
            q = quat_normalize(quat_multiply(q, np.r_[np.cos(ang / 2), ax * np.sin(ang / 2)]))
            w = w + wd * h
    import pandas as pd
    cols = ["t", "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
            "thrust", "mx", "my", "mz"]
    return FlightLog(pd.DataFrame(rows, columns=cols),
                     {"mass": M, "inertia": J.tolist(), "g": G, "dt": dt})


@pytest.fixture(scope="module")
def clean_log():
    return rigid_body_log()


@pytest.fixture(scope="module")
def drag_log():
    return rigid_body_log(k_drag=0.6)


def test_nominal_model_has_no_residual_on_its_own_log(clean_log):
    ld = prepare(clean_log)
    res = residuals(ld, NominalModel())
    assert rms(res["accel_world"]) < 0.02 * ld.floor["accel_world"].max() + 1e-3
    assert rms(res["alpha_body"]) < 1e-3
    ro = rollout_errors(clean_log, ld, NominalModel(), horizons_s=(0.1, 0.5))
    assert list(ro["horizon [s]"]) == pytest.approx([0.1, 0.5])
    # what remains is the rollout's own 20 ms integration error
    assert (ro["position [m]"] < [2e-4, 4e-3]).all() and (ro["attitude [deg]"] < 0.02).all(), ro


def test_rollout_errors_grow_with_horizon_under_missing_drag(drag_log, clean_log):
    ld = prepare(drag_log)
    ro = rollout_errors(drag_log, ld, NominalModel(), horizons_s=(0.1, 0.5))
    pos = ro["position [m]"].to_numpy()
    clean = rollout_errors(clean_log, prepare(clean_log), NominalModel(), horizons_s=(0.5,))
    assert pos[1] > 5 * pos[0]                         # drift ~ H^2 under a missing force
    assert pos[1] > 20 * clean["position [m]"].iloc[0]


def test_regime_binning_points_at_body_velocity_for_drag(drag_log):
    ld = prepare(drag_log)
    df = error_by_regime(ld, NominalModel())
    acc = df[df["channel"] == "accel_world"].reset_index(drop=True)
    top = acc.loc[0, "variable"]
    assert top in ("speed [m/s]", "v_body_x [m/s]", "v_body_y [m/s]"), acc.head()
    alt = acc[acc["variable"] == "altitude [m]"]["trend"]
    assert alt.empty or alt.iloc[0] < acc.loc[0, "trend"]
