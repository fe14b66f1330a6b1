"""Closed-loop reliability of the NMPC over the envelope (seeded random starts, the simulator).

:func:`pinnvs.control.mpc.flights.reliability_sweep` checks the *solver* from envelope states;
this module flies the whole loop: the :class:`~.controller.NMPCController` (real-time
iteration, nominal model by default) in the MuJoCo simulator (:func:`pinnvs.sim.runner.fly`,
projected camera), from seeded random initial conditions of the *vehicle*:

* :func:`random_initial_conditions`: the marker's centre anywhere in the image (a pixel drawn
  uniformly over the 320 x 240 image) with all four corners inside, the camera 1-8 m above the
  marker, velocities up to 1.5 m/s per axis, roll and pitch up to 20 deg, any yaw, body rates
  up to 1 rad/s per axis. The vehicle's position is solved from the drawn pixel and attitude,
  and the start is accepted only if the simulator's own projected camera sees every corner.
* :func:`fly_initial_condition`: one short flight (default 8 s) from one start, over a
  *parked* AGV (a static target, so that "converged to the desired image" is defined: the
  marker centred at the desired height, at rest), with every command audited
  (:class:`CommandAudit`).
* :func:`reliability_flights`: many of them, counted (:data:`COUNTS`): a non-finite number in
  the log's state or command columns or in any command sent; an NMPC input outside the box
  ``U`` applied; a thrust command of the NMPC outside ``[0, 4 f_max]`` (and, apart, of the
  image PID flying as the fallback, which does not clip its thrust to the rotors: the plant
  clips each rotor); an attitude setpoint of the NMPC tilted beyond ``U``'s 20 deg; ticks by command source (solver, shifted plan, PID); the marker
  lost (a tick without it after the start) and whether the flight converged.
* faults (``fault=``): ``"solver"`` makes a seeded share of the solves raise or return a NaN
  plan (:class:`FaultySolver`), ``"nan_model"`` flies a prediction model whose every output is
  NaN (:class:`NaNModel`): the fallbacks must take every one of them, and nothing non-finite
  may reach the motors.

``python -m pinnvs.control.mpc.reliability --n 1000`` runs the full count in chunks of 50
starts, each written atomically to ``build/reliability/`` (an interrupted count resumes), and
the NMPC chapter reads them at full size (:func:`cached_flights`).
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ...params import TABLE_I
from ..base import Command, Controller, Observation

__all__ = ["InitialCondition", "random_initial_conditions", "CommandAudit", "FaultySolver",
           "NaNModel", "fly_initial_condition", "reliability_flights", "summarize", "COUNTS", "CHUNK",
           "CONVERGED_PX", "CONVERGED_H_M", "CONVERGED_V_MPS", "cached_flights", "main"]

#: converged: marker centroid within this of the image centre [px] ...
CONVERGED_PX = 10.0
#: ... the camera within this of the desired height above the marker [m] ...
CONVERGED_H_M = 0.10
#: ... and the vehicle slower than this [m/s], at every row of the flight's last 0.5 s
CONVERGED_V_MPS = 0.15

#: the counters of :func:`summarize` (flights with at least one such event, except ``ticks_*``)
COUNTS = ("flights", "nonfinite", "u_outside_U", "thrust_outside", "tilt_outside",
          "pid_thrust_outside",
          "with_fallback", "with_shifted_plan", "with_pid_fallback", "marker_lost",
          "lost_after_first_solve", "visible_at_end",
          "converged", "status_not_ok", "injected", "failures_caught")


# --- initial conditions -------------------------------------------------------------------------
@dataclass(frozen=True)
class InitialCondition:
    """One start of the vehicle (all world frame, ENU; the AGV parked at the path's start).

    Attributes:
        offset_m: vehicle's horizontal position minus the AGV's centre (x, y) [m].
        altitude_m: vehicle's height above the ground [m].
        v_world_mps: velocity (3,) [m/s]; tilt_rad: (roll, pitch) [rad]; yaw_rad [rad];
        w_body_radps: body rate (3,) [rad/s];
        uv_px: the marker centre's drawn pixel (2,) [px, from the principal point];
        h_cam_m: the drawn camera height above the marker [m].
    """

    offset_m: tuple
    altitude_m: float
    v_world_mps: tuple
    tilt_rad: tuple
    yaw_rad: float
    w_body_radps: tuple
    uv_px: tuple
    h_cam_m: float


def _static_path(trajectory: str = "circle", radius_m: float = 1.0):
    from ...sim.trajectories import make_trajectory
    return make_trajectory(trajectory, radius_m=radius_m, speed_mps=0.0)


def random_initial_conditions(n: int, seed: int = 0, h_range_m=(1.0, 8.0),
                              v_max_mps: float = 1.5, tilt_max_rad: float = math.radians(20.0),
                              rate_max_radps: float = 1.0, params=TABLE_I,
                              trajectory: str = "circle", radius_m: float = 1.0,
                              max_tries: int = 100) -> list[InitialCondition]:
    """``n`` seeded starts over the envelope (module docstring); the same seed, the same starts.

    For each draw (camera height ``h``, marker-centre pixel ``(u, v)`` uniform over the image,
    roll, pitch, yaw, velocity, body rate) the camera is put on the pixel's ray at height ``h``
    above the marker's centre and the vehicle below it by the mount's lever arm; the draw is
    kept when the simulator's projected camera (:class:`pinnvs.sim.vision.ProjectedCamera`)
    sees all four corners inside the image, else redrawn (at most ``max_tries`` times a start).
    """
    from ...frames import euler_to_rotmat
    from ...sim.plant import Plant
    from ...sim.vision import ProjectedCamera

    if n < 0:
        raise ValueError(f"n must be >= 0 starts, got {n}")
    lo, hi = (float(x) for x in h_range_m)
    if not 0 < lo <= hi:
        raise ValueError(f"h_range_m must be 0 < lo <= hi [m], got {h_range_m!r}")
    path = _static_path(trajectory, radius_m)
    cam = params.camera
    rng = np.random.default_rng(seed)
    out: list[InitialCondition] = []
    plant = Plant(params=params, agv_trajectory=path)
    try:
        view = ProjectedCamera(plant)
        R_bc = np.asarray(plant.camera_truth.R_body_cam, dtype=float)
        t_bc = np.asarray(plant.camera_truth.t_body_cam_m, dtype=float)
        f = float(plant.camera_truth.f_px)
        x0, y0 = path.position(0.0)
        marker = np.array([x0, y0, plant.geometry.agv_top_m])
        while len(out) < n:
            for _ in range(max_tries):
                h = rng.uniform(lo, hi)
                uv = rng.uniform(-0.5, 0.5, 2) * [cam.width_px, cam.height_px]
                roll, pitch = rng.uniform(-tilt_max_rad, tilt_max_rad, 2)
                yaw = rng.uniform(-math.pi, math.pi)
                v = rng.uniform(-v_max_mps, v_max_mps, 3)
                w = rng.uniform(-rate_max_radps, rate_max_radps, 3)
                R_wb = euler_to_rotmat(roll, pitch, yaw)
                ray = R_wb @ R_bc @ np.array([uv[0] / f, uv[1] / f, 1.0])
                if ray[2] >= -1e-6:
                    continue
                p_cam = marker - (h / -ray[2]) * ray
                p = p_cam - R_wb @ t_bc
                plant.reset(p_world=p, v_world=v, euler_rad=(roll, pitch, yaw), w_body_radps=w)
                if not view.observe().visible:
                    continue
                out.append(InitialCondition(
                    (float(p[0] - x0), float(p[1] - y0)), float(p[2]), tuple(map(float, v)),
                    (float(roll), float(pitch)), float(yaw), tuple(map(float, w)),
                    tuple(map(float, uv)), float(h)))
                break
            else:
                raise RuntimeError(f"no start with the marker in view in {max_tries} draws "
                                   "(is the envelope consistent with the image?)")
    finally:
        plant.close()
    return out


# --- what is flown -------------------------------------------------------------------------------
class CommandAudit(Controller):
    """Wraps a controller and checks every :class:`~pinnvs.control.base.Command` it sends.

    Per tick it keeps the thrust [N], the attitude setpoint's tilt [rad] (NaN for a rate or
    moment setpoint) and whether every number of the command is finite; everything else is
    the wrapped controller's (``rate_hz``, ``name``, ``sidecar_info``, ``history``, ...).
    """

    def __init__(self, inner: Controller):
        self.inner = inner
        self.rate_hz = getattr(inner, "rate_hz", 50.0)
        self.name = getattr(inner, "name", "controller")
        self.records: list[tuple[float, float, bool]] = []

    def __getattr__(self, item):        # only called for what this class does not have
        return getattr(self.__dict__["inner"], item)

    def reset(self) -> None:
        self.inner.reset()
        self.records = []

    @property
    def finished(self) -> bool:
        return self.inner.finished

    @property
    def sidecar_info(self):
        return getattr(self.inner, "sidecar_info", None)

    def update(self, obs: Observation) -> Command:
        cmd = self.inner.update(obs)
        nums = [cmd.thrust_N]
        tilt = math.nan
        for part in (cmd.q_des_wb, cmd.w_des_body, cmd.moments_body_Nm):
            if part is not None:
                nums.extend(np.asarray(part, dtype=float).ravel().tolist())
        if cmd.yaw_rate_des is not None:
            nums.append(float(cmd.yaw_rate_des))
        finite = all(math.isfinite(x) for x in nums)
        if cmd.q_des_wb is not None and finite:
            q = np.asarray(cmd.q_des_wb, dtype=float)
            q = q / np.linalg.norm(q)
            # the body z axis's angle to the world z: cos(tilt) = 1 - 2 (qx^2 + qy^2)
            tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2))))
        self.records.append((float(cmd.thrust_N), tilt, finite))
        return cmd


class FaultySolver:
    """A solver that fails on purpose: each solve, with probability ``p_raise`` it raises, else
    with probability ``p_nan`` its plan's inputs are NaN (seeded); ``injected`` counts both."""

    def __init__(self, solver, p_raise: float = 0.05, p_nan: float = 0.05, seed: int = 0):
        self.solver, self.p_raise, self.p_nan = solver, float(p_raise), float(p_nan)
        self.problem = solver.problem
        self.rng = np.random.default_rng(seed)
        self.injected = 0

    def reset(self) -> None:
        if hasattr(self.solver, "reset"):
            self.solver.reset()

    def solve(self, eta0, eta_d, N=None, warm=None):
        x = self.rng.uniform()
        if x < self.p_raise:
            self.injected += 1
            raise RuntimeError("injected solver failure")
        plan = self.solver.solve(eta0, eta_d, N, warm)
        if x < self.p_raise + self.p_nan:
            self.injected += 1
            plan.U[:] = np.nan
        return plan


