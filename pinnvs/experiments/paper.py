"""The paper's Section VI as data: its printed numbers, the grids that reproduce them, and the
arithmetic of its claims that needs no experiment.

* :data:`PRINTED`: every number of Tables II-VII and of the text's claims, as printed;
* :func:`grid`: the specs of one item (``fig4``, ``table2``, ``table4``, ``table5`` (Fig. 5),
  ``fig6``, ``fig7``, ``table7``, and our own ``pid_reference``, ``nmpc_reference``,
  ``seed_spread``, ``pid_grid``), at full size or quick;
* :func:`arithmetic_checks`: the claims recomputed from the paper's own tables.

Where the paper leaves a setting open we choose it here, once, and say so:

* "an uncertainty of 70.38 % in its intrinsic parameters" (Section VI-D; 70.98 % in VI-F): the
  flight camera's focal length is ``1.7038`` times the nominal one (:data:`FOCAL_SCALE_70`):
  70.38 % of the nominal value, the sign the paper leaves open taken as ``+``, because at
  ``1 - 0.7038`` the 0.5 m marker is 10 px wide at 4 m, which an ArUco detector hardly finds
  (:data:`CAMERA_READINGS`, :func:`camera_reading_flights`). Applied to Table IV, Fig. 5/Table
  V and Fig. 6 (VI-F: "similar to previous procedures ... assuming an uncertainty of
  70.98 %"), not to Table II or Table VII (no uncertainty stated);
* Fig. 5-7's axes, "speed 0.5-1.5 m/s x radius 1-2.5 m": speeds 0.5, 0.75, 1, 1.25, 1.5 m/s
  (Table VII's) x radii 1, 1.5, 2, 2.5 m;
* every flight: the ``real`` effects preset (the paper's "real-time experiments" are flights
  of our simulator here), EKF-like estimator errors, the projected camera, altitude 4 m,
  length ``2 s + max(20 s, one lap)``; seeds 0-4 (the paper gives neither seeds nor spread).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .spec import ExperimentSpec

__all__ = ["PRINTED", "ITEMS", "FOCAL_SCALE_70", "CAMERA_READINGS", "SPEEDS_MPS", "RADII_M",
           "TRAJS", "EPSILONS", "GAZEBO_FRACTIONS", "grid", "flight_duration_s", "Check",
           "arithmetic_checks", "READING_CONTROLLERS", "camera_reading_flights",
           "marker_detection"]

#: the paper's "70.38 %" camera uncertainty read as a focal length 1.7038 times the nominal
FOCAL_SCALE_70 = 1.7038
#: the readings of "an uncertainty of 70.38 % in its intrinsic parameters": the flight
#: camera's focal length over the nominal one. The words give 70.38 % of the nominal value
#: either way; the third reading is 70.38 % of the *true* value (41.3 % of the nominal), an
#: earlier choice of ours
CAMERA_READINGS = {"70.38 % above the nominal (kept)": FOCAL_SCALE_70,
                   "70.38 % below the nominal": round(1.0 - 0.7038, 4),
                   "nominal 70.38 % above the true": round(1.0 / FOCAL_SCALE_70, 4)}
SPEEDS_MPS = (0.5, 0.75, 1.0, 1.25, 1.5)
RADII_M = (1.0, 1.5, 2.0, 2.5)
TRAJS = ("circle", "cardioid", "lemniscate")
#: Table II's skewness, 1 to 1/32 in a geometric progression of ratio 1/2
EPSILONS = (1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)
#: Table VII's N_r,Gazebo / N_r,Exp rows as the Gazebo share of D: 10/90 ... 90/10
GAZEBO_FRACTIONS = (0.1, 0.3, 0.5, 0.7, 0.9)

#: everything Section VI, the abstract, the contributions and the conclusion print
PRINTED: dict[str, Any] = {
    "table2": {  # %DTW vs skewness, lemniscate r = 1 m, normalised to the PID
        "epsilon": list(EPSILONS),
        "pinn": [110.39, 103.28, 70.32, 58.56, 38.22, 10.28],
        "knode": [121.45, 106.28, 80.32, 66.78, 43.19, 21.88],
    },
    "table3": {  # training time [s] vs skewness
        "epsilon": list(EPSILONS),
        "pinn": [268, 426, 551, 724, 908, 1193],
        "knode": [397, 680, 1008, 1249, 1832, 2633],
    },
    "table4": {  # %DTW, r = 2 m, 0.5 m/s, camera 70.38 % off, normalised to the nominal NMPC
        "trajectory": list(TRAJS),
        "gp": [78.0, 83.24, 92.79], "knode": [53.63, 72.18, 80.65],
        "pinn": [45.13, 46.87, 50.22],
    },
    "table5": {  # average %DTW over speed 0.5-1.5 m/s x radius 1-2.5 m
        "trajectory": list(TRAJS),
        "gp": [74.05, 83.7, 88.65], "knode": [48.7, 64.15, 73.7], "pinn": [41.6, 46.45, 46.0],
    },
    "table6": {  # latency of one forward pass [s] on a Jetson Nano
        "tube": {"mean": 9.53e-3, "median": 9.19e-3},
        "adaptive": {"mean": 3.34e-3, "median": 3.05e-3},
        "proposed": {"mean": 6.37e-4, "median": 3.15e-4},
    },
    "table7": {  # %DTW, lemniscate r = 2.5 m: rows Gazebo/Exp ratio, columns AGV speed
        "gazebo_fraction": list(GAZEBO_FRACTIONS), "speed_mps": list(SPEEDS_MPS),
        "pinn": [[43, 55, 38, 43, 69], [47, 60, 43, 48, 73], [50, 64, 47, 52, 76],
                 [55, 71, 54, 59, 83], [61, 77, 68, 63, 85]],
        "text_column_means": [51, 65, 50, 53, 77],
    },
    "fig7": {"K_mean_percent": {"circle": 65.0, "lemniscate": 126.25, "cardioid": 101.25}},
    "claims": {
        "less_data_percent": 65.0,           # abstract, contribution 1
        "more_data_percent": 97.0,           # conclusion
        "c2_vs_gp": 42.14, "c2_vs_knode": 15.85,   # contribution 2 (circle)
        "c3_vs_knode": 43.82, "c3_vs_gp": 14.57,   # contribution 3, names as printed
        "table2_reduction": 53.23,           # Section VI-C, eps = 1
        "speedup": 10.0,                     # abstract, contribution 4, VI-G: "nearly 10 x"
        "training_faster_percent": 120.0,    # conclusion ("120 % faster", Table III)
        "t3_pinn_per_doubling": 35.3, "t3_knode_per_doubling": 48.76,
        "t3_gap_low": 48.0, "t3_gap_high": 120.7,
        "camera_uncertainty_percent": [70.38, 70.98, 70.0],  # VI-D, VI-F, abstract
        "d_gazebo_share": [0.5, 0.1],        # V-A "50 % of D from Gazebo"; VI-H "10 %"
    },
}

#: the items :func:`grid` knows, in the paper's order, then ours
ITEMS = ("fig4", "table2", "table4", "table5", "fig6", "fig7", "table7",
         "pid_reference", "nmpc_reference", "seed_spread", "pid_grid")


def flight_duration_s(trajectory: str, radius_m: float, speed_mps: float,
                      quick: bool) -> float:
    """``2 s`` (the metric's transient) + one lap of the path, at least 20 s (quick: 12 s)."""
    if quick:
        return 12.0
    from ..sim.trajectories import make_trajectory
    lap = make_trajectory(trajectory, radius_m=radius_m, speed_mps=speed_mps).length_m / speed_mps
    return round(2.0 + max(20.0, lap), 1)


def _spec(trajectory, radius_m, speed_mps, quick, **kw) -> ExperimentSpec:
    return ExperimentSpec(trajectory=trajectory, radius_m=radius_m, speed_mps=speed_mps,
                          duration_s=flight_duration_s(trajectory, radius_m, speed_mps, quick),
                          quick=quick, **kw)


def grid(item: str, quick: bool) -> list[ExperimentSpec]:
    """The specs of one item (:data:`ITEMS`), quick (small) or full size.

    The learned-model items name ``pinn``, ``knode``, ``gp``, ``datadriven`` with the NMPC;
    ``fig7`` is the Fig. 6 grid of the data-driven net at the sizes the bisection of
    :func:`pinnvs.experiments.datafactor.data_factor` visits first (its later steps depend
    on the results). Our ``pid_*`` items need nothing learned.
    """
    seeds = range(1) if quick else range(5)
    if item == "fig4":
        return [_spec("lemniscate", 1.0, 0.5, quick, controller="nmpc", model="pinn",
                      reference="nmpc", seed=0)]
    if item == "table2":
        eps = (1 / 32, 1 / 4, 1.0) if quick else EPSILONS
        return [_spec("lemniscate", 1.0, 0.5, quick, controller="nmpc", model=m, epsilon=e,
                      reference="pid", seed=s)
                for m in ("pinn", "knode") for e in eps for s in seeds]
    if item == "table4":
        return [_spec(tr, 2.0, 0.5, quick, controller="nmpc", model=m,
                      focal_scale=FOCAL_SCALE_70, reference="nmpc", seed=s)
                for m in ("gp", "knode", "pinn") for tr in TRAJS for s in seeds]
    speeds = (0.5, 1.5) if quick else SPEEDS_MPS
    radii = (1.0, 2.5) if quick else RADII_M
    if item in ("table5", "fig6", "fig7"):
        models = {"table5": ("gp", "knode", "pinn"), "fig6": ("datadriven", "pinn"),
                  "fig7": ("datadriven",)}[item]
        sizes = {"fig7": (4000, 8000)}.get(item, (4000,))
        return [_spec(tr, r, v, quick, controller="nmpc", model=m, n_total=n,
                      focal_scale=FOCAL_SCALE_70, reference="nmpc", seed=s)
                for m in models for n in sizes for tr in TRAJS for v in speeds for r in radii
                for s in seeds[:1 if quick else 3]]
    if item == "table7":
        fr = (0.1, 0.9) if quick else GAZEBO_FRACTIONS
        return [_spec("lemniscate", 2.5, v, quick, controller="nmpc", model="pinn",
                      gazebo_fraction=g, reference="nmpc", seed=s)
                for g in fr for v in speeds for s in seeds]
    if item == "pid_reference":   # the PID runs Table II divides by, and its 70 % camera twin
        return [_spec("lemniscate", 1.0, 0.5, quick, seed=s, focal_scale=f)
                for f in (1.0, FOCAL_SCALE_70) for s in seeds]
    if item == "nmpc_reference":   # Tables IV-VII divide by these: the NMPC, nominal model
        table4 = [_spec(tr, 2.0, 0.5, quick, controller="nmpc", focal_scale=FOCAL_SCALE_70,
                        reference="nmpc", seed=s)
                  for tr in (("lemniscate",) if quick else TRAJS) for s in seeds]
        table2 = [_spec("lemniscate", 1.0, 0.5, quick, controller="nmpc", reference="nmpc",
                        seed=s) for s in seeds]      # Table II's flight, beside the PID
        return table4 + table2
    if item == "seed_spread":
        n = 5 if quick else 20
        return [_spec("lemniscate", 1.0, 0.5, quick, seed=s) for s in range(n)]
    if item == "pid_grid":   # the image PID over Fig. 5's grid, calibrated camera
        return [_spec(tr, r, v, quick, seed=0)
                for tr in TRAJS for v in speeds for r in radii]
    raise ValueError(f"unknown item '{item}'; items: {', '.join(ITEMS)}")


# -- the paper's arithmetic ------------------------------------------------------------------

@dataclass(frozen=True)
class Check:
    """A claim recomputed from the paper's own numbers.

    Attributes:
        claim: what the paper says (short).
        where: the section / table it is printed in.
        printed: the paper's number.
        recomputed: ours, from the paper's tables.
        how: the formula, in words.
        holds: whether printed and recomputed agree to the printed precision (to its last
            digit, rounded or truncated; "nearly 10 times": within 15 %).
    """

    claim: str
    where: str
    printed: float
    recomputed: float
    how: str
    holds: bool


#: "nearly 10 times" read as within 15 % of 10
NEARLY = 0.15


def _reduction(ours: float, theirs: float) -> float:
    """Relative reduction ``100 (theirs - ours) / theirs`` [%]."""
    return 100.0 * (theirs - ours) / theirs


def _agrees(printed: float, value: float) -> bool:
    """Equal to the printed number's last digit (rounded or truncated)."""
    s = f"{printed}"
    decimals = len(s.split(".")[1]) if "." in s and not s.endswith(".0") else 0
    q = 10.0 ** decimals
    return (round(value * q) == round(printed * q)
            or math.floor(value * q + 1e-9) == round(printed * q))


def arithmetic_checks() -> list[Check]:
    """Every claim of the paper that its own tables decide (no experiment needed)."""
    P, C = PRINTED, PRINTED["claims"]
    t2, t3, t4, t5, t6, t7 = (P[k] for k in ("table2", "table3", "table4", "table5",
                                              "table6", "table7"))
    out: list[Check] = []

    def add(claim, where, printed, value, how, tol=None):
        holds = (_agrees(printed, value) if tol is None
                 else abs(value - printed) <= tol * abs(printed))
        out.append(Check(claim, where, float(printed), float(value), how, holds))

    add("PINN reduces %DTW against KNODE-MPC at eps = 1 by 53.23 %", "VI-C, Table II",
        C["table2_reduction"], _reduction(t2["pinn"][-1], t2["knode"][-1]),
        "100 (21.88 - 10.28) / 21.88")
    add("42.14 % more accurate than GP-MPC (circle, 70 % camera uncertainty)",
        "contribution 2, Table IV", C["c2_vs_gp"], _reduction(t4["pinn"][0], t4["gp"][0]),
        "100 (78 - 45.13) / 78")
    add("15.85 % more accurate than KNODE-MPC (circle)", "contribution 2, Table IV",
        C["c2_vs_knode"], _reduction(t4["pinn"][0], t4["knode"][0]),
        "100 (53.63 - 45.13) / 53.63")
    add("43.82 % more accurate than KNODE-MPC (as printed)", "contribution 3, Table V",
        C["c3_vs_knode"], _reduction(t5["pinn"][0], t5["knode"][0]),
        "100 (48.7 - 41.6) / 48.7 (Table V, circle, KNODE)")
    add("43.82 %: the same figure against GP-MPC", "contribution 3, Table V",
        C["c3_vs_knode"], _reduction(t5["pinn"][0], t5["gp"][0]),
        "100 (74.05 - 41.6) / 74.05 (Table V, circle, GP)")
    add("14.57 % more accurate than GP-MPC (as printed)", "contribution 3, Table V",
        C["c3_vs_gp"], _reduction(t5["pinn"][0], t5["gp"][0]),
        "100 (74.05 - 41.6) / 74.05 (Table V, circle, GP)")
    add("14.57 %: the same figure against KNODE-MPC", "contribution 3, Table V",
        C["c3_vs_gp"], _reduction(t5["pinn"][0], t5["knode"][0]),
        "100 (48.7 - 41.6) / 48.7 (Table V, circle, KNODE)")
    for j, v in enumerate(t7["speed_mps"]):
        col = [row[j] for row in t7["pinn"]]
        add(f"Table VII average at {v:g} m/s is ~{t7['text_column_means'][j]}", "VI-H",
            t7["text_column_means"][j], sum(col) / len(col), f"mean of the {v:g} m/s column")
    tm = t6["tube"]["mean"] / t6["proposed"]["mean"]
    am = t6["adaptive"]["mean"] / t6["proposed"]["mean"]
    add("nearly 10x faster than Tube MPC (means)", "VI-G, Table VI", C["speedup"], tm,
        "9.53e-3 / 6.37e-4", tol=NEARLY)
    add("nearly 10x faster than Adaptive MPC (means)", "VI-G, Table VI", C["speedup"], am,
        "3.34e-3 / 6.37e-4", tol=NEARLY)
    add("nearly 10x faster (median latencies, Tube)", "VI-G, Table VI", C["speedup"],
        t6["tube"]["median"] / t6["proposed"]["median"], "9.19e-3 / 3.15e-4", tol=NEARLY)
    add("nearly 10x faster (median latencies, Adaptive)", "VI-G, Table VI", C["speedup"],
        t6["adaptive"]["median"] / t6["proposed"]["median"], "3.05e-3 / 3.15e-4", tol=NEARLY)
    add("nearly 10x: the mean of the two mean ratios", "VI-G, Table VI", C["speedup"],
        (tm + am) / 2.0, "(14.96 + 5.24) / 2", tol=NEARLY)
    K = P["fig7"]["K_mean_percent"]
    add("97 % more data on average (conclusion)", "VII, Fig. 7", C["more_data_percent"],
        sum(K.values()) / 3.0, "(65 + 126.25 + 101.25) / 3")
    add("65 % less labelled data (abstract): K = 65 % more data means the PINN needs "
        "1 / 1.65 of it", "abstract, contribution 1, Fig. 7", C["less_data_percent"],
        100.0 * (1.0 - 1.0 / (1.0 + K["circle"] / 100.0)), "100 (1 - 1 / 1.65)")
    add("65 % less data, with the 97 % average in place of the circle's 65 %", "abstract",
        C["less_data_percent"], 100.0 * (1.0 - 1.0 / (1.0 + sum(K.values()) / 300.0)),
        "100 (1 - 1 / 1.975)")
    gaps = [100.0 * (k - p) / p for p, k in zip(t3["pinn"], t3["knode"])]
    add("training-time gap 48 % at eps = 1/32", "VI-C, Table III", C["t3_gap_low"], gaps[0],
        "100 (397 - 268) / 268")
    add("training-time gap 120.7 % at eps = 1 ('120 % faster training')", "VI-C, VII, "
        "Table III", C["t3_gap_high"], gaps[-1], "100 (2633 - 1193) / 1193")
    for name, key in (("pinn", "t3_pinn_per_doubling"), ("knode", "t3_knode_per_doubling")):
        ts = t3[name]
        steps = [100.0 * (b - a) / a for a, b in zip(ts, ts[1:])]
        add(f"{name.upper()} training time grows {C[key]} % per doubling of eps "
            "(mean of the five steps)", "VI-C, Table III", C[key], sum(steps) / len(steps),
            "mean of 100 (t[k+1] - t[k]) / t[k]")
        add(f"{name.upper()}: the same as a geometric mean", "VI-C, Table III", C[key],
            100.0 * ((ts[-1] / ts[0]) ** (1 / 5) - 1.0), "100 ((t[1] / t[1/32])^(1/5) - 1)")
    return out


# -- which camera is "70.38 % off" -------------------------------------------------------------

#: the reference controllers flown on each reading, and how they get the camera's focal length:
#: the nominal one, or the online estimate from the marker's size and the range sensor
#: (:class:`pinnvs.measured.MarkerFocalEstimator`); the NMPC's "calibrated" also hands its
#: nominal model the pixels the nominal camera would see (``nominal_pixels``)
READING_CONTROLLERS = {"PID, nominal f": ("pid", {}),
                       "PID, f estimated": ("pid", {"focal_from_marker": True}),
                       "NMPC, nominal f": ("nmpc", {}),
                       "NMPC, f estimated": ("nmpc", {"focal_from_marker": True,
                                                      "nominal_pixels": True})}


def camera_reading_flights(quick: bool, trajectories=None, seed: int = 0,
                           progress: bool = False) -> list[dict]:
    """Table IV's flight (radius 2 m, 0.5 m/s, the ``real`` preset, EKF-like estimates) with
    each camera of :data:`CAMERA_READINGS` and each controller of :data:`READING_CONTROLLERS`
    (the NMPC on the nominal model). Quick: the lemniscate only, 8 s; full: the three paths at
    Table IV's length. Not cached (the controllers' options are not part of a spec).

    Returns one dict a flight: ``reading``, ``focal_scale``, ``controller``, ``trajectory``,
    ``dtw_m`` [m] (judged on the exact track), ``visible`` (share of samples with the
    marker in view), ``focal_scale_est`` (the estimate at the end; 1 for the nominal f) and
    ``focal_scale_true`` (the camera's, with the preset's own draw: for judging only).
    """
    from ..control.mpc.controller import NMPCController
    from ..control.pid import ImagePID
    from ..progress import tqdm
    from .metrics import DEFAULT_DTW, track_dtw
    from .runner import fly_spec

    trajs = trajectories or (("lemniscate",) if quick else TRAJS)
    jobs = [(name, f, cname, tr) for name, f in CAMERA_READINGS.items()
            for cname in READING_CONTROLLERS for tr in trajs]
    out = []
    for name, f, cname, tr in tqdm(jobs, disable=not progress, desc="camera readings"):
        kind, kw = READING_CONTROLLERS[cname]
        spec = ExperimentSpec(trajectory=tr, radius_m=2.0, speed_mps=0.5, focal_scale=f,
                              controller=kind, reference=kind, seed=seed, quick=quick,
                              duration_s=8.0 if quick else flight_duration_s(tr, 2.0, 0.5,
                                                                             False))
        if kind == "pid":
            ctrl = ImagePID(altitude_m=spec.altitude_m, **kw)
        else:
            from ..learn import NominalADVSModel
            ctrl = NMPCController(NominalADVSModel(), altitude_m=spec.altitude_m, **kw)
        log = fly_spec(spec, ctrl, record_effects=True)
        true = 1.0
        for e in log.meta.get("effects", []):      # the preset's own focal error, and ours
            if str(e).startswith("camera_focal(scale="):
                true *= float(str(e)[len("camera_focal(scale="):-1])
        if kind == "pid":
            est = ctrl.focal.scale if ctrl.focal is not None else 1.0
        else:
            est = ctrl.estimator.focal_scale_est
        out.append({"reading": name, "focal_scale": f, "controller": cname, "trajectory": tr,
                    "dtw_m": float(track_dtw(log.truth, DEFAULT_DTW)),
                    "visible": float(log.col("visible").mean()),
                    "focal_scale_est": float(est), "focal_scale_true": true})
    return out


def marker_detection(duration_s: float = 1.0, seed: int = 0) -> list[dict]:
    """The rendered camera (MuJoCo + ArUco) hovering 4 m over the still marker with each
    camera of :data:`CAMERA_READINGS` and the calibrated one: the share of frames in which the
    detector finds the marker and its side in the image [px] (the projected camera of every
    other flight finds any marker, however small)."""
    import numpy as np

    from ..sim.runner import fly

    out = []
    for name, f in {"calibrated": 1.0, **CAMERA_READINGS}.items():
        log = fly("circle", radius_m=1.0, speed_mps=0.0, duration_s=duration_s, seed=seed,
                  camera="rendered", effects=[f"camera_focal:scale={f!r}"] if f != 1.0 else [])
        uv = log.pixels.reshape(len(log.t), -1, 2)
        seen = log.col("visible") > 0.5
        side = np.linalg.norm(uv[seen, 0] - uv[seen, 1], axis=1)
        out.append({"reading": name, "focal_scale": f,
                    "detected": float(seen.mean()),
                    "side_px": float(side.mean()) if side.size else float("nan")})
    return out
