"""NMPC speed: the real-time iteration against IPOPT to convergence, and Table VI's row.

1. A closed-loop flight of the NMPC (real-time iteration, nominal model, N = 25 stages of
   20 ms) over the lemniscate of radius 2.5 m at 1.5 m/s (Section VI-G's scenario), timing
   each controller update (state estimate + solve + command: "one forward pass") and keeping
   the states each solve was given.
2. The same sequence of states replayed through a fresh real-time iteration and through IPOPT
   (exact Hessian, tol 1e-8, each warm-started from its own shifted previous solution), per
   step, side by side: median / p99 / mean and the ratios.
3. The same replay with a learned model of the results' size: a PINN (:class:`pinnvs.learn.PINN`,
   64-64 tanh, the flow-map form) trained briefly on synthetic P and D (:func:`bench_pinn`; its
   weights a trained network's, not random), its flow map and Jacobians in the C kernel of
   ``model_kernels.c`` (weights as data). For both models, side by side on the same states:
   the real-time iteration as it runs now (one C call for the QP part, ``pinnvs_rti_qp``), the
   same with move blocking (8 blocks), the path before (the QP in NumPy, ``qp="numpy"``, the
   PINN's Jacobians by NumPy), and IPOPT; where the RTI's time goes (the model's F and J, the
   C kernel's phases, the Python around them); the targets of the ROADMAP (median <= 0.5 ms,
   p99 <= 1.5 ms, >= 100x IPOPT).
4. Per-model build cost of the model's derivatives (``StageDerivatives``, fresh models of each
   kind: PINN, data-driven, KNODE, GP): the weights are data of a kernel compiled once, so a new
   model costs seconds (the nominal physics is compiled once per nominal model).
5. Table VI: our "proposed" row (mean, median, p99 of the controller update during the flight)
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


def bench_pinn(quick: bool):
    """A PINN of the results' architecture (64-64 tanh) trained briefly (L-BFGS, seeded) on
    synthetic P and D: a stand-in with trained weights for timing (its accuracy is not judged)."""
    from pinnvs.learn.flow import PINN, PINNConfig
    from pinnvs.learn.synthetic import physics_set, transition_set

    P = physics_set(2000, seed=1, T_max_s=0.02)
    D = transition_set(40, 10, seed=2)
    it = 150 if quick else 400      # a briefly trained one is not smooth enough for IPOPT
    return PINN(PINNConfig(hidden=(64, 64), max_iter=it, chunk=it)).fit(D, physics=P,
                                                                          progress=False)


#: move blocking of the blocked RTI variant [blocks over N = 25 stages]
BLOCKS = 8


def _rti_variants(model):
    from pinnvs.control.mpc.problem import MPCProblem
    from pinnvs.control.mpc.rti import RTISolver
    from pinnvs.learn.base import NominalADVSModel

    P = MPCProblem(model)
    before = "compiled" if isinstance(model, NominalADVSModel) else "model"
    return P, {"RTI": RTISolver(P),
               f"RTI, {BLOCKS} blocks": RTISolver(P, blocks=BLOCKS),
               "RTI before (NumPy QP)": RTISolver(P, derivatives=before, qp="numpy")}


def _replay(model, etas, etads, n_ipopt: int) -> dict:
    """Per-step times [s] of the RTI variants and of IPOPT over the same states (IPOPT on the
    first ``n_ipopt``), each warm-started from its own shifted previous solution; the phases of
    the RTI's step; and the gap of each RTI's plan cost to IPOPT's on those states."""
    from pinnvs.control.mpc.ipopt import IpoptSolver

    P, rtis = _rti_variants(model)
    ip = IpoptSolver(P)
    for r in rtis.values():
        r.step(etas[0], etads[0])        # first call: buffers, maps
        r.reset()
    ip.solve(etas[0], etads[0])          # builds the NLP
    out = {"rti": {}, "backend": rtis["RTI"].derivs.backend, "phases": []}
    J_rti = {}
    for rep in range(2):                 # the methods interleaved, twice; the second counts
        for name, r in rtis.items():
            r.reset()
            t, c, J = [], [], []
            for e, ed in zip(etas, etads):
                t0, c0 = time.perf_counter(), time.process_time()
                plan = r.step(e, ed)
                t.append(time.perf_counter() - t0)
                c.append(time.process_time() - c0)
                J.append(plan.J)
                if rep and name == "RTI":
                    i = plan.info
                    out["phases"].append((i.get("derivs_s", np.nan), *i.get("c_phases_s", ()),
                                          i.get("wall_s", np.nan)))
            out["rti"][name] = (t, c)
            J_rti[name] = np.array(J)
    t_ip, c_ip, J_ip, warm, status = [], [], [], None, []
    for e, ed in zip(etas[:n_ipopt], etads[:n_ipopt]):
        t0, c0 = time.perf_counter(), time.process_time()
        plan = ip.solve(e, ed, warm=None if warm is None else warm.shifted())
        t_ip.append(time.perf_counter() - t0)
        c_ip.append(time.process_time() - c0)
        J_ip.append(plan.J)
        status.append(plan.success)
        warm = plan
    out["ipopt"] = (t_ip, c_ip)
    out["ipopt_converged"] = int(sum(status))
    out["gap"] = {k: (v[:n_ipopt] - np.array(J_ip)) / np.array(J_ip) for k, v in J_rti.items()}
    return out


