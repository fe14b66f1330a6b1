"""A Gaussian-process residual on the accelerations (Torrente et al. 2021, the paper's [26]).

The model is the nominal flow map plus a constant acceleration correction over the step:

    a_res(eta, u) ~ GP: the residual of the 12 velocity-like states (h_dot, r_dot, Euler rates)
    F(T, eta, u) = F_N(T, eta, u) + [T a_res on the velocities, T^2 / 2 a_res on their positions]

trained on D with targets ``a_res = (eta_next - F_N(T, eta, u))_vel / T``.

**Kernel**: squared exponential with one length scale per input (ARD) on the scaled
velocity-like states and inputs (18 inputs for n = 4; the whole state as an option), shared by the 12 outputs (each output standardised), and a
Gaussian noise. **Sparse subset**: the exact GP is conditioned on ``n_inducing`` rows of D
drawn at random (seeded); its hyperparameters maximise the exact marginal likelihood on that
subset (gpytorch, Adam). The posterior mean is then a fixed expression

    mu(x) = y_mean + y_std * sum_m alpha_m k(x, X_m),   alpha = (K + sigma^2 I)^-1 Y

written once on the backend shim (:meth:`GPResidual.mean`), so it evaluates in NumPy, torch
and CasADi (the NMPC); the posterior variance is :meth:`GPResidual.variance` (NumPy).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..augmented import StateLayout
from ..symbolic import backend_of
from .base import NominalADVSModel
from .train import ConfigIO as _ConfigIO
from .learned import LearnedModel, check_transition_set, data_hash
from .mlp import Affine

__all__ = ["GPConfig", "GPResidual", "GPModel"]


@dataclass(frozen=True)
class GPConfig(_ConfigIO):
    """GP settings.

    Attributes:
        n_inducing: rows of D the GP is conditioned on (the sparse subset).
        train_iter, lr: Adam iterations and step on the marginal likelihood.
        nominal_model: ``"paper"`` or ``"full"``; seed: the subset and the start.
        jitter: added to the kernel's diagonal for the Cholesky factor.
        features: :data:`GP_FEATURES` (default: velocity-like states and inputs).
    """

    n_inducing: int = 300
    train_iter: int = 100
    lr: float = 0.1
    nominal_model: str = "paper"
    seed: int = 0
    jitter: float = 1e-8
    features: str = "velocities+inputs"

    def __post_init__(self):
        if self.n_inducing < 1 or self.train_iter < 0:
            raise ValueError("n_inducing must be >= 1 and train_iter >= 0")
        if self.features not in GP_FEATURES:
            raise ValueError(f"features must be one of {GP_FEATURES}, got {self.features!r}")


#: the GP's inputs: the 12 velocity-like states and the 6 inputs (as Torrente et al. regress
#: drag on velocities), or the whole state and the inputs
GP_FEATURES = ("velocities+inputs", "state+inputs")


class GPResidual:
    """An exact GP regression ``X (M, d) -> Y (M, k)`` with one shared ARD-RBF kernel.

    After :meth:`fit` (or :meth:`from_hyper`): ``X`` (the conditioning inputs), ``lengthscale
    (d,)``, ``outputscale``, ``noise`` (the standardised outputs' variances), ``y_mean, y_std
    (k,)``, ``alpha (M, k)`` and the Cholesky factor ``L`` of ``K + noise I``.
    """

    def fit(self, X, Y, train_iter: int = 150, lr: float = 0.05, seed: int = 0,
            jitter: float = 1e-8) -> "GPResidual":
        """Hyperparameters by maximising gpytorch's exact marginal likelihood, then the
        posterior's closed form."""
        import gpytorch
        import torch

        X, Y = np.asarray(X, float), np.asarray(Y, float)
        torch.manual_seed(seed)
        y_mean, y_std = Y.mean(axis=0), np.maximum(Y.std(axis=0), 1e-12)
        Ys = (Y - y_mean) / y_std
        k, d = Ys.shape[1], X.shape[1]
        tx = torch.as_tensor(X).expand(k, *X.shape)
        ty = torch.as_tensor(Ys.T.copy())

        class _Exact(gpytorch.models.ExactGP):
            def __init__(self, x, y, lik):
                super().__init__(x, y, lik)
                self.mean_module = gpytorch.means.ZeroMean(batch_shape=torch.Size([k]))
                self.covar_module = gpytorch.kernels.ScaleKernel(
                    gpytorch.kernels.RBFKernel(ard_num_dims=d))

            def forward(self, x):
                return gpytorch.distributions.MultivariateNormal(self.mean_module(x),
                                                                 self.covar_module(x))

        lik = gpytorch.likelihoods.GaussianLikelihood()
        model = _Exact(tx, ty, lik).double()
        lik.double()
        model.train(), lik.train()
        opt = torch.optim.Adam(model.parameters(), lr=lr)
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(lik, model)
        for _ in range(train_iter):
            opt.zero_grad()
            loss = -mll(model(tx), ty).sum()
            loss.backward()
            opt.step()
        ls = model.covar_module.base_kernel.lengthscale.detach().numpy().reshape(-1)
        return self.from_hyper(X, Y, ls, float(model.covar_module.outputscale.detach()),
                               float(lik.noise.detach()), y_mean, y_std, jitter)

    def from_hyper(self, X, Y, lengthscale, outputscale, noise, y_mean=None, y_std=None,
                   jitter: float = 1e-8) -> "GPResidual":
        """The posterior for given hyperparameters (``Y`` standardised by ``y_mean, y_std``;
        default: no standardisation)."""
        X, Y = np.asarray(X, float), np.asarray(Y, float)
        Y = Y.reshape(len(X), -1)
        self.X = X
        self.lengthscale = np.broadcast_to(np.asarray(lengthscale, float), X.shape[1:]).copy()
        self.outputscale, self.noise = float(outputscale), float(noise)
        self.y_mean = np.zeros(Y.shape[1]) if y_mean is None else np.asarray(y_mean, float)
        self.y_std = np.ones(Y.shape[1]) if y_std is None else np.asarray(y_std, float)
        K = self.kernel(X, X) + (self.noise + jitter) * np.eye(len(X))
        self.L = np.linalg.cholesky(K)
        Ys = (Y - self.y_mean) / self.y_std
        self.alpha = np.linalg.solve(self.L.T, np.linalg.solve(self.L, Ys))
        return self

    def kernel(self, A, B) -> np.ndarray:
        """``outputscale exp(-|(a - b) / lengthscale|^2 / 2)`` (NumPy, ``(len A, len B)``)."""
        a, b = np.asarray(A) / self.lengthscale, np.asarray(B) / self.lengthscale
        d2 = (a * a).sum(1)[:, None] - 2 * a @ b.T + (b * b).sum(1)[None, :]
        return self.outputscale * np.exp(-0.5 * np.maximum(d2, 0.0))

    def mean(self, x):
        """Posterior mean ``(..., k)`` at ``x (..., d)`` (CasADi: a column), any backend."""
        be = backend_of(x)
        Xl = self.X / self.lengthscale
        xl = be.linear(x, 1.0 / self.lengthscale, None)
        q = be.linear(xl * xl, np.ones((1, Xl.shape[1])), None)            # |x/l|^2
        cross = be.linear(xl, Xl, -0.5 * (Xl * Xl).sum(1))                  # x.X - |X|^2/2
        kx = be.exp(cross - 0.5 * q) * self.outputscale
        return be.linear(kx, (self.alpha * self.y_std).T, self.y_mean)

    def variance(self, x) -> np.ndarray:
        """Posterior variance of the latent function ``(N, k)`` at ``x (N, d)`` (NumPy)."""
        x = np.atleast_2d(np.asarray(x, float))
        v = np.linalg.solve(self.L, self.kernel(self.X, x))
        var = np.maximum(self.outputscale - (v * v).sum(0), 0.0)
        return var[:, None] * self.y_std[None, :] ** 2

    def to_arrays(self, prefix: str = "gp_") -> dict:
        return {prefix + k: getattr(self, k) for k in
                ("X", "lengthscale", "y_mean", "y_std", "alpha", "L")} | {
            prefix + "hyper": np.array([self.outputscale, self.noise])}

    @classmethod
    def from_arrays(cls, a: dict, prefix: str = "gp_") -> "GPResidual":
        g = cls()
        for k in ("X", "lengthscale", "y_mean", "y_std", "alpha", "L"):
            setattr(g, k, np.asarray(a[prefix + k], float))
        g.outputscale, g.noise = (float(v) for v in a[prefix + "hyper"])
        return g


def _velocity_pairs(lay: StateLayout):
    vel = [lay.h_dot] + list(range(lay.r_dot.start, lay.r_dot.stop)) + \
        list(range(lay.euler_rates.start, lay.euler_rates.stop))
    pos = [lay.h] + list(range(lay.r.start, lay.r.stop)) + \
        list(range(lay.euler.start, lay.euler.stop))
    return vel, pos


class GPModel(LearnedModel):
    """Nominal flow map + GP acceleration residual (see the module docstring)."""

    name = "GP"
    config_class = GPConfig

    def __init__(self, config: GPConfig | None = None, n_points: int = 4):
        self.config = config or GPConfig()
        self.layout = StateLayout(n_points)
        self.nominal = NominalADVSModel(self.config.nominal_model, n_points)
        self.gp = None
        self.in_eta = self.in_u = None

    def features(self, eta, u):
        """The GP's scaled inputs (:data:`GP_FEATURES`), any backend."""
        be = backend_of(eta, u)
        z = self.in_eta.to_unit(eta)
        if self.config.features == "velocities+inputs":
            vel, _ = _velocity_pairs(self.layout)
            parts = be.split(z)
            z = be.stack([parts[i] for i in vel])
        return be.concat([z, self.in_u.to_unit(u)])

    def step(self, eta, u, T: float):
        if not T > 0:
            raise ValueError(f"T must be > 0 s, got {T!r}")
        self._require_fitted()
        be = backend_of(eta, u)
        comps = be.split(self.nominal.step(eta, u, T))
        a = be.split(self.gp.mean(self.features(eta, u)))
        vel, pos = _velocity_pairs(self.layout)
        for j, (iv, ip) in enumerate(zip(vel, pos)):
            comps[iv] = comps[iv] + T * a[j]
            comps[ip] = comps[ip] + 0.5 * T * T * a[j]
        return be.stack(comps)

    def fit(self, data=None, physics=None, heldout=None, target_heldout=None,
            progress: bool = True):
        """Condition on a random subset of the transition set ``data`` (D)."""
        import time

        from .train import TrainHistory

        cfg = self.config
        check_transition_set(data, self.layout.size)
        t0 = time.perf_counter()
        self.in_eta = Affine.fit(data.eta, floor=1e-3)
        self.in_u = Affine.fit(data.u, floor=1e-3)
        rng = np.random.default_rng(cfg.seed)
        n = len(data.T_s)
        idx = np.sort(rng.choice(n, size=min(cfg.n_inducing, n), replace=False))
        T = np.asarray(data.T_s, float)[idx]
        eta, u = np.asarray(data.eta, float)[idx], np.asarray(data.u, float)[idx]
        nominal_next = np.empty_like(eta)
        for t in np.unique(T):
            m = T == t
            nominal_next[m] = np.asarray(self.nominal.step(eta[m], u[m], float(t)))
        resid = np.asarray(data.eta_next, float)[idx] - nominal_next
        vel, _ = _velocity_pairs(self.layout)
        Y = resid[:, vel] / T[:, None]
        X = self.features(eta, u)
        self.gp = GPResidual().fit(X, Y, cfg.train_iter, cfg.lr, cfg.seed, cfg.jitter)
        self.history = TrainHistory(iteration=[cfg.train_iter],
                                    seconds=[time.perf_counter() - t0], loss=[float("nan")],
                                    heldout=[float("nan")], parts=[{}], stopped="train_iter",
                                    seconds_total=time.perf_counter() - t0)
        self.data_hash = data_hash(data)
        self._fitted_now()
        return self

    def acceleration_variance(self, eta, u) -> np.ndarray:
        """Posterior variance of the 12 residual accelerations ``(N, 12)`` (NumPy)."""
        return self.gp.variance(self.features(np.atleast_2d(eta), np.atleast_2d(u)))

    def _arrays(self) -> dict:
        return self.gp.to_arrays()

    def _meta(self) -> dict:
        return {"n_points": self.layout.n_points, "in_eta": self.in_eta.to_dict(),
                "in_u": self.in_u.to_dict()}

    def _restore(self, arrays, meta) -> None:
        self.layout = StateLayout(meta["n_points"])
        self.nominal = NominalADVSModel(self.config.nominal_model, meta["n_points"])
        self.in_eta, self.in_u = Affine.from_dict(meta["in_eta"]), Affine.from_dict(meta["in_u"])
        self.gp = GPResidual.from_arrays(arrays)
