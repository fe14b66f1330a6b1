"""Training speed: the PINN against KNODE, each to the same held-out loss (issue target, Table III).

Both train at ``N_p + N_r = 4000`` and skewness ``epsilon = 1`` (``N_p = N_r = 2000``; KNODE
sees only the 2000 rows of D), by the same full-batch L-BFGS (strong Wolfe), float64, one
thread, the same 2 x 64 tanh network, side by side in one run. Each stops when its held-out
loss, the open-loop pixel RMS error at :data:`HORIZON_S` on the held-out flights
(:func:`pinnvs.learn.scoring.heldout_metric`; the one-step loss is dominated by the noise of
the measured rates), reaches the target, a fixed fraction :data:`TARGET_OF_NOMINAL` of the
nominal model's, or when it has not improved for :data:`PATIENCE` chunks of 25 iterations;
the printed figure is the wall-clock time to the target and the ratio KNODE / PINN
(target: PINN <= 60 s here, >= 2x faster than KNODE; the paper, Table III at epsilon = 1:
1193 s vs 2633 s on a laptop GPU, a ratio of 2.2).

The sets are :mod:`pinnvs.learn.data`'s P and D (simulated PID flights, ``gazebo`` and ``real``
presets; held-out flights apart). Where they cannot be made, the benchmark falls back to
:mod:`pinnvs.learn.synthetic` (nominal model + a known linear drag) and says so.
Run: ``python -m benchmarks bench_learn``.
"""
from __future__ import annotations

import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

#: the held-out target: this fraction of the nominal model's held-out open-loop error
TARGET_OF_NOMINAL = 0.6
#: the open-loop horizon of the held-out loss [s]
HORIZON_S = 0.2
#: chunks (of 25 iterations) without a 1 % improvement before a model is given up on
PATIENCE = 8
#: L-BFGS iteration budget of each model (stops earlier at the target)
MAX_ITER = 4000


def sets(total: int = 4000, epsilon: float = 1.0):
    """``(P, D, H, label)``: the physics set, ``N_r`` rows of D, the held-out flights."""
    try:
        from pinnvs.learn import data

        N_p, N_r = data.skewed_sizes(total, epsilon)
        P = data.make_physics_set(data.PhysicsConfig(N_p=N_p))
        cfg = data.default_transition_config(n_flights_per_source=8, n_held_out_per_source=2,
                                             duration_s=20.0)
        D = data.make_transition_set(cfg, progress=False)
        H = data.make_held_out_set(cfg, progress=False)
        return P, D.subset(N_r), H, "pinnvs.learn.data (simulated PID flights)"
    except Exception as exc:  # the data module missing or failing: say so, use a known truth
        from pinnvs.learn import synthetic

        N_p = N_r = total // 2
        P = synthetic.physics_set(N_p, seed=1, T_max_s=0.1)
        D = synthetic.transition_set(N_r // 50, 50, seed=2)
        H = synthetic.transition_set(10, 60, seed=3)
        return P, D, H, f"synthetic nominal + linear drag ({type(exc).__name__}: {exc})"


def run(P, D, H, target_of_nominal: float = TARGET_OF_NOMINAL, max_iter: int = MAX_ITER,
        progress: bool = False) -> dict:
    """Train both to the target; returns their histories and times."""
    import torch

    from pinnvs.learn import KNODE, PINN, KNODEConfig, NominalADVSModel, PINNConfig
    from pinnvs.learn.scoring import heldout_metric

    torch.set_num_threads(1)
    metric = heldout_metric(H, "open_loop", HORIZON_S)
    nominal = metric(NominalADVSModel())
    target = target_of_nominal * nominal
    out = {"nominal_heldout": nominal, "target": target}
    for name, model, kw in (
            ("PINN", PINN(PINNConfig(max_iter=max_iter, patience=PATIENCE)), dict(physics=P)),
            ("KNODE", KNODE(KNODEConfig(max_iter=max_iter, patience=PATIENCE)), {})):
        t0 = time.perf_counter()
        model.fit(D, heldout=metric, target_heldout=target, progress=progress, **kw)
        h = model.history
        out[name] = {"seconds": time.perf_counter() - t0, "iterations": h.iteration[-1],
                     "heldout": h.heldout[-1], "best_heldout": min(h.heldout),
                     "reached": h.heldout[-1] <= target, "stopped": h.stopped, "model": model}
    return out


def main() -> None:
    P, D, H, label = sets()
    print(f"   data: {label}; N_p = {len(P.T_s)}, N_r = {len(D.T_s)}, held-out pairs {len(H.T_s)}")
    r = run(P, D, H)
    print(f"   held-out loss (open-loop pixel RMS at {HORIZON_S} s): nominal "
          f"{r['nominal_heldout']:.4g} px, target {r['target']:.4g} px "
          f"({TARGET_OF_NOMINAL:g} x nominal)")
    for name in ("PINN", "KNODE"):
        m = r[name]
        tag = "reached" if m["reached"] else f"NOT reached (best {m['best_heldout']:.4g})"
        print(f"   {name:5s}: {m['seconds']:7.1f} s, {m['iterations']:5d} L-BFGS iterations, "
              f"held-out {m['heldout']:.4g} px {tag}; stopped: {m['stopped']}")
    p, k = r["PINN"], r["KNODE"]
    if p["reached"] and k["reached"]:
        print(f"   KNODE / PINN time to the same held-out loss: {k['seconds'] / p['seconds']:.2f}x "
              f"(target >= 2x, PINN <= 60 s; paper 2633 s / 1193 s = {2633 / 1193:.2f}x)")
    else:
        who = [n for n in ("PINN", "KNODE") if not r[n]["reached"]]
        print(f"   ratio undefined: {', '.join(who)} did not reach the target in {MAX_ITER} "
              f"iterations (or gave up after {PATIENCE} flat chunks)")


if __name__ == "__main__":
    main()
