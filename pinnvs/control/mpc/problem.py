"""The optimal-control problem of the monotonically weighted NMPC (Section IV-A, Eqs. 20-21).

One :class:`MPCProblem` holds everything both solvers (:mod:`.ipopt`, the converged reference,
and :mod:`.rti`, the real-time iteration) need, on any :class:`~pinnvs.learn.base.DiscreteModel`:

``min_U  J = sum_{i=1}^{N} w_x(i) |eta_i - eta_d|_Q^2 + w_u(i) |u_{i-1} - u_hover|_R^2
            + rho sum_{i=1}^{N} |s_i|^2``

``s.t.   eta_0 = eta[k],  eta_{i} = F(T, eta_{i-1}, u_{i-1}),  u_i in U,
         lo - s_i <= eta_i[bounded] <= hi + s_i,  s_i >= 0``

Decisions the paper leaves open (or prints in a form that cannot be used), made here:

* **step and horizon.** ``T = 20 ms`` (the 50 Hz outer loop of Section VI-A) and ``N = 25``
  steps (0.5 s) by default. The paper's "prediction horizon of 1 second and a publishing
  frequency of 1 kHz" would be 1000 stages, which no solver runs in the 0.6 ms the paper
  reports on a Jetson Nano (an erratum); a horizon of 0.5-1 s at the outer loop's step is what
  the rest of the paper (Table VI's latencies, the 50 Hz outer loop) fits.
* **the input is an error to hover.** Eq. 20 penalises ``|u_bar|_R`` and Assumption 3 asks for
  ``F(0, 0) = 0``; with gravity in the model (``h_dd = -g + u_z / m``) the origin is an
  equilibrium only when the input is shifted by the hover thrust, ``u_bar = u - u_hover`` with
  ``u_hover = [m g, 0, 0, 0, 0, 0]`` (an erratum: ``u_bar = 0`` is a free fall as printed).
* **indices.** Eq. 20 sums ``|u_bar[k+i]|_R`` for ``i = 1..T``: the last input ``u[k+T]`` moves
  no predicted state and the applied one, ``u[k]``, is not penalised. We pair the state
  ``eta_i`` with the input that leads to it, ``u_{i-1}``.
* **where the weight ``(i/N)^m`` goes** (:data:`WEIGHTINGS`). ``"paper"``: on both terms, as
  printed. Then the first input, the only one applied, weighs ``(1/N)^m`` (6.4e-5 at
  ``N = 25``, ``m = 3``): it is nearly free and the controller is bang-bang (measured: most
  applied inputs on a bound). ``"state"`` (the default): ``(i/N)^m`` on the state term only and
  ``R`` unweighted, which keeps the monotone weighting of the state error that replaces the
  terminal constraint (Alamir's argument) while every input costs the same; this one flies.
* **Q and R** are diagonal by Bryson's rule, ``Q_jj = 1 / dx_j^2``, ``R_jj = 1 / du_j^2``, from
  the excursions each state and input may make (:data:`DEFAULT_STATE_EXCURSIONS`,
  :func:`default_input_excursions`).
* **U** is a box (:func:`input_bounds`): ``u_z`` from ``0`` to ``u_z_max`` and
  ``|u_x|, |u_y| <= u_xy_max`` with ``u_z_max^2 + 2 u_xy_max^2 <= (4 f_max)^2`` so that every
  point of the box is a force the rotors can make; ``u_xy_max = m g tan(20 deg)``
  (:data:`TILT_MAX_RAD`: the field-of-view bound is on the level camera the model sees, and
  the real camera tilts with the body, moving the image by ``f tan(tilt)``; with 35 deg a
  start 0.94 m off the marker lost it within 0.12 s). Torques from
  the rotors' differential thrust about hover, ``2 a min(f_hover, f_max - f_hover)`` (roll,
  pitch; ``a`` = arm / sqrt 2) and ``4 k_m min(f_hover, f_max - f_hover)`` (yaw).
* **X** is soft (hard state bounds can make the problem infeasible from a state already
  outside them): every image point inside the image less a margin (the field of view) and a
  height range; a slack ``s >= 0`` per bounded state and stage with the quadratic penalty
  ``rho |s|^2`` (at the optimum ``s = max(0, eta - hi, lo - eta)``); :meth:`MPCProblem.slack`
  reports it.
* **the desired image** (:func:`desired_state`): the marker centred on the principal point, at
  the desired height, with the shape it has now (its offsets from its centroid scaled by
  ``h / h_d``); rates and roll/pitch zero; the yaw held. The nominal model's image does not
  turn with the target (a static target, Eq. 10), so the marker's in-image rotation is not
  servoed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ...augmented import StateLayout
from ...params import CAMERA, TABLE_I, CameraParams, MultirotorParams

__all__ = ["MPCProblem", "WEIGHTINGS", "stage_weights", "input_bounds", "hover_input",
           "bryson", "DEFAULT_STATE_EXCURSIONS", "default_input_excursions", "desired_state",
           "state_bounds", "Plan", "TILT_MAX_RAD"]

#: where Eq. 20's ``(i/N)^m`` multiplies: ``"state"`` (Q only, default) or ``"paper"`` (Q and R)
WEIGHTINGS = ("state", "paper")

#: allowed excursions for Bryson's rule, per state group: height [m], climb rate [m/s],
#: pixels [px], pixel rates [px/s], roll/pitch/yaw [rad], Euler rates [rad/s]
DEFAULT_STATE_EXCURSIONS = {"h": 0.5, "h_dot": 1.0, "r": 25.0, "r_dot": 50.0,
                            "euler": 0.5, "euler_rates": 2.0}


def stage_weights(N: int, m: int = 3, weighting: str = "state") -> tuple[np.ndarray, np.ndarray]:
    """Weights ``(w_x, w_u)`` (each ``(N,)``) of stage ``i = 1..N`` (Eq. 20).

    ``w_x(i) = (i/N)^m``; ``w_u(i) = (i/N)^m`` for ``weighting="paper"``, ``1`` for ``"state"``.
    """
    if weighting not in WEIGHTINGS:
        raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {weighting!r}")
    if N < 1:
        raise ValueError(f"horizon N must be >= 1 step, got {N}")
    w = (np.arange(1, N + 1) / N) ** m
    return w, (w.copy() if weighting == "paper" else np.ones(N))


def hover_input(params: MultirotorParams = TABLE_I) -> np.ndarray:
    """``u_hover = [m g, 0, 0, 0, 0, 0]`` [N, N m]: the input at which ``F(0, u_hover) = 0``."""
    return np.array([params.mass_kg * params.g_mps2, 0, 0, 0, 0, 0], dtype=float)


#: tilt limit of the box U [rad]: a tilt moves the real camera's image by ``f tan(tilt)`` (91 px
#: at 20 deg, 175 px at 35 deg) beyond the level camera's field-of-view bound of X
TILT_MAX_RAD = math.radians(20.0)


def input_bounds(params: MultirotorParams = TABLE_I, tilt_max_rad: float = TILT_MAX_RAD
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The box ``U`` on ``[u_z, u_x, u_y, u_phi, u_theta, u_psi]`` [N, N m]: ``(lo, hi)``.

    See the module docstring; every point of the box is a wrench the four rotors can make at
    or near hover (thrust ``4 f_max``, torques from differential thrust about hover).
    """
    m, g, f_max = params.mass_kg, params.g_mps2, params.max_rotor_thrust_N
    T_max = 4.0 * f_max
    u_xy = m * g * math.tan(tilt_max_rad)
    if 2 * u_xy ** 2 >= T_max ** 2:
        raise ValueError("tilt_max_rad leaves no vertical thrust within the rotors' limit")
    u_z = math.sqrt(T_max ** 2 - 2 * u_xy ** 2)
    f_hover = m * g / 4.0
    df = min(f_hover, f_max - f_hover)
    if df <= 0:
        raise ValueError(f"the rotors (f_max = {f_max} N) cannot hover {m} kg")
    a = params.arm_length_m / math.sqrt(2.0)
    tau_rp, tau_y = 2 * a * df, 4 * params.yaw_moment_coeff_m * df
    hi = np.array([u_z, u_xy, u_xy, tau_rp, tau_rp, tau_y])
    lo = np.array([0.0, -u_xy, -u_xy, -tau_rp, -tau_rp, -tau_y])
    return lo, hi


