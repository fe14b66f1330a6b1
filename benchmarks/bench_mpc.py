"""NMPC speed: the real-time iteration against IPOPT to convergence, and Table VI's row.

1. A closed-loop flight of the NMPC (real-time iteration, nominal model, N = 25 stages of
   20 ms) over the lemniscate of radius 2.5 m at 1.5 m/s (Section VI-G's scenario), timing
   each controller update (state estimate + solve + command: "one forward pass") and keeping
   the states each solve was given.
2. The same sequence of states replayed through a fresh real-time iteration and through IPOPT
   (exact Hessian, tol 1e-8, each warm-started from its own shifted previous solution), per
   step, side by side: median / p99 / mean and the ratios.
3. The same replay with a model of the learned models' size: the nominal model plus a tanh
   MLP residual 30 -> 64 -> 64 -> 24 (random weights, scaled small; its Jacobians batched in
   NumPy from the weights, the fastest path the notes measured): a stand-in until the PINN
   lands, for the speed target of the ROADMAP (median <= 0.5 ms, p99 <= 1.5 ms, >= 100x IPOPT).
4. Table VI: our "proposed" row (mean, median, p99 of the controller update during the flight)
   beside the paper's Jetson Nano numbers, and the two baselines flown on the same flight
   (same trajectory, duration and seed), each tuned to about the proposed controller's
   tracking error: Tube MPC (:class:`pinnvs.control.mpc.tube.TubeMPCController`, LQR weights
   x30, each tightening capped at 5 % of its half-width, the residual bound measured on a PID
   flight before the timed one) and Adaptive MPC
   (:class:`pinnvs.control.mpc.adaptive.AdaptiveMPCController`, RLS of 1/m and f with
   forgetting 0.99, a rebuild when an estimate moves by 2 %; its rebuilds are inside the timed
   updates). Their per-update times, tracking errors and the ratios baseline / proposed.

One core (``OPENBLAS_NUM_THREADS=1``); the machine is shared, so wall-clock times move with its
load (printed): each figure is given as wall-clock time and as the process CPU time
(``time.process_time``: all its threads, without the time spent waiting for a core), and the
ratios are what to read. ``PINNVS_QUICK=1`` shortens everything.
"""
from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ.setdefault("OMP_NUM_THREADS", "1")

import time

import numpy as np

#: Table VI of the paper: one forward pass [s] on a Jetson Nano (mean, median; no p99 printed)
PAPER_TABLE_VI = {"Tube MPC [27]": (9.53e-3, 9.19e-3), "Adaptive MPC [28]": (3.34e-3, 3.05e-3),
                  "Proposed": (6.37e-4, 3.15e-4)}


def _stats(t_s) -> tuple[float, float, float]:
    t = np.asarray(t_s, dtype=float) * 1e3
    return float(np.median(t)), float(np.percentile(t, 99)), float(np.mean(t))


class MLPResidualModel:
    """Nominal ADVS flow map plus a tanh MLP residual ``30 -> 64 -> 64 -> 24`` (a stand-in of
    a learned model's size for timing only; random weights ``scale``-small).

    ``step`` on every backend (:meth:`pinnvs.symbolic.Backend.linear` / ``tanh``), and
    ``linearize`` in closed form, batched: ``dr/dz = W3 diag(1 - a2^2) W2 diag(1 - a1^2) W1``.
    """

    def __new__(cls, seed: int = 0, width: int = 64, scale: float = 0.01):
        from pinnvs.control.mpc.codegen import StageDerivatives
        from pinnvs.learn.base import NominalADVSModel
        from pinnvs.symbolic import backend_of

        class _Model(NominalADVSModel):
            def __init__(self):
                super().__init__("paper")
                self.name = f"mlp-residual-{width}-{seed}"
                rng = np.random.default_rng(seed)
                self.W1 = rng.normal(0, 1 / np.sqrt(30), (width, 30))
                self.b1 = np.zeros(width)
                self.W2 = rng.normal(0, 1 / np.sqrt(width), (width, width))
                self.b2 = np.zeros(width)
                self.W3 = rng.normal(0, scale / np.sqrt(width), (24, width))
                self._nom = None

            def step(self, eta, u, T):
                be = backend_of(eta, u)
                z = be.concat([eta, u])
                a1 = be.tanh(be.linear(z, self.W1, self.b1))
                a2 = be.tanh(be.linear(a1, self.W2, self.b2))
                return super().step(eta, u, T) + be.linear(a2, self.W3, None)

            def linearize(self, eta, u, T):
                _, A, B = self.step_and_linearize(eta, u, T)
                return A, B

            def step_and_linearize(self, eta, u, T):
                if self._nom is None:
                    self._nom = StageDerivatives(NominalADVSModel("paper"), T, "compiled")
                eta, u = np.atleast_2d(eta), np.atleast_2d(u)
                F, J = self._nom(eta, u)
                z = np.concatenate([eta, u], axis=1)
                a1 = np.tanh(z @ self.W1.T + self.b1)
                a2 = np.tanh(a1 @ self.W2.T + self.b2)
                # W3 diag(1 - a2^2) W2 diag(1 - a1^2) W1 as two GEMMs over the stacked stages
                n, w = len(z), self.W2.shape[0]
                M = (self.W3[None] * (1 - a2 * a2)[:, None, :]).reshape(n * 24, w) @ self.W2
                M = (M.reshape(n, 24, w) * (1 - a1 * a1)[:, None, :]).reshape(n * 24, w)
                J = J + (M @ self.W1).reshape(n, 24, 30)
                return F + a2 @ self.W3.T, J[:, :, :24], J[:, :, 24:]

        return _Model()