def NaNModel():
    """A broken prediction model: the nominal model (Eq. 15) times NaN, so every prediction is
    NaN (a learned model gone wrong). A function returning an instance, so the class stays
    private to this module."""
    from ...learn.base import NominalADVSModel

    class _NaNModel(NominalADVSModel):
        def __init__(self):
            super().__init__("paper")
            self.name = "nan-model"

        def step(self, eta, u, T):
            return super().step(eta, u, T) * float("nan")

    return _NaNModel()


def make_controller(fault: str | None = None, seed: int = 0, **kw):
    """The NMPC flown here (RTI, nominal model, fixed N = 25, as in the tracking flights),
    with the fault injected: ``None``, ``"solver"`` (:class:`FaultySolver`) or ``"nan_model"``
    (:func:`NaNModel`, CasADi derivatives: the compiled path is for working models)."""
    from .controller import NMPCController

    if fault is None:
        return NMPCController(**kw)
    if fault == "solver":
        ctrl = NMPCController(**kw)
        ctrl.solver = FaultySolver(ctrl.solver, seed=seed)
        return ctrl
    if fault == "nan_model":
        return NMPCController(model=NaNModel(), derivatives="casadi", **kw)
    raise ValueError(f"fault must be None, 'solver' or 'nan_model', got {fault!r}")