def default_input_excursions(params: MultirotorParams = TABLE_I) -> np.ndarray:
    """Input excursions for Bryson's rule [N, N m]: how far each input may go from hover.

    ``u_z``: half the weight (``m g / 2``); ``u_x, u_y``: the box's edge, ``m g tan(20 deg)``
    (the largest horizontal force the tilt limit allows is acceptable, not an exception);
    torques: half the box's reach.
    """
    lo, hi = input_bounds(params)
    u0 = hover_input(params)
    reach = np.minimum(hi - u0, u0 - lo)
    ex = 0.5 * reach
    ex[0] = 0.5 * params.mass_kg * params.g_mps2
    ex[1:3] = reach[1:3]
    return ex


def bryson(excursions) -> np.ndarray:
    """Bryson's rule: the diagonal ``1 / dx^2`` from the allowed excursions (all ``> 0``)."""
    e = np.asarray(excursions, dtype=float)
    if not np.all(e > 0):
        raise ValueError(f"Bryson excursions must all be > 0, got {e}")
    return 1.0 / e ** 2


def state_bounds(layout: StateLayout, camera: CameraParams = CAMERA, margin_px: float = 10.0,
                 h_range_m=(0.5, 10.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The soft state box ``X``: ``(index, lo, hi)`` of the bounded states.

    Every image point inside the image less ``margin_px`` (field of view; pixels relative to
    the principal point) and the height within ``h_range_m`` [m].
    """
    n = layout.n_points
    idx = [layout.h] + list(range(layout.r.start, layout.r.stop))
    hw, hh = camera.width_px / 2 - margin_px, camera.height_px / 2 - margin_px
    if hw <= 0 or hh <= 0:
        raise ValueError(f"margin_px = {margin_px} leaves no image")
    lo = np.array([h_range_m[0]] + [-hw, -hh] * n, dtype=float)
    hi = np.array([h_range_m[1]] + [hw, hh] * n, dtype=float)
    return np.array(idx), lo, hi


def desired_state(eta: np.ndarray, layout: StateLayout, h_des_m: float,
                  yaw_des_rad: float | None = None) -> np.ndarray:
    """The desired image ``eta_d`` (4n+8,) for the current state ``eta`` (module docstring).

    The marker centred on the principal point at height ``h_des_m`` [m], with its current
    shape scaled by ``h / h_des``; zero rates, roll and pitch; yaw ``yaw_des_rad`` (default:
    the current yaw, held).
    """
    eta = np.asarray(eta, dtype=float)
    d = np.zeros(layout.size)
    d[layout.h] = h_des_m
    r = eta[layout.r].reshape(-1, 2)
    h = eta[layout.h]
    scale = h / h_des_m if (np.isfinite(h) and h > 0) else 1.0
    d[layout.r] = ((r - r.mean(axis=0)) * scale).ravel()
    d[layout.euler.start + 2] = eta[layout.euler.start + 2] if yaw_des_rad is None else yaw_des_rad
    return d


@dataclass
class Plan:
    """A solution of :class:`MPCProblem`: states ``X (N+1, nx)`` (``X[0] = eta[k]``), inputs
    ``U (N, nu)`` [N, N m], the objective ``J`` (Eq. 20 with the slack penalty), the largest
    slack ``slack_max`` (in each bounded state's unit) and solver facts in ``info``."""

    X: np.ndarray
    U: np.ndarray
    J: float
    slack_max: float = 0.0
    success: bool = True
    info: dict = field(default_factory=dict)

    @property
    def N(self) -> int:
        return self.U.shape[0]

    def shifted(self, N_new: int | None = None) -> "Plan":
        """The warm start for the next step: drop the first stage, repeat the last
        (``X[N]`` and ``U[N-1]``), then cut or extend (repeating the last) to ``N_new``."""
        N_new = self.N if N_new is None else int(N_new)
        X = np.vstack([self.X[1:], self.X[-1:]])
        U = np.vstack([self.U[1:], self.U[-1:]])
        if N_new < self.N:
            X, U = X[:N_new + 1], U[:N_new]
        elif N_new > self.N:
            k = N_new - self.N
            X = np.vstack([X, np.repeat(X[-1:], k, axis=0)])
            U = np.vstack([U, np.repeat(U[-1:], k, axis=0)])
        return Plan(X.copy(), U.copy(), math.nan, 0.0, True, {"shifted": True})


class MPCProblem:
    """Eqs. 20-21 on a :class:`~pinnvs.learn.base.DiscreteModel` (see the module docstring).

    Args:
        model: the prediction model ``F(T, eta, u)`` (any backend).
        T_s: step [s] (default 0.02, the 50 Hz outer loop).
        N: horizon [steps] (default 25 = 0.5 s); the solvers take another per call.
        m: Eq. 20's exponent (3, Section VI-A).
        weighting: ``"state"`` (default) or ``"paper"`` (:data:`WEIGHTINGS`).
        Q, R: diagonals (nx,), (nu,); default Bryson's rule from
            :data:`DEFAULT_STATE_EXCURSIONS` and :func:`default_input_excursions`.
        rho: slack penalty weight (per unit of slack squared, in Q's units: ``rho`` times the
            Bryson weight of the bounded state).
        params: the nominal vehicle (hover input, rotor limits); camera: image size for X.
        margin_px, h_range_m: the soft state box (:func:`state_bounds`).
    """

    def __init__(self, model, T_s: float = 0.02, N: int = 25, m: int = 3,
                 weighting: str = "state", Q=None, R=None, rho: float = 100.0,
                 params: MultirotorParams = TABLE_I, camera: CameraParams | None = None,
                 margin_px: float = 10.0, h_range_m=(0.5, 10.0)):
        if not T_s > 0:
            raise ValueError(f"T_s [s] must be > 0, got {T_s!r}")
        if weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {weighting!r}")
        self.model, self.T_s, self.N, self.m, self.weighting = model, float(T_s), int(N), int(m), weighting
        self.layout: StateLayout = model.layout
        self.nx, self.nu = self.layout.size, model.n_inputs
        self.params = params
        self.camera = camera if camera is not None else params.camera
        lay = self.layout
        if Q is None:
            ex = np.empty(self.nx)
            ex[lay.h], ex[lay.h_dot] = DEFAULT_STATE_EXCURSIONS["h"], DEFAULT_STATE_EXCURSIONS["h_dot"]
            for key in ("r", "r_dot", "euler", "euler_rates"):
                ex[getattr(lay, key)] = DEFAULT_STATE_EXCURSIONS[key]
            Q = bryson(ex)
        if R is None:
            R = bryson(default_input_excursions(params))
        self.Q, self.R = np.asarray(Q, dtype=float).copy(), np.asarray(R, dtype=float).copy()
        if self.Q.shape != (self.nx,) or self.R.shape != (self.nu,):
            raise ValueError(f"Q must be the diagonal ({self.nx},) and R ({self.nu},), got "
                             f"{self.Q.shape} and {self.R.shape}")
        if np.any(self.Q <= 0) or np.any(self.R <= 0):
            raise ValueError("Q and R must be positive definite (all diagonal entries > 0)")
        self.u_hover = hover_input(params)
        self.u_lo, self.u_hi = input_bounds(params)
        self.x_idx, self.x_lo, self.x_hi = state_bounds(lay, self.camera, margin_px, h_range_m)
        self.rho = float(rho)
        #: slack penalty per bounded state (rho times that state's Bryson weight)
        self.rho_x = self.rho * self.Q[self.x_idx]
        self.F = model.casadi_function(self.T_s)

    # --- the objective in NumPy (both solvers' plans are judged with this) -----------------
    def weights(self, N: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:func:`stage_weights` for this problem's ``m`` and weighting."""
        return stage_weights(self.N if N is None else N, self.m, self.weighting)

    def violation(self, X: np.ndarray) -> np.ndarray:
        """``max(0, eta - hi, lo - eta)`` of the bounded states, ``(len(X), n_bounded)``."""
        Xb = np.asarray(X)[:, self.x_idx]
        return np.maximum(0.0, np.maximum(Xb - self.x_hi, self.x_lo - Xb))

    def cost(self, X: np.ndarray, U: np.ndarray, eta_d: np.ndarray) -> float:
        """Eq. 20 plus the slack penalty for a plan ``X (N+1, nx)``, ``U (N, nu)``."""
        X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
        N = U.shape[0]
        wx, wu = self.weights(N)
        ex = X[1:] - eta_d
        eu = U - self.u_hover
        s = self.violation(X[1:])
        return float(wx @ (ex * ex @ self.Q) + wu @ (eu * eu @ self.R)
                     + np.sum(s * s * self.rho_x))

    def slack(self, X: np.ndarray) -> float:
        """The largest soft-bound violation of a plan's predicted states ``X[1:]``."""
        v = self.violation(np.asarray(X)[1:])
        return float(v.max()) if v.size else 0.0

    def rollout(self, eta0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``X (N+1, nx)`` of the model under ``U`` from ``eta0``, through the model's cached
        CasADi function (the same graph as ``model.rollout``, about 50x faster for one
        state than the NumPy path)."""
        U = np.asarray(U, dtype=float)
        X = np.empty((U.shape[0] + 1, self.nx))
        X[0] = np.asarray(eta0, dtype=float).ravel()
        F = self.F
        for i in range(U.shape[0]):
            X[i + 1] = np.asarray(F(X[i], U[i])).ravel()
        return X

    def clip_input(self, u: np.ndarray) -> np.ndarray:
        """``u`` projected on the box ``U``."""
        return np.clip(u, self.u_lo, self.u_hi)

    def hover_plan(self, eta0: np.ndarray, N: int | None = None) -> Plan:
        """Hover inputs and their rollout: the cold start."""
        N = self.N if N is None else int(N)
        U = np.repeat(self.u_hover[None, :], N, axis=0)
        X = self.rollout(eta0, U)
        return Plan(X, U, math.nan, 0.0, True, {"cold": True})

    def __repr__(self) -> str:
        return (f"MPCProblem(model={self.model!r}, T_s={self.T_s}, N={self.N}, m={self.m}, "
                f"weighting={self.weighting!r})")
