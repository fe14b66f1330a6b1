"""Synthetic physics and transition sets with a *known* truth: for tests, benchmarks and checks.

The sets are :mod:`pinnvs.learn.data`'s ``PhysicsSet`` / ``TransitionSet`` (their ``config`` a
dict saying how they were made), but their "truth" is a vector field we write down: the nominal
ADVS model (:func:`pinnvs.augmented.advs_derivative`) plus a known residual
(:class:`LinearDrag`: every velocity-like state decays at a stated rate). A learned model fitted
on them can be judged against that truth exactly, which the simulator's flights cannot offer.

States are drawn over a small envelope of the tracking task (:class:`Envelope`): height
1-6 m, a square marker's four corners inside the image, pixel rates of a vehicle moving up to
about 1 m/s, small attitudes; inputs around hover.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..augmented import StateLayout, advs_derivative
from ..params import CAMERA, TABLE_I
from ..symbolic import rk4
from .base import NominalADVSModel
from .data import PhysicsSet, TransitionSet

__all__ = ["Envelope", "LinearDrag", "sample_states", "sample_inputs", "physics_set", "transition_set", "truth_rate"]


@dataclass(frozen=True)
class Envelope:
    """Ranges the synthetic states and inputs are drawn from (uniform).

    Attributes:
        h_m: height [m]; h_dot_mps: climb rate [m/s]; centre_px: marker centre, each axis [px];
        v_mps: horizontal speed (sets the pixel rates ``f v / h``) [m/s]; tilt_rad: roll and
        pitch; yaw_rad: yaw; rate_radps: Euler rates [rad/s]; thrust_frac: ``u_z / (m g) - 1``;
        u_xy_N: horizontal auxiliary inputs [N]; moment_Nm: body moments [N m].
    """

    h_m: tuple = (1.0, 6.0)
    h_dot_mps: float = 0.5
    centre_px: float = 80.0
    v_mps: float = 1.0
    tilt_rad: float = 0.15
    yaw_rad: float = 0.3
    rate_radps: float = 0.5
    thrust_frac: float = 0.15
    u_xy_N: float = 2.0
    moment_Nm: float = 0.02


@dataclass(frozen=True)
class LinearDrag:
    """A known residual: ``h_dd -= k h_dot``, ``r_dd -= k r_dot``, ``euler_dd -= k_rot rates``
    [1/s] (a linear drag on every velocity-like state of the ADVS model)."""

    k_per_s: float = 0.6
    k_rot_per_s: float = 0.6

    def rate(self, eta, n_points: int = 4):
        """The residual's contribution to ``eta_dot`` (NumPy or torch ``(..., 4n+8)``)."""
        lay = StateLayout(n_points)
        d = 0.0 * eta
        d[..., lay.h_dot] = -self.k_per_s * eta[..., lay.h_dot]
        d[..., lay.r_dot] = -self.k_per_s * eta[..., lay.r_dot]
        d[..., lay.euler_rates] = -self.k_rot_per_s * eta[..., lay.euler_rates]
        return d


def truth_rate(eta, u, drag: LinearDrag | None, model: str = "paper", n_points: int = 4,
               params=TABLE_I, f_px: float = CAMERA.f_px):
    """The synthetic truth ``f_N(eta, u) + drag(eta)`` (NumPy)."""
    f = advs_derivative(eta, u, model=model, n_points=n_points, params=params, f_px=f_px)
    return f if drag is None else f + drag.rate(eta, n_points)