def _converged_from(t, ok, window_s: float = 0.5) -> float:
    """The first time from which ``ok`` holds to the end (NaN if never, or if the last
    ``window_s`` seconds are not all ``ok``)."""
    if not len(ok) or not ok[-1]:
        return math.nan
    bad = np.flatnonzero(~ok)
    i = 0 if not bad.size else int(bad[-1]) + 1
    return float(t[i]) if t[-1] - t[i] >= window_s - 1e-9 else math.nan


def fly_initial_condition(ctrl, ic: InitialCondition, duration_s: float = 8.0, seed: int = 0,
                          h_des_m: float | None = None, trajectory: str = "circle",
                          radius_m: float = 1.0) -> dict:
    """Fly ``ctrl`` (an :class:`~.controller.NMPCController`, reused: ``fly`` resets it) from
    ``ic`` over the parked AGV for ``duration_s`` [s]; return one row of counts (see
    :func:`reliability_flights`)."""
    from ...sim.runner import fly

    audit = ctrl if isinstance(ctrl, CommandAudit) else CommandAudit(ctrl)
    nmpc = audit.inner
    inj0 = getattr(nmpc.solver, "injected", 0)
    log = fly(trajectory=_static_path(trajectory, radius_m), altitude_m=ic.altitude_m,
              duration_s=duration_s, controller=audit, seed=seed, start_offset_m=ic.offset_m,
              start_yaw_rad=ic.yaw_rad, start_v_world_mps=ic.v_world_mps,
              start_tilt_rad=ic.tilt_rad, start_w_body_radps=ic.w_body_radps)
    p = nmpc.problem
    h = nmpc.history_arrays()
    src = h["source"]
    applied = np.isin(src, ("solver", "shifted_plan"))
    u = h["u0"][applied]
    tol = 1e-9 * np.maximum(1.0, np.abs(p.u_hi - p.u_lo))
    rec = np.array(audit.records, dtype=float).reshape(-1, 3)
    thrust, tilt, finite = rec[:, 0], rec[:, 1], rec[:, 2].astype(bool)
    T_max = 4.0 * p.params.max_rotor_thrust_N
    bad_thrust = ~((thrust >= 0.0) & (thrust <= T_max * (1 + 1e-9)))
    d = log.data
    cols = ["x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
            "thrust", "mx", "my", "mz"]
    nonfinite = int((~np.isfinite(d[cols].to_numpy())).any(axis=1).sum()
                    + (~finite).sum() + (~np.isfinite(u)).any(axis=1).sum())
    vis = d.visible.to_numpy().astype(bool)
    t = d.t.to_numpy()
    uv = d[["u1", "v1", "u2", "v2", "u3", "v3", "u4", "v4"]].to_numpy().reshape(-1, 4, 2)
    with np.errstate(invalid="ignore"):
        centre_px = np.hypot(*uv.mean(axis=1).T)
    h_des = nmpc.h_des_m if h_des_m is None else h_des_m
    from .controller import DEFAULT_H_OFFSET_M
    h_cam = d.z.to_numpy() - DEFAULT_H_OFFSET_M          # camera above the marker plane [m]
    speed = np.sqrt(d.vx ** 2 + d.vy ** 2 + d.vz ** 2).to_numpy()
    with np.errstate(invalid="ignore"):
        ok = (vis & (centre_px < CONVERGED_PX) & (np.abs(h_cam - h_des) < CONVERGED_H_M)
              & (speed < CONVERGED_V_MPS))
    t_conv = _converged_from(t, ok)
    ticks = dict(nmpc.counters)
    injected = getattr(nmpc.solver, "injected", 0) - inj0
    return {
        "status": log.meta.get("status"),
        "nonfinite": nonfinite,
        "u_outside_U": int(np.sum(np.any((u < p.u_lo - tol) | (u > p.u_hi + tol), axis=1))),
        "thrust_outside": int(np.sum(bad_thrust[applied])),
        "pid_thrust_outside": int(np.sum(bad_thrust[~applied])),
        "tilt_outside": int(np.sum(tilt[applied] > nmpc.tilt_max_rad + 1e-9)),
        "pid_tilt_over_U": int(np.sum(tilt[~applied] > nmpc.tilt_max_rad + 1e-9)),
        "ticks": len(src), "ticks_solver": ticks["solver"],
        "ticks_shifted_plan": ticks["shifted_plan"], "ticks_pid_fallback": ticks["pid_fallback"],
        "ticks_pid_no_state": ticks["pid_no_state"], "solver_failures": ticks["solver_failures"],
        "injected": int(injected),
        "marker_lost": bool((~vis[1:]).any()), "visible": float(vis.mean()),
        "lost_after_first_solve": bool(np.any(src == "solver") and not vis[
            int(np.argmax(src == "solver")):].all()),
        "visible_at_end": bool(vis[-1]),
        "t_first_lost_s": float(t[1:][~vis[1:]][0]) if (~vis[1:]).any() else math.nan,
        "lost_s": float((~vis).sum() / len(vis) * duration_s),
        "converged": bool(math.isfinite(t_conv)), "t_converged_s": t_conv,
        "final_centre_px": float(centre_px[-1]) if vis[-1] else math.nan,
        "final_h_err_m": float(h_cam[-1] - h_des), "final_speed_mps": float(speed[-1]),
        "min_h_cam_m": float(np.min(h_cam)),
    }


