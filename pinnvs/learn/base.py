"""The contract every discrete-time ADVS model meets: nominal, PINN, KNODE, GP, data-driven.

A model is the paper's flow map ``eta[k+1] = F(T, eta[k], u[k])`` (Eq. 15 for the nominal
model, Eq. 19 for the PINN): the ``4n + 8`` ADVS state of :class:`pinnvs.augmented.StateLayout`
and the 6 inputs ``[u_z, u_x, u_y, u_phi, u_theta, u_psi]`` [N, N m]
(:data:`pinnvs.augmented.INPUT_NAMES`), the input held over ``T`` seconds.

The one method every model writes is :meth:`DiscreteModel.step`, *once*, on the backend shim of
:mod:`pinnvs.symbolic`: the same code runs on

* NumPy arrays ``(..., 4n+8)`` and ``(..., 6)`` (a leading batch allowed),
* torch tensors of the same shapes (training, a differentiable batch),
* CasADi ``SX``/``MX`` column vectors ``(4n+8, 1)`` and ``(6, 1)`` (the NMPC's model).

From it the base class derives what the NMPC and the experiments need:
:meth:`casadi_function` (a cached CasADi ``Function`` ``F(eta, u) -> eta_next`` with its
Jacobians), :meth:`linearize` (batched ``A = dF/deta``, ``B = dF/du`` in NumPy), and
:meth:`rollout` (open-loop prediction under an input sequence).

Learned models add ``fit(data) -> self``, ``score(...)``, ``save(path)`` / ``load(path)``
(see :mod:`pinnvs.learn`); :class:`NominalADVSModel` needs no data (``fit`` returns it as it is).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..augmented import INPUT_NAMES, MODELS, StateLayout, flow_map
from ..params import CAMERA, TABLE_I, MultirotorParams

__all__ = ["DiscreteModel", "NominalADVSModel"]


class DiscreteModel:
    """Base class of discrete-time ADVS models (see the module docstring).

    Subclasses set :attr:`name` and :attr:`layout` and implement :meth:`step`.
    """

    #: short name (tables, logs)
    name: str = "model"
    #: the ADVS state layout (``n_points`` image points: ``4n + 8`` states)
    layout: StateLayout = StateLayout(4)
    n_inputs: int = len(INPUT_NAMES)

    # --- the one method a model writes -----------------------------------------------------
    def step(self, eta, u, T: float):
        """``eta`` after ``T`` [s] with ``u`` held: ``F(T, eta, u)``, any backend.

        Args:
            eta: ``(..., 4n+8)`` NumPy / torch, or a CasADi column ``(4n+8, 1)``.
            u: ``(..., 6)`` NumPy / torch, or a CasADi column ``(6, 1)`` [N, N m].
            T: step [s], ``T > 0``.
        """
        raise NotImplementedError

    # --- derived -------------------------------------------------------------------------
    def fit(self, data=None) -> "DiscreteModel":
        """Train on ``data``; returns ``self`` (a model that needs no data returns itself)."""
        return self

    def casadi_function(self, T: float):
        """``casadi.Function`` ``F(eta (4n+8), u (6)) -> eta_next (4n+8)`` for step ``T`` [s].

        Built from :meth:`step` on ``SX`` symbols once per ``(model, T)`` and cached; its
        ``jacobian()`` / ``jac_sparsity`` are CasADi's automatic derivatives of the same graph.
        """
        return _casadi_function_cached(self, float(T))

    def _build_casadi_function(self, T: float):
        import casadi as ca

        if not T > 0:
            raise ValueError(f"T must be > 0 s, got {T!r}")
        nx, nu = self.layout.size, self.n_inputs
        eta, u = ca.SX.sym("eta", nx), ca.SX.sym("u", nu)
        return ca.Function(_casadi_name("F", self.name), [eta, u], [self.step(eta, u, T)],
                           ["eta", "u"], ["eta_next"])

    def _jacobian_function(self, T: float):
        """``casadi.Function`` ``(eta, u) -> dF/d[eta; u]`` ``(4n+8, 4n+14)``, cached."""
        return _jacobian_function_cached(self, float(T))

    def linearize(self, eta, u, T: float) -> tuple[np.ndarray, np.ndarray]:
        """Batched Jacobians of :meth:`step` at ``(eta, u)``.

        Args:
            eta: ``(N, 4n+8)``; u: ``(N, 6)``; T: step [s].
        Returns:
            ``A (N, 4n+8, 4n+8) = dF/deta`` and ``B (N, 4n+8, 6) = dF/du``.
        """
        J = self._jacobian_function(float(T))
        eta = np.atleast_2d(np.asarray(eta, dtype=float))
        u = np.atleast_2d(np.asarray(u, dtype=float))
        N = eta.shape[0]
        Jm = J.map(N)
        jac = np.asarray(Jm(eta.T, u.T))           # (nx, N*(nx+nu)), blocks per sample
        nx, nu = self.layout.size, self.n_inputs
        jac = jac.reshape(nx, N, nx + nu).transpose(1, 0, 2)
        return jac[:, :, :nx].copy(), jac[:, :, nx:].copy()

    def predict(self, data, u=None, T=None) -> np.ndarray:
        """``eta_next`` for every row of a transition set ``data`` (``(Nr, 4n+8)``), or
        ``step(eta, u, T)`` in NumPy when called as ``predict(eta, u, T)``."""
        from .scoring import predict_transitions

        if u is None:
            return predict_transitions(self, data)
        return np.asarray(self.step(np.asarray(data, float), np.asarray(u, float), float(T)))

    def score(self, data, horizons_s=(0.1, 0.2, 0.5, 1.0), scale=None) -> dict:
        """Open-loop errors on the flights of the transition set ``data``
        (:func:`pinnvs.learn.scoring.open_loop_errors`: pixel [px], height [m], attitude [rad]
        at each horizon [s]) and the one-step loss (:func:`~pinnvs.learn.scoring.one_step_loss`,
        in units of ``scale`` [state/s]; default: ``data``'s own rate scale)."""
        from .scoring import one_step_loss, open_loop_errors, rate_scale_of

        out = open_loop_errors(self, data, horizons_s)
        out["one_step_loss"] = one_step_loss(self, data,
                                             rate_scale_of(data) if scale is None else scale)
        return out

    def rollout(self, eta0, u_seq, T: float) -> np.ndarray:
        """Open-loop prediction: ``eta[0] = eta0``, ``eta[k+1] = F(T, eta[k], u_seq[k])``.

        Args:
            eta0: ``(4n+8,)`` or a batch ``(B, 4n+8)``; u_seq: ``(K, 6)`` or ``(B, K, 6)``.
        Returns:
            ``(K+1, 4n+8)`` (or ``(B, K+1, 4n+8)``), NumPy.
        """
        eta = np.asarray(eta0, dtype=float)
        u_seq = np.asarray(u_seq, dtype=float)
        out = [eta]
        for k in range(u_seq.shape[-2]):
            eta = np.asarray(self.step(eta, u_seq[..., k, :], T), dtype=float)
            out.append(eta)
        return np.stack(out, axis=-2)


@lru_cache(maxsize=64)
def _casadi_function_cached(model: DiscreteModel, T: float):
    return model._build_casadi_function(T)


@lru_cache(maxsize=64)
def _jacobian_function_cached(model: DiscreteModel, T: float):
    return jacobian_function_of(model.casadi_function(T), model)


def jacobian_function_of(F, model: DiscreteModel):
    """``(eta, u) -> dF/d[eta; u]`` from a model's ``casadi.Function`` ``F``."""
    import casadi as ca

    eta, u = ca.SX.sym("eta", model.layout.size), ca.SX.sym("u", model.n_inputs)
    y = F(eta, u)
    return ca.Function(_casadi_name("J", model.name), [eta, u],
                       [ca.jacobian(y, ca.vertcat(eta, u))])


def _casadi_name(prefix: str, name: str) -> str:
    """A valid CasADi function name from a model's name (letters, digits, single ``_``)."""
    import re

    return prefix + "_" + "_".join(w for w in re.split(r"[^A-Za-z0-9]+", name) if w)


class NominalADVSModel(DiscreteModel):
    """The nominal flow map ``F_ADVS(T, eta, u)`` (Eq. 15): RK4 of ``f_N-ADVS`` over ``T``.

    Args:
        model: ``"paper"`` (Eqs. 10-14, the restricted model the paper writes) or ``"full"``
            (the camera turns and climbs with the body; :func:`pinnvs.augmented.advs_derivative_full`).
        n_points: image points n.
        params: the nominal vehicle (Table I); f_px: the nominal focal length [px].
        rk4_steps_per_s: RK4 sub-steps per second of ``T`` (``ceil(T * rate)``, at least 1);
            the default, 200/s, is a 5 ms RK4 step (4 sub-steps at ``T = 20 ms``).

    Frozen after construction: models are hashable by identity and cached per ``T``.
    """

    def __init__(self, model: str = "paper", n_points: int = 4,
                 params: MultirotorParams = TABLE_I, f_px: float = CAMERA.f_px,
                 rk4_steps_per_s: float = 200.0):
        if model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
        if not rk4_steps_per_s > 0:
            raise ValueError(f"rk4_steps_per_s must be > 0, got {rk4_steps_per_s!r}")
        self.model = model
        self.layout = StateLayout(n_points)
        self.params = params
        self.f_px = float(f_px)
        self.rk4_steps_per_s = float(rk4_steps_per_s)
        self.name = f"nominal-{model}"

    def rk4_steps(self, T: float) -> int:
        """RK4 sub-steps used over ``T`` [s]."""
        return max(1, int(np.ceil(T * self.rk4_steps_per_s - 1e-9)))

    def step(self, eta, u, T: float):
        if not T > 0:
            raise ValueError(f"T must be > 0 s, got {T!r}")
        return flow_map(T, eta, u, model=self.model, steps=self.rk4_steps(T),
                        n_points=self.layout.n_points, params=self.params, f_px=self.f_px)

    def __repr__(self) -> str:
        return (f"NominalADVSModel(model={self.model!r}, n_points={self.layout.n_points}, "
                f"f_px={self.f_px:.1f})")