def sample_states(n: int, rng: np.random.Generator, env: Envelope = Envelope(),
                  n_points: int = 4, f_px: float = CAMERA.f_px,
                  marker_m: float = CAMERA.marker_size_m) -> np.ndarray:
    """``(n, 4n+8)`` states over ``env``: a square marker's corners around a drawn centre."""
    lay = StateLayout(n_points)
    eta = np.zeros((n, lay.size))
    h = rng.uniform(*env.h_m, n)
    eta[:, lay.h] = h
    eta[:, lay.h_dot] = rng.uniform(-env.h_dot_mps, env.h_dot_mps, n)
    c = rng.uniform(-env.centre_px, env.centre_px, (n, 2))
    half = 0.5 * f_px * marker_m / h
    offs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]] * ((n_points + 3) // 4))[:n_points]
    pix = c[:, None, :] + half[:, None, None] * offs[None]
    eta[:, lay.r] = pix.reshape(n, -1)
    v = rng.uniform(-env.v_mps, env.v_mps, (n, 2)) * f_px / h[:, None]
    eta[:, lay.r_dot] = np.tile(v, n_points) + rng.normal(0, 1.0, (n, 2 * n_points))
    eta[:, lay.euler] = np.column_stack([rng.uniform(-env.tilt_rad, env.tilt_rad, (n, 2)),
                                         rng.uniform(-env.yaw_rad, env.yaw_rad, n)])
    eta[:, lay.euler_rates] = rng.uniform(-env.rate_radps, env.rate_radps, (n, 3))
    return eta


def sample_inputs(n: int, rng: np.random.Generator, env: Envelope = Envelope(),
                  params=TABLE_I) -> np.ndarray:
    """``(n, 6)`` inputs ``[u_z, u_x, u_y, u_phi, u_theta, u_psi]`` around hover."""
    mg = params.mass_kg * params.g_mps2
    return np.column_stack([mg * (1 + rng.uniform(-env.thrust_frac, env.thrust_frac, n)),
                            rng.uniform(-env.u_xy_N, env.u_xy_N, (n, 2)),
                            rng.uniform(-env.moment_Nm, env.moment_Nm, (n, 3))])


def physics_set(n: int, seed: int = 0, T_max_s: float = 0.02, env: Envelope = Envelope(),
                nominal: NominalADVSModel | None = None, f_p_std: float | None = None,
                n_points: int = 4) -> PhysicsSet:
    """Collocation points ``(T, eta, u)`` with ``T ~ U(0, T_max]`` on one nominal model;
    ``f_p_std`` adds the paper's additive ``f_p ~ N(0, f_p_std^2)`` on every component."""
    rng = np.random.default_rng(seed)
    nominal = nominal or NominalADVSModel(n_points=n_points)
    T = T_max_s * (1.0 - rng.uniform(0.0, 1.0, n))      # (0, T_max]
    eta = sample_states(n, rng, env, n_points, f_px=nominal.f_px)
    u = sample_inputs(n, rng, env, nominal.params)
    f_p = None if f_p_std is None else rng.normal(0.0, f_p_std, eta.shape)
    return PhysicsSet(T, eta, u, np.zeros(n, int), (nominal,), f_p,
                      {"kind": "synthetic", "n": n, "seed": seed, "T_max_s": T_max_s})


def transition_set(n_flights: int, steps: int, seed: int = 0, T_s: float = 0.02,
                   drag: LinearDrag | None = LinearDrag(), env: Envelope = Envelope(),
                   model: str = "paper", n_points: int = 4, rk4_steps: int = 4,
                   source: str = "gazebo") -> TransitionSet:
    """``n_flights`` open-loop "flights" of ``steps`` transitions of the synthetic truth.

    Each starts at a drawn state; its input is a drawn hover input plus a slow sinusoid
    (period 2-4 s), held over each step ``T_s``; the truth is RK4 (``rk4_steps`` sub-steps) of
    :func:`truth_rate`.
    """
    rng = np.random.default_rng(seed)
    lay = StateLayout(n_points)
    eta0 = sample_states(n_flights, rng, env, n_points)
    u0 = sample_inputs(n_flights, rng, env)
    amp = sample_inputs(n_flights, rng, env)
    amp[:, 0] = TABLE_I.mass_kg * TABLE_I.g_mps2 * rng.uniform(-0.05, 0.05, n_flights)
    w = 2 * np.pi / rng.uniform(2.0, 4.0, n_flights)
    rhs = lambda x, uu: truth_rate(x, uu, drag, model, n_points)  # noqa: E731
    etas, us, nexts = [], [], []
    eta = eta0
    for k in range(steps):
        u = u0 + 0.5 * amp * np.sin(w * k * T_s)[:, None]
        nxt = rk4(rhs, eta, u, T_s, rk4_steps)
        etas.append(eta), us.append(u), nexts.append(nxt)
        eta = nxt
    stack = lambda a: np.stack(a, axis=1).reshape(n_flights * steps, -1)  # noqa: E731
    n = n_flights * steps
    j = np.tile(np.arange(steps), n_flights)
    return TransitionSet(np.full(n, T_s), stack(etas), stack(us), stack(nexts),
                         np.full(n, source, dtype="<U6"), np.repeat(np.arange(n_flights), steps),
                         {"kind": "synthetic", "seed": seed, "drag": repr(drag),
                          "size": lay.size}, t=j * T_s, j=j)