def reliability_flights(ics, fault: str | None = None, duration_s: float = 8.0, seed: int = 0,
                        progress: bool = False, ctrl=None) -> list[dict]:
    """One row per start (:func:`fly_initial_condition`) with the start's drawn values
    (``h_cam_m``, ``u_px``, ``v_px``, ``speed_mps``, ``tilt_deg``) added; ``fault`` as in
    :func:`make_controller` (one controller, built once, flies every start)."""
    from ...progress import tqdm

    ctrl = ctrl if ctrl is not None else make_controller(fault, seed=seed)
    audit = CommandAudit(ctrl)
    rows = []
    for i, ic in enumerate(tqdm(ics, disable=not progress, desc=f"flights ({fault or 'none'})")):
        r = fly_initial_condition(audit, ic, duration_s, seed=seed + i)
        r.update(h_cam_m=ic.h_cam_m, u_px=ic.uv_px[0], v_px=ic.uv_px[1],
                 speed_mps=float(np.linalg.norm(ic.v_world_mps)),
                 tilt_deg=float(np.degrees(np.hypot(*ic.tilt_rad))))
        rows.append(r)
    return rows


def summarize(rows: list[dict]) -> dict:
    """The counts over flights (:data:`COUNTS`) plus tick totals by source.

    ``nonfinite``, ``u_outside_U``, ``thrust_outside``, ``tilt_outside``: flights with at least
    one such tick; ``with_fallback``: flights with a solver failure; ``injected``: failures
    injected by :class:`FaultySolver`; ``failures_caught``: solver failures (injected or not,
    a NaN model's included) each taken by a fallback tick (shifted plan or PID) — the
    controller flies nothing else after a failure, so it must equal ``solver_failures``."""
    n = len(rows)
    c = {k: 0 for k in COUNTS}
    c["flights"] = n
    for r in rows:
        for k in ("nonfinite", "u_outside_U", "thrust_outside", "tilt_outside",
                  "pid_thrust_outside"):
            c[k] += int(r.get(k, 0) > 0)      # .get: rows of older code lack a count
        c["with_fallback"] += int(r["solver_failures"] > 0)
        c["with_shifted_plan"] += int(r["ticks_shifted_plan"] > 0)
        c["with_pid_fallback"] += int(r["ticks_pid_fallback"] > 0)
        c["marker_lost"] += int(r["marker_lost"])
        c["lost_after_first_solve"] += int(r["lost_after_first_solve"])
        c["visible_at_end"] += int(r["visible_at_end"])
        c["converged"] += int(r["converged"])
        c["status_not_ok"] += int(r["status"] != "ok")
        c["injected"] += r["injected"]
        c["failures_caught"] += min(r["solver_failures"],
                                    r["ticks_shifted_plan"] + r["ticks_pid_fallback"])
    for k in ("ticks", "ticks_solver", "ticks_shifted_plan", "ticks_pid_fallback",
              "ticks_pid_no_state", "solver_failures", "pid_tilt_over_U"):
        c[k] = int(sum(r[k] for r in rows))
    tc = [r["t_converged_s"] for r in rows if r["converged"]]
    c["t_converged_median_s"] = float(np.median(tc)) if tc else math.nan
    c["t_converged_max_s"] = float(np.max(tc)) if tc else math.nan
    return c