def _record_flight(duration_s: float, ctrl=None):
    """A controller (default: the NMPC, RTI, nominal) on the fast lemniscate: update times and
    the solver's inputs."""
    from pinnvs.control.mpc.controller import NMPCController
    from pinnvs.sim.runner import fly

    ctrl = NMPCController() if ctrl is None else ctrl
    times: list[float] = []
    cpu: list[float] = []
    inner = ctrl.update

    def timed(obs):
        t0, c0 = time.perf_counter(), time.process_time()
        cmd = inner(obs)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        return cmd

    ctrl.update = timed
    log = fly(controller=ctrl, trajectory="lemniscate", radius_m=2.5, speed_mps=1.5,
              duration_s=duration_s, seed=0)
    h = ctrl.history_arrays()
    ok = h["source"] == "solver"
    d = log.data
    err = np.hypot(d.x - d.tx, d.y - d.ty).to_numpy()
    return (np.array(times)[ok], np.array(cpu)[ok], h["eta"][ok], h["eta_d"][ok],
            ctrl.counters, float(err.mean()), float(d.visible.mean()))


#: the baselines' tuning for Table VI (module docstring)
TUBE_TUNING = {"q_scale": 30.0, "max_share": 0.05}
ADAPTIVE_TUNING = {"lam": 0.99, "tol": 0.02}


def _baselines(duration_s: float) -> dict:
    """Tube and Adaptive MPC on the same flight as the proposed controller."""
    from pinnvs.control.mpc.adaptive import AdaptiveMPCController
    from pinnvs.control.mpc.tube import TubeMPCController

    out = {}
    for name, make in (("Tube MPC [27]", lambda: TubeMPCController(**TUBE_TUNING)),
                       ("Adaptive MPC [28]", lambda: AdaptiveMPCController(**ADAPTIVE_TUNING))):
        ctrl = make()
        upd, upd_cpu, _, _, counters, err, vis = _record_flight(duration_s, ctrl)
        out[name] = {"wall": upd, "cpu": upd_cpu, "counters": counters, "err": err, "vis": vis,
                     "ctrl": ctrl}
    return out


def _replay(model, etas, etads, n_ipopt: int) -> dict:
    """Per-step times [s] of a fresh RTI and of IPOPT over the same states (IPOPT on the first
    ``n_ipopt``), each warm-started from its own shifted previous solution; and the gap of
    the RTI's plan cost to IPOPT's on those states."""
    from pinnvs.control.mpc.ipopt import IpoptSolver
    from pinnvs.control.mpc.problem import MPCProblem
    from pinnvs.control.mpc.rti import RTISolver

    P = MPCProblem(model)
    rti = RTISolver(P)
    ip = IpoptSolver(P)
    rti.step(etas[0], etads[0])          # first call: buffers, maps
    ip.solve(etas[0], etads[0])          # builds the NLP
    rti.reset()
    t_rti, c_rti, J_rti = [], [], []
    for e, ed in zip(etas, etads):
        t0, c0 = time.perf_counter(), time.process_time()
        plan = rti.step(e, ed)
        t_rti.append(time.perf_counter() - t0)
        c_rti.append(time.process_time() - c0)
        J_rti.append(plan.J)
    t_ip, c_ip, J_ip, warm = [], [], [], None
    for e, ed in zip(etas[:n_ipopt], etads[:n_ipopt]):
        t0, c0 = time.perf_counter(), time.process_time()
        plan = ip.solve(e, ed, warm=None if warm is None else warm.shifted())
        t_ip.append(time.perf_counter() - t0)
        c_ip.append(time.process_time() - c0)
        J_ip.append(plan.J)
        warm = plan
    gap = (np.array(J_rti[:n_ipopt]) - np.array(J_ip)) / np.array(J_ip)
    return {"rti": t_rti, "ipopt": t_ip, "rti_cpu": c_rti, "ipopt_cpu": c_ip, "gap": gap,
            "backend": rti.derivs.backend}


