"""Adaptive MPC (the paper's [28]): a baseline of Table VI.

The proposed controller's NMPC (same Eq. 20 problem, real-time iteration, measurement path and
fallbacks: :class:`~.controller.NMPCController`) on the nominal model whose two uncertain
parameters are **estimated online by recursive least squares with forgetting**
(:class:`RecursiveLeastSquares`) from what the vehicle measures:

* **thrust per mass** ``theta_m = 1 / m_eff`` [1/kg] (a mass error or a thrust-coefficient
  error, ``m_eff = m / scale``; the nominal model's ``h_dd = -g + u_z / m``, Eq. 4):
  ``y = (h_dot[k] - h_dot[k-1]) / T + g`` [m/s^2] against ``phi = T_cmd[k-1] R_33[k-1]`` [N],
  the commanded collective thrust's vertical part at the estimated attitude;
* **focal length** ``f`` [px]: in the level camera (the controller's virtual camera, whose
  image plane is parallel to the marker) a side of the marker of known size ``L`` spans
  ``f L / h`` pixels, so ``y`` = the mean side length of the four corners [px] against
  ``phi = L / h`` (``h`` from the range sensor: only ticks whose height is a range reading
  accepted on the target, never one coasted or made from the marker with the nominal ``f``).

**Re-parametrisation.** When an estimate moves by more than ``tol`` (relative) from the one the
MPC's model was built with, the model (:class:`AdaptedNominalModel`: the nominal model with
``mass_kg = 1 / theta_m``, ``f_px = f``), its problem and its solver are rebuilt, and kept in
a cache keyed by the estimates rounded to ``tol``. What does not change between rebuilds is
made once (:class:`NominalFamily`, per model kind, vehicle and step): the CasADi graph of the
flow map with the two parameters as inputs, ``F(eta, u, [m, f])``, and its stage derivatives
compiled to C. A rebuild then only puts the estimates into that graph (a copy with constants,
under a millisecond) and builds the problem and solver around it: no graph is traced from
Python and nothing is compiled (before this, each new estimate traced the RK4 graph and
compiled a new C library: about 1.8 s; now about 0.01 s). The problem still sees a model with
constant parameters, so :mod:`.problem` and the solvers are unchanged. The rebuilds' time is
part of the per-tick latency (counted in ``counters["rebuilds"]``).

**The modelling error as a disturbance constraint.** The adapted model's one-step residual in
the servoed coordinates (:func:`~.tube.servo_coordinates`) is tracked online as a bound that
forgets (``w_bar <- max(lambda_w w_bar, |w|)``), propagated to a tube with the LQR closed loop
at hover as a model of the re-solving loop (:func:`~.tube.tube_bound`), and the state box
(field of view, height) is tightened by it every ``retighten_every`` ticks. There is no
ancillary feedback, so the input box is not tightened.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ...learn.base import NominalADVSModel
from ...params import TABLE_I
from ..base import Command, Observation
from .controller import NMPCController
from .ipopt import IpoptSolver
from .problem import MPCProblem
from .rti import RTISolver
from .tube import ancillary_gain, servo_coordinates, tightened_bounds, tube_bound

__all__ = ["RecursiveLeastSquares", "marker_side_px", "NominalFamily", "AdaptedNominalModel",
           "AdaptiveMPCController"]


class NominalFamily:
    """The nominal flow map ``F_ADVS(T_s, eta, u)`` (Eq. 15) of every vehicle mass and focal
    length, built once: ``F(eta, u, p)`` with ``p = [mass_kg [kg], f_px [px]]`` as an input
    (a CasADi ``SX`` function) and its stage derivatives ``(F, JT)`` compiled to C
    (:func:`~.codegen.compiled_function`; CasADi's virtual machine without a compiler).

    Args:
        model_kind, n_points, rk4_steps_per_s: as :class:`~pinnvs.learn.base.NominalADVSModel`;
        params: the vehicle (every field but the mass is fixed); T_s: the step [s].

    Use :meth:`of` (one family per arguments, kept for the process).
    """

    _made: dict = {}

    @classmethod
    def of(cls, model_kind: str, params, T_s: float, n_points: int = 4,
           rk4_steps_per_s: float = 200.0) -> "NominalFamily":
        key = (model_kind, replace(params, mass_kg=1.0), float(T_s), int(n_points),
               float(rk4_steps_per_s))
        fam = cls._made.get(key)
        if fam is None:
            fam = cls._made[key] = cls(model_kind, params, T_s, n_points, rk4_steps_per_s)
        return fam

    def __init__(self, model_kind: str, params, T_s: float, n_points: int = 4,
                 rk4_steps_per_s: float = 200.0):
        import casadi as ca

        from ...augmented import flow_map
        from .codegen import compiled_function

        shape = NominalADVSModel(model_kind, n_points, params, rk4_steps_per_s=rk4_steps_per_s)
        nx, nu = shape.layout.size, shape.n_inputs
        self.model_kind, self.params, self.T_s = model_kind, params, float(T_s)
        self.nx, self.nu = nx, nu
        eta, u, p = ca.SX.sym("eta", nx), ca.SX.sym("u", nu), ca.SX.sym("p", 2)
        y = flow_map(self.T_s, eta, u, model=model_kind, steps=shape.rk4_steps(self.T_s),
                     n_points=n_points, params=replace(params, mass_kg=p[0]), f_px=p[1])
        self.F = ca.Function("F_nominal_family", [eta, u, p], [y], ["eta", "u", "p"],
                             ["eta_next"])
        JT = ca.densify(ca.jacobian(y, ca.vertcat(eta, u)).T)      # (nx+nu, nx): NumPy J rows
        name = "fj_nominal_family_" + "".join(c if c.isalnum() else "_" for c in model_kind)
        stage, self.backend = compiled_function(
            ca.Function(name, [eta, u, p], [y, JT], ["eta", "u", "p"], ["F", "JT"]))
        self._stage = stage          # mapped over N stages: p rides along, one column each
        self._maps: dict[int, object] = {}

    def function(self, mass_kg: float, f_px: float, name: str):
        """``casadi.Function`` ``(eta, u) -> eta_next`` of one vehicle: the family's graph
        with the parameters as constants (a copy of the graph, no tracing)."""
        import casadi as ca

        eta, u = ca.SX.sym("eta", self.nx), ca.SX.sym("u", self.nu)
        return ca.Function(name, [eta, u], [self.F(eta, u, ca.DM([mass_kg, f_px]))],
                           ["eta", "u"], ["eta_next"])

    def derivatives(self, eta: np.ndarray, u: np.ndarray, mass_kg: float, f_px: float):
        """``F (N, nx)`` and ``J = [dF/deta, dF/du] (N, nx, nx+nu)`` of one vehicle at
        ``eta (N, nx)``, ``u (N, nu)``, one compiled call over the ``N`` stages."""
        eta = np.ascontiguousarray(eta, dtype=float)
        u = np.ascontiguousarray(u, dtype=float)
        N = eta.shape[0]
        f = self._maps.get(N)
        if f is None:
            f = self._maps[N] = self._stage.map(N)
        P = np.empty((N, 2))
        P[:] = (mass_kg, f_px)
        Fo = np.empty((N, self.nx))
        Jo = np.empty((N, self.nx, self.nx + self.nu))
        buf, ev = f.buffer()
        for i, a in enumerate((eta, u, P)):
            buf.set_arg(i, memoryview(a))
        buf.set_res(0, memoryview(Fo))
        buf.set_res(1, memoryview(Jo))
        ev()
        return Fo, Jo


class AdaptedNominalModel(NominalADVSModel):
    """The nominal model at an estimated mass and focal length whose CasADi function and
    Jacobians at the family's step come from a :class:`NominalFamily` (built once), so that
    making one costs no tracing and no compile. Other steps: the nominal model's own paths.

    Args:
        family: the :class:`NominalFamily` (its model kind, vehicle and step);
        mass_kg: m [kg]; f_px: f [px].
    """

    def __init__(self, family: NominalFamily, mass_kg: float, f_px: float,
                 n_points: int = 4, rk4_steps_per_s: float = 200.0):
        super().__init__(family.model_kind, n_points, replace(family.params, mass_kg=mass_kg),
                         f_px, rk4_steps_per_s)
        self.family = family

    def _ours(self, T: float) -> bool:
        return float(T) == self.family.T_s

    def _build_casadi_function(self, T: float):
        if self._ours(T):
            from ...learn.base import _casadi_name

            return self.family.function(self.params.mass_kg, self.f_px,
                                        _casadi_name("F", self.name))
        return super()._build_casadi_function(T)

    def step_and_linearize(self, eta, u, T: float):
        """``(F, A, B)`` at ``(eta (N, nx), u (N, nu))`` in one compiled call."""
        if not self._ours(T):
            return (np.asarray(self.step(eta, u, T), dtype=float), *super().linearize(eta, u, T))
        F, J = self.family.derivatives(eta, u, self.params.mass_kg, self.f_px)
        return F, J[:, :, :self.layout.size], J[:, :, self.layout.size:]

    def linearize(self, eta, u, T: float) -> tuple[np.ndarray, np.ndarray]:
        if not self._ours(T):
            return super().linearize(eta, u, T)
        _, A, B = self.step_and_linearize(np.atleast_2d(eta), np.atleast_2d(u), T)
        return A, B


class RecursiveLeastSquares:
    """RLS with exponential forgetting for ``y = phi' theta + noise``.

    ``k = P phi / (lam + phi' P phi)``, ``theta += k (y - phi' theta)``,
    ``P = (P - k phi' P) / lam``. Minimises ``sum_j lam^(k-j) (y_j - phi_j' theta)^2`` (plus
    the prior ``(theta - theta0)' P0^-1 (theta - theta0) lam^k``).

    Args:
        theta0: the prior (n,); P0: prior covariance (scalar times I, or (n, n));
        lam: forgetting factor in ``(0, 1]`` (1: ordinary least squares).
    """

    def __init__(self, theta0, P0=1e3, lam: float = 0.99):
        if not 0.0 < lam <= 1.0:
            raise ValueError(f"forgetting factor lam must be in (0, 1], got {lam!r}")
        self.theta = np.atleast_1d(np.asarray(theta0, dtype=float)).copy()
        n = len(self.theta)
        P0 = np.asarray(P0, dtype=float)
        self.P = P0 * np.eye(n) if P0.ndim == 0 else P0.copy()
        if self.P.shape != (n, n):
            raise ValueError(f"P0 must be a scalar or ({n}, {n}), got {P0.shape}")
        self.lam = float(lam)
        self.n_updates = 0

    def update(self, phi, y: float) -> np.ndarray:
        """One measurement ``y`` (scalar) with regressor ``phi`` (n,); returns ``theta``.
        Non-finite data are skipped."""
        phi = np.atleast_1d(np.asarray(phi, dtype=float))
        if not (np.all(np.isfinite(phi)) and math.isfinite(float(y))):
            return self.theta
        Pphi = self.P @ phi
        k = Pphi / (self.lam + phi @ Pphi)
        self.theta = self.theta + k * (float(y) - phi @ self.theta)
        self.P = (self.P - np.outer(k, Pphi)) / self.lam
        self.n_updates += 1
        return self.theta


def marker_side_px(r_px: np.ndarray) -> float:
    """Mean side length [px] of the quadrilateral of four image points ``r (8,)`` in order."""
    q = np.asarray(r_px, dtype=float).reshape(-1, 2)
    return float(np.mean(np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1)))


class AdaptiveMPCController(NMPCController):
    """Adaptive MPC [28] as a simulator controller (module docstring).

    Args:
        lam: RLS forgetting factor (both estimators); tol: relative change of an estimate
            that rebuilds the model.
        adapt: which parameters are estimated (``"mass"``, ``"focal"``);
        derotate_with_estimate: the level camera's de-rotation uses the estimated ``f`` too
            (default False: the calibrated one; the estimate absorbs the height's error);
        lam_w: forgetting of the online residual bound; retighten_every: ticks between
            tightenings of the state box; max_share: cap of a tightening (share of the
            half-width); tighten: False to fly without the disturbance constraint.
        **kw: :class:`~.controller.NMPCController`'s keywords (solver, N, altitude_m,
            problem_kw, derivatives, ...); the model is the nominal one, ``model_kind``.
    """

    name = "adaptive-mpc"

    def __init__(self, lam: float = 0.99, tol: float = 0.02, lam_w: float = 0.995,
                 retighten_every: int = 25, max_share: float = 0.5, tighten: bool = True,
                 model_kind: str = "paper", derivatives: str = "auto",
                 adapt=("mass", "focal"), derotate_with_estimate: bool = False, **kw):
        if "model" in kw:
            raise ValueError("AdaptiveMPCController builds its own nominal model (model_kind)")
        params0 = (kw.get("problem_kw") or {}).get("params", TABLE_I)
        self._family = NominalFamily.of(model_kind, params0, 1.0 / float(kw.get("rate_hz", 50.0)))
        super().__init__(model=AdaptedNominalModel(self._family, params0.mass_kg,
                                                   params0.camera.f_px),
                         derivatives=derivatives, **kw)
        self.model_kind, self.derivatives = model_kind, derivatives
        bad = set(adapt) - {"mass", "focal"}
        if bad:
            raise ValueError(f"adapt may hold 'mass' and 'focal', got {sorted(bad)}")
        self.adapt = tuple(adapt)
        self.derotate_with_estimate = bool(derotate_with_estimate)
        self._problem_kw = dict(kw.get("problem_kw") or {})
        self._N0 = int(kw.get("N", 25))
        self.lam, self.tol, self.lam_w = float(lam), float(tol), float(lam_w)
        self.retighten_every, self.max_share, self.tighten = int(retighten_every), max_share, tighten
        self.params0 = self.problem.params
        self.marker_m = self.problem.camera.marker_size_m
        self.C, _ = servo_coordinates(self.problem.layout)
        K, Az, Bz = ancillary_gain(self.problem, self.h_des_m)
        self.K, self.A_K = K, Az + Bz @ K
        self._cache: dict = {}
        self._solver_kind = "ipopt" if isinstance(self.solver, IpoptSolver) else "rti"
        self._cache[self._key(self.params0.mass_kg, self.model.f_px)] = (
            self.model, self.problem, self.solver)
        self.rls_m = RecursiveLeastSquares([1.0 / self.params0.mass_kg], 1.0, lam)
        self.rls_f = RecursiveLeastSquares([self.model.f_px], 1e4, lam)
        self._reset_adaptation()

    def _reset_adaptation(self) -> None:
        self._prev = None                       # (h_dot, phi_m) of the previous tick
        self.w_bar = np.zeros(6)
        self.estimates: list[tuple[float, float, float]] = []

    def reset(self) -> None:
        if hasattr(self, "_cache"):             # back to the nominal parameters
            self.model, self.problem, self.solver = self._cache[
                self._key(self.params0.mass_kg, self.params0.camera.f_px)]
            self.estimator.f_px = self.model.f_px
        super().reset()
        self.counters["rebuilds"] = 0
        if hasattr(self, "rls_m"):
            self.rls_m = RecursiveLeastSquares([1.0 / self.params0.mass_kg], 1.0, self.lam)
            self.rls_f = RecursiveLeastSquares([self.params0.camera.f_px], 1e4, self.lam)
            self._reset_adaptation()

    # --- estimates -----------------------------------------------------------------------
    @property
    def mass_hat_kg(self) -> float:
        """``1 / theta_m`` [kg]: the effective mass (``m / thrust scale``)."""
        return float(1.0 / self.rls_m.theta[0])

    @property
    def f_hat_px(self) -> float:
        return float(self.rls_f.theta[0])

    def _key(self, m: float, f: float) -> tuple[int, int]:
        return (int(round(math.log(m) / self.tol)), int(round(math.log(f) / self.tol)))

    def _rebuild(self, m: float, f: float) -> None:
        key = self._key(m, f)
        if key not in self._cache:
            m_q, f_q = math.exp(key[0] * self.tol), math.exp(key[1] * self.tol)
            prm = replace(self.params0, mass_kg=m_q)
            model = AdaptedNominalModel(self._family, m_q, f_q)
            problem = MPCProblem(model, T_s=1.0 / self.rate_hz, N=self._N0, params=prm,
                                 camera=self.problem.camera, **self._problem_kw)
            solver = (IpoptSolver(problem) if self._solver_kind == "ipopt"
                      else RTISolver(problem, self.derivatives))
            self._cache[key] = (model, problem, solver)
        self.model, self.problem, self.solver = self._cache[key]
        if self.derotate_with_estimate:
            self.estimator.f_px = self.model.f_px
        self.counters["rebuilds"] += 1
        self._retighten()

    def _retighten(self) -> None:
        """The state box of the current problem shrunk by the tube of the online ``w_bar``."""
        p = self.problem
        if not hasattr(p, "_x_lo_full"):
            p._x_lo_full, p._x_hi_full = p.x_lo.copy(), p.x_hi.copy()
        if not self.tighten or not np.any(self.w_bar > 0):
            p.x_lo, p.x_hi = p._x_lo_full, p._x_hi_full
            return
        e_bar, _, _ = tube_bound(self.A_K, self.w_bar)
        p.x_lo, p.x_hi = p._x_lo_full, p._x_hi_full
        t = tightened_bounds(p, e_bar, self.K, self.max_share)
        p.x_lo, p.x_hi = t["x_lo"], t["x_hi"]

    def update(self, obs: Observation) -> Command:
        cmd = super().update(obs)
        rec = self.history[-1]
        eta, lay = rec["eta"], self.problem.layout
        R = _rotation(obs.q_wb)
        phi_m = float(cmd.thrust_N) * R[2, 2]
        ok = rec["eta_d"] is not None and np.all(np.isfinite(eta))
        if ok:
            h, h_dot = float(eta[lay.h]), float(eta[lay.h_dot])
            if "focal" in self.adapt and h > 0 and self.estimator.h_source == "range":   # not coasting, not from f
                self.rls_f.update([self.marker_m / h], marker_side_px(eta[lay.r]))
            if self._prev is not None:
                T = 1.0 / self.rate_hz
                if "mass" in self.adapt:
                        self.rls_m.update([self._prev[1]], (h_dot - self._prev[0]) / T
                                      + self.problem.params.g_mps2)
                # the adapted model's one-step residual in the servoed coordinates
                w = self.C @ (eta - np.asarray(self.problem.F(self._prev[2], self._prev[3])).ravel())
                if np.all(np.isfinite(w)):
                    self.w_bar = np.maximum(self.lam_w * self.w_bar, np.abs(w))
            u_prev = np.array([R[2, 2], R[0, 2], R[1, 2], 0, 0, 0]) * float(cmd.thrust_N)
            self._prev = (h_dot, phi_m, eta.copy(), u_prev)
        else:
            self._prev = None
        m_hat, f_hat = self.mass_hat_kg, self.f_hat_px
        self.estimates.append((float(obs.t), m_hat, f_hat))
        m_mod, f_mod = self.problem.params.mass_kg, self.model.f_px
        if (np.isfinite(m_hat) and m_hat > 0 and f_hat > 0
                and (abs(m_hat / m_mod - 1) > self.tol or abs(f_hat / f_mod - 1) > self.tol)):
            self._rebuild(m_hat, f_hat)
        elif len(self.history) % self.retighten_every == 0:
            self._retighten()
        return cmd

    @property
    def sidecar_info(self) -> dict:
        out = super().sidecar_info
        out["nmpc"].update(controller=self.name, mass_hat_kg=self.mass_hat_kg,
                           f_hat_px=self.f_hat_px, w_bar=self.w_bar.tolist())
        return out


def _rotation(q_wb) -> np.ndarray:
    import mujoco

    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(q_wb, dtype=float))
    return R.reshape(3, 3)