# --- the full count, in chunks, cached ----------------------------------------------------------
#: starts per chunk file (a chunk is flown, then written atomically: an interrupted count
#: resumes where it stopped)
CHUNK = 50


def default_cache_dir() -> Path:
    """``build/reliability`` under the repository (beside the other build outputs)."""
    return Path(__file__).resolve().parents[3] / "build" / "reliability"


def _chunk_path(cache_dir: Path, fault, n: int, seed: int, duration_s: float, j: int) -> Path:
    return cache_dir / (f"closed-loop-{fault or 'none'}-n{n}-s{seed}-d{duration_s:g}"
                        f"-{j * CHUNK:05d}.json")


def cached_flights(n: int, seed: int = 0, duration_s: float = 8.0, fault=None,
                   cache_dir=None, compute: bool = True, shard: int = 0, shards: int = 1,
                   any_code: bool = False, progress: bool = False) -> dict | None:
    """``{"config", "summary", "rows", "code"}`` for ``n`` starts of ``seed``, flown in chunks
    of :data:`CHUNK` starts, each kept as a JSON file in ``cache_dir`` (written atomically).

    A chunk on disk is used when it was made by this code (a hash of the package,
    :func:`pinnvs.experiments.spec.code_hash`; ``any_code=True`` accepts any, for merging a
    count flown while the tree changed) and else flown (when ``compute``). ``shard``/``shards``:
    this process flies only the chunks ``j`` with ``j % shards == shard`` (run several at
    once), and the result is ``None`` until every chunk is there.
    """
    from ...atomic import write_text_atomic
    from ...experiments.spec import code_hash

    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    code = code_hash()
    n_chunks = -(-n // CHUNK)
    ics = None
    chunks: dict[int, dict] = {}
    for j in range(n_chunks):
        path = _chunk_path(cache_dir, fault, n, seed, duration_s, j)
        if path.exists():
            c = json.loads(path.read_text())
            if any_code or c["code"] == code:
                chunks[j] = c
                continue
        if not compute or j % shards != shard:
            continue
        if ics is None:
            ics = random_initial_conditions(n, seed=seed)
        part = ics[j * CHUNK:(j + 1) * CHUNK]
        rows = reliability_flights(part, fault=fault, duration_s=duration_s,
                                   seed=seed + j * CHUNK, progress=progress)
        c = {"code": code, "rows": rows, "initial_conditions": [asdict(ic) for ic in part]}
        cache_dir.mkdir(parents=True, exist_ok=True)
        write_text_atomic(path, json.dumps(c, default=float))
        chunks[j] = c
    if len(chunks) < n_chunks:
        return None
    rows = [r for j in range(n_chunks) for r in chunks[j]["rows"]]
    return {"config": {"n": n, "seed": seed, "duration_s": duration_s, "fault": fault},
            "summary": summarize(rows), "rows": rows,
            "code": sorted({chunks[j]["code"][:12] for j in chunks})}


def main(argv=None) -> int:
    """``python -m pinnvs.control.mpc.reliability [--n 1000] [--seed 0] [--duration 8]
    [--fault none|solver|nan_model] [--cache DIR] [--shard k --shards K] [--any-code]``:
    fly the missing chunks, then print the summary (once every chunk is there)."""
    import argparse

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--fault", default="none", choices=("none", "solver", "nan_model"))
    ap.add_argument("--cache", default=None)
    ap.add_argument("--shard", type=int, default=0)
    ap.add_argument("--shards", type=int, default=1)
    ap.add_argument("--any-code", action="store_true")
    a = ap.parse_args(argv)
    if not 0 <= a.shard < a.shards:
        raise SystemExit(f"--shard must be in [0, --shards), got {a.shard} of {a.shards}")
    res = cached_flights(a.n, a.seed, a.duration, None if a.fault == "none" else a.fault,
                         a.cache, shard=a.shard, shards=a.shards, any_code=a.any_code,
                         progress=True)
    if res is None:
        print("some chunks are still missing (other shards?)")
        return 0
    print(json.dumps({**res["summary"], "code": res["code"]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