def _print_pair(title: str, r: dict) -> None:
    print(f"   {title}")
    print(f"   {'method (' + r['backend'] + ' derivatives)':44s} {'median ms':>10s} {'p99 ms':>9s} "
          f"{'mean ms':>9s} {'steps':>6s}")
    for k, clock in enumerate(("wall", "cpu")):
        b = _stats(r["ipopt"][k])
        for name, tc in r["rti"].items():
            a = _stats(tc[k])
            print(f"   {name + ', ' + clock:44s} {a[0]:10.3f} {a[1]:9.3f} {a[2]:9.3f} "
                  f"{len(tc[k]):6d}")
        print(f"   {'IPOPT to convergence, ' + clock:44s} {b[0]:10.1f} {b[1]:9.1f} {b[2]:9.1f} "
              f"{len(r['ipopt'][k]):6d}   ({r['ipopt_converged']} converged)")
        for name, tc in r["rti"].items():
            a = _stats(tc[k])
            print(f"   ratio IPOPT / {name} ({clock}): median {b[0] / a[0]:.0f}x, p99 "
                  f"{b[1] / a[1]:.0f}x, mean {b[2] / a[2]:.0f}x")
        a0, a1 = _stats(r["rti"]["RTI before (NumPy QP)"][k]), _stats(r["rti"]["RTI"][k])
        print(f"   RTI before / now ({clock}): median {a0[0] / a1[0]:.1f}x, p99 "
              f"{a0[1] / a1[1]:.1f}x   (targets, RTI: median <= 0.5 ms, p99 <= 1.5 ms, >= 100x "
              f"IPOPT)")
    ph = np.array(r["phases"]) * 1e3
    if ph.ndim == 2 and ph.shape[1] == 6:
        med = np.median(ph, axis=0)
        glue = np.median(ph[:, 5] - ph[:, :5].sum(axis=1))
        print(f"   where the RTI's step goes (wall, median ms): model F and J {med[0]:.3f}, "
              f"sensitivities {med[1]:.3f}, condensing {med[2]:.3f}, box QP {med[3]:.3f}, "
              f"update + cost {med[4]:.3f}, Python around them {glue:.3f} (solve {med[5]:.3f})")
    for name, g in r["gap"].items():
        print(f"   {name}: plan cost above IPOPT's on the same states: median "
              f"{100 * np.median(g):.3f} %, p90 {100 * np.percentile(g, 90):.3f} %")
    print("", flush=True)


def _build_costs(quick: bool) -> None:
    """Build time of each learned model kind's derivatives (a fresh, newly trained model)."""
    from pinnvs.control.mpc.codegen import StageDerivatives
    from pinnvs.learn.flow import PINN, DataDrivenNet, PINNConfig
    from pinnvs.learn.gp import GPConfig, GPModel
    from pinnvs.learn.knode import KNODE, KNODEConfig
    from pinnvs.learn.synthetic import physics_set, transition_set

    D = transition_set(40, 10, seed=3)
    P = physics_set(400, seed=4, T_max_s=0.02)
    it = 10
    makers = {"PINN 64-64": lambda: PINN(PINNConfig(hidden=(64, 64), max_iter=it, chunk=it,
                                                     seed=1)).fit(D, physics=P, progress=False),
              "data-driven 64-64": lambda: DataDrivenNet(PINNConfig(
                  hidden=(64, 64), max_iter=it, chunk=it, seed=1)).fit(D, progress=False),
              "KNODE 64-64": lambda: KNODE(KNODEConfig(hidden=(64, 64), max_iter=it, chunk=it,
                                                       seed=1)).fit(D, progress=False),
              "GP, 300 inducing": lambda: GPModel(GPConfig(n_inducing=300, train_iter=5)).fit(D)}
    print("   per-model build of the NMPC's model derivatives (fresh models; the weights are "
          "data, the nominal physics compiled once per nominal model):")
    for name, make in makers.items():
        m = make()
        for k in range(2):
            t0, c0 = time.perf_counter(), time.process_time()
            d = StageDerivatives(m, 0.02)
            print(f"   {name:20s} {'first' if k == 0 else 'again':5s} backend {d.backend:8s} "
                  f"{time.perf_counter() - t0:7.2f} s wall, {time.process_time() - c0:6.2f} s "
                  f"CPU")
    print("", flush=True)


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
    _print_pair("same states, PINN 31-64-64-24 tanh (bench_pinn), N = 25, one core",
                _replay(bench_pinn(quick), etas, etads, 3 if quick else 10))
    _build_costs(quick)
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