def _print_pair(title: str, r: dict) -> None:
    print(f"   {title}")
    print(f"   {'method':40s} {'median ms':>10s} {'p99 ms':>9s} {'mean ms':>9s} {'steps':>6s}")
    for clock, suffix in (("wall", ""), ("cpu", "_cpu")):
        a, b = _stats(r["rti" + suffix]), _stats(r["ipopt" + suffix])
        print(f"   {'real-time iteration (' + r['backend'] + '), ' + clock:40s} {a[0]:10.3f} "
              f"{a[1]:9.3f} {a[2]:9.3f} {len(r['rti']):6d}")
        print(f"   {'IPOPT to convergence, ' + clock:40s} {b[0]:10.1f} {b[1]:9.1f} {b[2]:9.1f} "
              f"{len(r['ipopt']):6d}")
        print(f"   ratio IPOPT / RTI ({clock}): median {b[0] / a[0]:.0f}x, p99 {b[1] / a[1]:.0f}x,"
              f" mean {b[2] / a[2]:.0f}x   (targets: >= 100x; RTI median <= 0.5 ms, "
              f"p99 <= 1.5 ms)")
    g = r["gap"]
    print(f"   RTI plan cost above IPOPT's on the same states: median {100 * np.median(g):.2f} %,"
          f" p90 {100 * np.percentile(g, 90):.2f} %", flush=True)


def main() -> None:
    from pinnvs.quick import quick_mode

    quick = quick_mode()
    dur = 4.0 if quick else 20.0
    n_ipopt = 15 if quick else 60
    print(f"   load average (1, 5, 15 min): {os.getloadavg()} on {os.cpu_count()} cores")
    upd, upd_cpu, etas, etads, counters, err, vis = _record_flight(dur)
    print(f"   closed loop: lemniscate r = 2.5 m at 1.5 m/s, {dur:g} s, NMPC (RTI, nominal, "
          f"N = 25): tracking error mean {err:.3f} m, marker visible {100 * vis:.1f} %, "
          f"ticks {counters}")
    from pinnvs.learn.base import NominalADVSModel

    _print_pair(f"same {len(etas)} states, nominal model (paper), N = 25, one core",
                _replay(NominalADVSModel("paper"), etas, etads, n_ipopt))
    _print_pair("same states, nominal + MLP residual 30-64-64-24 (learned-model size stand-in)",
                _replay(MLPResidualModel(), etas, etads, max(5, n_ipopt // 3)))
    base = _baselines(dur)
    for name, b in base.items():
        extra = ""
        c = b["ctrl"]
        if hasattr(c, "e_bar"):
            extra = (f"tube e_bar {np.round(c.e_bar, 3).tolist()} (M = {c.M}), capped "
                     f"{c.tight['capped']}")
        if hasattr(c, "mass_hat_kg"):
            extra = f"m_hat {c.mass_hat_kg:.3f} kg, f_hat {c.f_hat_px:.1f} px"
        print(f"   closed loop, same flight, {name}: tracking error mean {b['err']:.3f} m, "
              f"marker visible {100 * b['vis']:.1f} %, ticks {b['counters']}; {extra}")
    print("   Table VI: one forward pass [s], lemniscate r = 2.5 m at 1.5 m/s")
    print(f"   {'algorithm':26s} {'mean':>10s} {'median':>10s} {'p99':>10s}   paper (Jetson Nano) "
          f"mean / median")
    rows = {"Proposed": {"wall": upd, "cpu": upd_cpu}}
    rows.update(base)
    for name, (pm, pmed) in PAPER_TABLE_VI.items():
        for clock in ("wall", "cpu"):
            med, p99, mean = (x * 1e-3 for x in _stats(rows[name][clock]))
            label = f"{name.split(' [')[0].lower()}, {clock}"
            print(f"   {label:26s} {mean:10.2e} {med:10.2e} {p99:10.2e}   {pm:.2e} / {pmed:.2e}")
    for clock in ("wall", "cpu"):
        pr = _stats(rows["Proposed"][clock])
        for name in base:
            b = _stats(rows[name][clock])
            print(f"   ours, {clock}: {name} / proposed: mean {b[2] / pr[2]:.2f}x, median "
                  f"{b[0] / pr[0]:.2f}x, p99 {b[1] / pr[1]:.2f}x")
    tm, tmed = PAPER_TABLE_VI["Tube MPC [27]"]
    am, amed = PAPER_TABLE_VI["Adaptive MPC [28]"]
    pm, pmed = PAPER_TABLE_VI["Proposed"]
    print(f"   the paper's own ratios: Tube / proposed {tm / pm:.1f}x mean, {tmed / pmed:.1f}x median; "
          f"Adaptive / proposed {am / pm:.1f}x mean, {amed / pmed:.1f}x median "
          f"('nearly 10 times lower')", flush=True)


if __name__ == "__main__":
    main()
