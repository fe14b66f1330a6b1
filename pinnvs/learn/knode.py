"""KNODE (Chee et al. 2022, the paper's [25]): the nominal model plus a learned residual, in
continuous time, integrated by RK4 over the step.

    eta_dot = f_N(eta, u) + c + s * N((eta - m_eta) / s_eta, (u - m_u) / s_u)
    F(T, eta, u) = RK4 of that field over T (``ceil(T * rk4_steps_per_s)`` steps, u held)

``N`` is a tanh network like the PINN's (:mod:`pinnvs.learn.mlp`), without the ``T`` input;
``c, s`` is the per-component scale of the residual rate ``(eta_next - F_N(T, eta, u)) / T`` on
the training data. With ``residual="accelerations"`` (the default) the residual acts on the
second-order channels only (the climb, pixel and Euler accelerations): ``d h / dt = h_dot``,
``d r / dt = r_dot`` and the Euler kinematics are identities of the ADVS state, which no
unmodelled force changes, so a residual there can only learn the measurement noise (a choice
of ours: the public Online-KNODE-MPC code learns all 13 of its states' residual). The masked
rows of the last layer and of ``c`` are zero, so the model is the same function on every
backend and kernel. Trained on D only (no physics loss), with the loss of the PINN's data term:
``mean(((F(T_j, eta_j, u_j) - y_j) / (T_j s))^2)``, by the same full-batch L-BFGS, so that a
training-time comparison measures the models, not the optimisers.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..augmented import StateLayout
from ..symbolic import backend_of, rk4
from .base import NominalADVSModel
from .flow import _torch_dtype, train_layers, vector_field_replay
from .learned import LearnedModel, check_transition_set, data_hash
from .mlp import Affine, init_layers, layers_to_numpy, layers_to_torch, mlp_forward
from .train import TrainingSettings

__all__ = ["KNODEConfig", "KNODE", "KNODE_RESIDUALS"]

KNODE_RESIDUALS = ("accelerations", "all")


@dataclass(frozen=True)
class KNODEConfig(TrainingSettings):
    """Architecture and training settings of KNODE (the training settings are
    :class:`~pinnvs.learn.train.TrainingSettings`, shared with the PINN).

    Attributes:
        hidden: tanh hidden widths; nominal_model: ``"paper"`` or ``"full"`` (Table I, the
        nominal camera); rk4_steps_per_s: RK4 steps per second of ``T`` (50: one step at 20 ms);
        residual: ``"accelerations"`` (the second-order channels only, the default) or
        ``"all"`` (every component, as the public KNODE code; module docstring);
        residual_inputs: ``"state"`` (the default: the residual network sees ``eta`` only; the
        input's columns of its first layer are held at zero, so the model steers with the
        nominal model's input effects, carried through the flow) or ``"state_and_input"``
        (``eta`` and ``u``, as the public code). D is flown in closed loop, so its inputs
        follow its states and cannot tell the network how the inputs act. Measured on Table
        II's flight (full size, eps = 1, early-stopped, seeds 0 / 1 / 2): with the input
        0.282 / 0.275 / 0.265 m DTW and the horizontal-force columns of ``B`` 82 % off the
        nominal ones; without it 0.234 / 0.197 / 0.171 m and 3 % (the nominal model 0.123 /
        0.118 / 0.111 m).
    """

    hidden: tuple = (64, 64)
    nominal_model: str = "paper"
    rk4_steps_per_s: float = 50.0
    residual: str = "accelerations"
    residual_inputs: str = "state"

    def __post_init__(self):
        if self.residual_inputs not in ("state_and_input", "state"):
            raise ValueError("residual_inputs must be 'state_and_input' or 'state', got "
                             f"{self.residual_inputs!r}")
        if self.residual not in KNODE_RESIDUALS:
            raise ValueError(f"residual must be one of {KNODE_RESIDUALS}, got {self.residual!r}")
        if self.rk4_steps_per_s <= 0:
            raise ValueError(f"rk4_steps_per_s must be > 0, got {self.rk4_steps_per_s}")
        super().__post_init__()


class KNODE(LearnedModel):
    """Knowledge-based neural ODE (see the module docstring)."""

    name = "KNODE"
    config_class = KNODEConfig

    def __init__(self, config: KNODEConfig | None = None, n_points: int = 4):
        self.config = config or KNODEConfig()
        self.layout = StateLayout(n_points)
        self.nominal = NominalADVSModel(self.config.nominal_model, n_points)
        self.layers = None
        self._torch_layers = {}
        self.in_eta = self.in_u = self.out = None

    def residual_mask(self) -> np.ndarray:
        """``(4n+8,)`` 1 where the residual acts, 0 elsewhere (``config.residual``)."""
        lay = self.layout
        if self.config.residual == "all":
            return np.ones(lay.size)
        m = np.zeros(lay.size)
        m[[lay.h_dot]] = 1.0
        m[lay.r_dot] = 1.0
        m[lay.euler_rates] = 1.0
        return m

    def rk4_steps(self, T: float) -> int:
        return max(1, int(np.ceil(T * self.config.rk4_steps_per_s - 1e-9)))

    def vector_field(self, eta, u, layers=None):
        """``f_N(eta, u) + c + s N(...)``, any backend (torch: the nominal part replayed)."""
        be = backend_of(eta, u)
        if be.name == "torch":
            f = vector_field_replay(self.nominal)(eta, u)
        else:
            from .flow import _rate_of

            f = _rate_of(self.nominal, eta, u)
        z = be.concat([self.in_eta.to_unit(eta), self.in_u.to_unit(u)])
        if layers is None:
            layers = self.layers
            if be.name == "torch":
                key = (z.dtype, z.device)
                if key not in self._torch_layers:
                    self._torch_layers[key] = layers_to_torch(self.layers, dtype=z.dtype)
                layers = self._torch_layers[key]
        return f + self.out.from_unit(mlp_forward(layers, z))

    def step(self, eta, u, T: float, layers=None):
        if not T > 0:
            raise ValueError(f"T must be > 0 s, got {T!r}")
        if layers is None:
            self._require_fitted()
        return rk4(lambda x, uu: self.vector_field(x, uu, layers), eta, u, T, self.rk4_steps(T))

    def fit(self, data=None, physics=None, heldout=None, target_heldout=None,
            progress: bool = True):
        """Train on the transition set ``data`` (D); ``physics`` is not used by KNODE."""
        import torch

        cfg = self.config
        nx = self.layout.size
        check_transition_set(data, nx)
        dtype = _torch_dtype(cfg.dtype)
        threads = torch.get_num_threads()
        torch.set_num_threads(cfg.threads)
        try:
            self.in_eta = Affine.fit(data.eta, floor=1e-3)
            self.in_u = Affine.fit(data.u, floor=1e-3)
            T_s = np.asarray(data.T_s, float)
            nominal_next = self.nominal.predict(data)
            mask = self.residual_mask()
            out = Affine.fit((np.asarray(data.eta_next) - nominal_next) / T_s[:, None],
                             floor=cfg.rate_floor)
            self.out = Affine(out.offset * mask, out.scale)      # no residual where masked
            sizes = (nx + self.n_inputs,) + tuple(int(h) for h in cfg.hidden) + (nx,)
            layers = init_layers(sizes, cfg.seed, dtype, cfg.final_scale)
            keep = torch.as_tensor(mask, dtype=dtype)
            with torch.no_grad():                  # masked rows of the last layer: zero ...
                layers[-1][0].mul_(keep[:, None])
                layers[-1][1].mul_(keep)
            # ... and kept there: their gradients are masked too
            layers[-1][0].register_hook(lambda g: g * keep[:, None])
            layers[-1][1].register_hook(lambda g: g * keep)
            if cfg.residual_inputs == "state":          # the input's columns: zero, kept so
                sees = torch.ones(nx + self.n_inputs, dtype=dtype)
                sees[nx:] = 0.0
                with torch.no_grad():
                    layers[0][0].mul_(sees[None, :])
                layers[0][0].register_hook(lambda g: g * sees[None, :])
            params = [p for wb in layers for p in wb]
            tens = lambda a: torch.tensor(np.asarray(a, float), dtype=dtype)  # noqa: E731
            eD, uD, yD = tens(data.eta), tens(data.u), tens(data.eta_next)
            inv_s = tens(1.0 / self.out.scale)
            by_T = [(float(t), torch.as_tensor(np.flatnonzero(T_s == t))) for t in np.unique(T_s)]

            def loss_fn():
                sq = 0.0
                for t, idx in by_T:
                    e = eD if len(by_T) == 1 else eD[idx]
                    uu = uD if len(by_T) == 1 else uD[idx]
                    y = yD if len(by_T) == 1 else yD[idx]
                    pred = self.step(e, uu, t, layers)
                    sq = sq + torch.sum((((pred - y) / t) * inv_s) ** 2)
                Er = sq / yD.numel()
                return Er, {"data": float(Er.detach())}

            self.history = train_layers(self, layers, params, loss_fn, cfg, heldout,
                                        target_heldout, progress)
        finally:
            torch.set_num_threads(threads)
        self.layers = layers_to_numpy(layers)
        self._torch_layers = {}
        self.data_hash = data_hash(data)
        self._fitted_now()
        return self

    def _arrays(self) -> dict:
        out = {}
        for i, (W, b) in enumerate(self.layers):
            out[f"W{i}"], out[f"b{i}"] = W, b
        return out

    def _meta(self) -> dict:
        return {"n_points": self.layout.n_points, "n_layers": len(self.layers),
                "in_eta": self.in_eta.to_dict(), "in_u": self.in_u.to_dict(),
                "out": self.out.to_dict()}

    def _restore(self, arrays, meta) -> None:
        self.layout = StateLayout(meta["n_points"])
        self.nominal = NominalADVSModel(self.config.nominal_model, meta["n_points"])
        self.in_eta, self.in_u = Affine.from_dict(meta["in_eta"]), Affine.from_dict(meta["in_u"])
        self.out = Affine.from_dict(meta["out"])
        self.layers = [(np.asarray(arrays[f"W{i}"], float), np.asarray(arrays[f"b{i}"], float))
                       for i in range(meta["n_layers"])]
        self._torch_layers = {}
