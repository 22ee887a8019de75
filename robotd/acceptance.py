"""Autonomy acceptance: the daemon, on simulated devices, drives to the goal of each world.

For each (world, method) and each noise seed it runs the real daemon (sim devices on ptys, the
real drivers, control loop, mapping method and planner) in `auto` mode toward the world's goal
post, and records whether the robot ended within the tolerance of the goal, how many collisions
the simulated body had, how many cycles and how much (simulated and real) time it took.
`robotd acceptance` prints the table; CI runs a short version (tests/autonomy).
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from robotd.config import load_config
from robotd.cycle import CycleRecord
from robotd.evaluate import METHOD_CONFIGS, Frame2D

GOAL_WORLDS = ("office", "corridor", "arena", "cluttered")
GOAL_HALF_SIZE = 0.1  # [m] the goal post is 0.2 x 0.2 m (world.md)
SUCCESS_GAP = 0.3  # [m] success: the robot's edge within 300 mm of the goal post
# a run also ends after budget x (this + the LOOK's frames x SIM_SECONDS_PER_VIEW) simulated seconds
SIM_SECONDS_PER_CYCLE = 15.0
SIM_SECONDS_PER_VIEW = 0.5  # a Boticelli LOOK is 30 frames and 30 PTU moves, ~13 s
EXPLORE_GOAL = 0.8  # share of the reachable free floor seen
SONAR_STANDOFF = 0.18  # [m] the gap to the post at which the sonar veto stops a Pioneer head-on


def goal_tolerance(radius: float, sonar: bool = True) -> float:
    """Centre distance to the goal point at which the planner calls the goal reached [m].

    The goal point carries the odometry drift left in it. With sonar the planner aims inside the
    veto's standoff, so the robot drives on until the sonar holds it at the post; the echo then
    places the goal along the line of sight (robotd.cycle `_goal_by_sonar`) and the goal is
    reached "as close as the sonar allows". Aiming outside the standoff, a run whose goal point
    lay 0.1 m nearer than the post stopped 0.30 m off. Without sonar nothing stops the robot at
    the post: the middle of touching and the success gap."""
    if sonar:
        return GOAL_HALF_SIZE + radius + SONAR_STANDOFF - 0.05
    return GOAL_HALF_SIZE + radius + SUCCESS_GAP / 2


def goal_blocked_reach(radius: float) -> float:
    """Centre distance within which "as close as the obstacles allow" counts as reached [m]."""
    return GOAL_HALF_SIZE + radius + SUCCESS_GAP * 0.9


@dataclass
class RunResult:
    world: str
    method: str
    seed: int
    reached: bool
    distance: float  # final true distance to the goal centre [m]
    collisions: int
    cycles: int
    sim_time: float  # [s]
    wall_time: float  # [s]
    reason: str = ""
    events: dict[str, int] = field(default_factory=dict)  # how often each daemon event fired
    plans: dict[str, int] = field(default_factory=dict)  # how often each plan reason came (why a run failed)
    # per cycle: true pose after the drive (x, y [m], heading [deg]), plan reason, target (odometry) or None
    track: list[list[Any]] = field(default_factory=list)


async def run_once(world: str, method: str, seed: int, *, budget_cycles: int, time_scale: float,
                   state_dir: Path, config: str | None = None,
                   on_record: Callable[[CycleRecord], None] | None = None) -> RunResult:  # fmt: skip
    from drivers.sim.world import load_world
    from robotd.daemon import Daemon

    world_path = Path("config/worlds") / f"{world}.yaml"
    w = load_world(world_path)
    if w.goal is None:
        raise ValueError(f"{world_path}: the world has no goal")
    base_cfg = load_config(config or METHOD_CONFIGS[method])
    radius = base_cfg.robot.radius
    # (our B12 driver reads no sonar ring: nothing keeps a B12 off the post but the planner)
    tolerance = goal_tolerance(radius, sonar=base_cfg.base.kind != "b12")
    cfg = load_config(config or METHOD_CONFIGS[method], [
        f"sim.world={world_path}", f"sim.seed={seed}", f"mapping.methods=[{method}]", f"sim.time_scale={time_scale}",
        "zenoh.listen=[tcp/127.0.0.1:0]", f"robot.state_dir={state_dir}",
        f"planning.goal_tolerance={tolerance}", "robot.save_period=1000",
        f"planning.params.goal_blocked_reach={goal_blocked_reach(radius)}",
    ])  # fmt: skip
    fr = Frame2D(w.start.x, w.start.y, w.start.heading)
    goal_odom = fr.inverse_pose(w.goal.x, w.goal.y, 0.0)
    daemon = Daemon(cfg)
    events: list[str] = []
    original_event = daemon.event

    def event(kind: str, data: dict[str, Any] | None = None, level: str = "info") -> None:
        events.append(kind)
        original_event(kind, data, level)

    daemon.event = event  # type: ignore[method-assign]

    reasons: list[str] = []
    track: list[list[Any]] = []

    def record(rec: CycleRecord) -> None:
        if rec.plan is not None:
            reasons.append(rec.plan.reason.split(" (")[0])
        t, p = rec.truth, rec.plan
        target = [round(v, 3) for v in p.target] if p is not None and p.target is not None else None
        if t is not None:
            odom = [round(rec.look.pose.x, 3), round(rec.look.pose.y, 3)]
            track.append([round(t[0], 3), round(t[1], 3), round(math.degrees(t[2]), 1), p.reason if p else "", target,
                          odom, _path_inside(rec), p.info.get("inside_polygon") if p else None])  # fmt: skip
        if on_record is not None:
            on_record(rec)

    def on_ready(d: Daemon) -> None:
        assert d.cycle is not None
        d.goal = (goal_odom.x, goal_odom.y)
        d.cycle.set_goal(goal_odom.x, goal_odom.y)
        d.cycle.on_record = record

    daemon.on_ready = on_ready
    task = asyncio.create_task(daemon.run())
    t0 = time.monotonic()
    reason = "budget"
    try:
        while daemon.control is None or daemon.cycle is None or daemon.devices is None:
            await asyncio.sleep(0.05)
        ctl, cycle = daemon.control, daemon.cycle
        while not (daemon.devices.base.last_state and ctl.state.paused == ""):
            await asyncio.sleep(0.05)
        sim_t0 = daemon.clock.now()
        sim_budget = budget_cycles * (SIM_SECONDS_PER_CYCLE + SIM_SECONDS_PER_VIEW * len(cycle.head_requests()))
        ctl.set_mode("auto", reason="acceptance")
        while cycle.cycles < budget_cycles and daemon.clock.now() - sim_t0 < sim_budget:
            if task.done():
                task.result()
                reason = "daemon stopped"
                break
            if "goal_reached" in events:
                reason = "goal_reached"
                break
            if ctl.state.mode == "idle" and cycle.cycles > 0:
                reason = "idle: " + ",".join(e for e in events[-3:])
                break
            await asyncio.sleep(0.1)
        sim_time = daemon.clock.now() - sim_t0
        sim = daemon.devices.sim
        body = sim.body if sim is not None else None
        assert body is not None
        dist = math.hypot(body.x - w.goal.x, body.y - w.goal.y)
        collisions = body.collisions
        cycles = cycle.cycles
    finally:
        daemon.stop_event.set()
        await task
    gap = dist - GOAL_HALF_SIZE - cfg.robot.radius  # robot edge to the goal post's face [m]
    counts = {k: events.count(k) for k in sorted(set(events))}
    plans = {k: reasons.count(k) for k in sorted(set(reasons))}
    return RunResult(world, method, seed, gap <= SUCCESS_GAP, gap, collisions, cycles, sim_time,
                     time.monotonic() - t0, reason, counts, plans, track)  # fmt: skip


def reachable_free(world: Any, radius: float, res: float) -> tuple[np.ndarray, tuple[float, float]]:
    """Free floor cells the robot's centre can reach from the start (flood fill of configuration space)."""
    import cv2

    from drivers.sim.truth import grid_for, occupancy_raster

    origin, shape = grid_for(world, res)
    occ = occupancy_raster(world, res, origin, shape)
    clear = cv2.distanceTransform((~occ).astype(np.uint8), cv2.DIST_L2, 5) * res >= radius
    seed_c = int((world.start.x - origin[0]) / res)
    seed_r = int((world.start.y - origin[1]) / res)
    mask = np.zeros((shape[0] + 2, shape[1] + 2), np.uint8)
    reach = clear.astype(np.uint8)
    cv2.floodFill(reach, mask, (seed_c, seed_r), 2)
    centres = reach == 2
    # free floor within one radius of a reachable centre is reachable ground too
    grown = cv2.dilate(centres.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                       (2 * int(radius / res) + 1,) * 2)).astype(bool)  # fmt: skip
    return grown & ~occ, origin


async def run_explore(world: str, method: str, seed: int, *, budget_cycles: int, time_scale: float,
                      state_dir: Path, config: str | None = None, res: float = 0.1,
                      stop_at: float | None = EXPLORE_GOAL) -> dict[str, Any]:  # fmt: skip
    """Explore mode: the share of the reachable free floor the camera has seen within the budget
    (the run ends early once it is `stop_at`)."""
    from drivers.sim.truth import visible_free
    from drivers.sim.world import load_world
    from mapping.camera import camera_pose
    from robotd.daemon import Daemon

    world_path = Path("config/worlds") / f"{world}.yaml"
    w = load_world(world_path)
    # the world's bounds, in the odometry frame: worlds open beyond a door are explored within them
    fr = Frame2D(w.start.x, w.start.y, w.start.heading)
    x0, y0, x1, y1 = w.bounds
    corners = [fr.inverse_pose(x, y, 0.0) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
    region = "[" + ",".join(f"[{c.x:.3f},{c.y:.3f}]" for c in corners) + "]"
    cfg = load_config(config or METHOD_CONFIGS[method], [
        f"sim.world={world_path}", f"sim.seed={seed}", f"mapping.methods=[{method}]", f"sim.time_scale={time_scale}",
        "zenoh.listen=[tcp/127.0.0.1:0]", f"robot.state_dir={state_dir}", "robot.save_period=1000",
        "planning.detect_goal=false", f"planning.explore_region={region}",
    ])  # fmt: skip
    reach, origin = reachable_free(w, cfg.robot.radius, res)
    seen = np.zeros_like(reach)
    n_reach = max(1, int(np.count_nonzero(reach)))
    daemon = Daemon(cfg)
    t0 = time.monotonic()
    covered = asyncio.Event()
    # per cycle: true pose (x, y [m], heading [deg]), plan reason, target (odometry), collisions so far, odometry
    # pose, the attractor pursued and every attractor with its weight (odometry), seen share so far (of the
    # LOOK before: it is counted after the row)
    track: list[list[Any]] = []

    def on_record(rec: Any) -> None:
        if rec.truth is None:
            return
        t, p = rec.truth, rec.plan
        target = [round(v, 3) for v in p.target] if p is not None and p.target is not None else None
        body = daemon.devices.sim.body if daemon.devices is not None and daemon.devices.sim is not None else None
        inp = daemon.cycle.last_input if daemon.cycle is not None else None
        pursued = p.info.get("pursued") if p is not None else None
        attract: list[list[float]] = []
        if inp is not None and inp.exploration_weights is not None:
            attract = np.round(np.column_stack([inp.exploration_points, inp.exploration_weights]), 2).tolist()
        odom = [round(rec.look.pose.x, 3), round(rec.look.pose.y, 3)]
        track.append([round(t[0], 3), round(t[1], 3), round(math.degrees(t[2]), 1), p.reason if p else "", target,
                      body.collisions if body is not None else -1, odom,
                      [round(v, 3) for v in pursued] if pursued else None, attract,
                      round(np.count_nonzero(seen & reach) / n_reach, 3)])  # fmt: skip
        step = max(1, len(rec.look.views) // 15)
        truths = rec.view_truths if len(rec.view_truths) == len(rec.look.views) else [rec.truth] * len(rec.look.views)
        for v, tp in zip(rec.look.views[::step], truths[::step], strict=True):
            x, y, h = tp if tp is not None else rec.truth  # where the frame was taken (not after the drive)
            cam = camera_pose(x, y, h, v.mount, v.pan, v.tilt)
            seen[...] |= visible_free(w, cam, v.intrinsics, res, origin, reach.shape, max_range=5.0)
        if stop_at is not None and np.count_nonzero(seen & reach) / n_reach >= stop_at:
            covered.set()

    def on_ready(d: Daemon) -> None:
        assert d.cycle is not None
        d.cycle.on_record = on_record

    daemon.on_ready = on_ready
    task = asyncio.create_task(daemon.run())
    try:
        while daemon.control is None or daemon.cycle is None or daemon.devices is None:
            await asyncio.sleep(0.05)
        ctl, cycle = daemon.control, daemon.cycle
        while not (daemon.devices.base.last_state and ctl.state.paused == ""):
            await asyncio.sleep(0.05)
        ctl.set_mode("explore", reason="acceptance")
        while cycle.cycles < budget_cycles and not task.done() and ctl.state.mode == "explore" and not covered.is_set():
            await asyncio.sleep(0.1)
        reason = "budget" if cycle.cycles >= budget_cycles else f"mode {ctl.state.mode}"
        reason = "covered" if covered.is_set() else reason
        body = daemon.devices.sim.body if daemon.devices.sim is not None else None
        collisions = body.collisions if body is not None else -1
        cycles, stalls = cycle.cycles, cycle.progress.stalls
    finally:
        daemon.stop_event.set()
        await task
    cover = int(np.count_nonzero(seen & reach)) / n_reach
    return {"world": world, "method": method, "seed": seed, "coverage": round(cover, 3), "collisions": collisions,
            "cycles": cycles, "wall_time": round(time.monotonic() - t0, 1), "reason": reason, "stalls": stalls,
            "track": track}  # fmt: skip


def table(results: list[RunResult]) -> str:
    rows: dict[tuple[str, str], list[RunResult]] = {}
    for r in results:
        rows.setdefault((r.world, r.method), []).append(r)
    out = [f"{'world':<10} {'method':<10} {'success':>8} {'collide':>8} {'cycles':>7} {'sim s':>7} {'wall s':>7}"]
    for (world, method), rs in rows.items():
        ok = sum(r.reached and r.collisions == 0 for r in rs)
        out.append(
            f"{world:<10} {method:<10} {f'{ok}/{len(rs)}':>8} {sum(r.collisions for r in rs):>8} "
            f"{sum(r.cycles for r in rs) / len(rs):>7.1f} {sum(r.sim_time for r in rs) / len(rs):>7.1f} "
            f"{sum(r.wall_time for r in rs) / len(rs):>7.1f}"
        )
    return "\n".join(out)


def _child(world: str, method: str, seed: int, budget: int, time_scale: float,
           explore: bool) -> tuple[dict[str, Any] | None, str]:  # fmt: skip
    """One run in its own Python process (`--one`): a run's threads, ptys and GIL are its own, and
    `--jobs` runs several at once. Its JSON result, or None and why."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "robotd.acceptance", "--one", f"{world},{method},{seed}", "--budget", str(budget),
           "--time-scale", str(time_scale), *(["--explore"] if explore else [])]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode != 0 or not lines:
        return None, "crashed: " + " | ".join((out.stderr or out.stdout).strip().splitlines()[-3:])
    return json.loads(lines[-1]), ""


def run_in_process(world: str, method: str, seed: int, budget: int, time_scale: float) -> RunResult:
    doc, why = _child(world, method, seed, budget, time_scale, False)
    if doc is None:
        return RunResult(world, method, seed, False, math.nan, 0, 0, 0.0, 0.0, why)
    return RunResult(**doc)


def explore_in_process(world: str, method: str, seed: int, budget: int, time_scale: float) -> dict[str, Any]:
    doc, why = _child(world, method, seed, budget, time_scale, True)
    if doc is None:
        return {"world": world, "method": method, "seed": seed, "coverage": math.nan, "collisions": -1, "cycles": 0,
                "wall_time": 0.0, "reason": why}  # fmt: skip
    return doc


T = TypeVar("T")


def _in_parallel(run: Callable[[str, str, int, int, float], T], report: Callable[[T], str], worlds: list[str],
                 methods: list[str], seeds: range, budget: int, time_scale: float, jobs: int) -> list[T]:  # fmt: skip
    """Every (world, method, seed) through `run`, `jobs` at once; a line per result as it comes, in order."""
    from concurrent.futures import ThreadPoolExecutor

    todo = [(w, m, seed) for w in worlds for m in methods for seed in seeds]
    results = []
    with ThreadPoolExecutor(max(1, jobs)) as pool:
        for f in [pool.submit(run, w, m, seed, budget, time_scale) for w, m, seed in todo]:
            results.append(f.result())
            print(report(results[-1]), flush=True)
    return results


def _run_line(r: RunResult) -> str:
    ok = "ok " if r.reached else "FAIL"
    return (f"{r.world:<10} {r.method:<10} seed {r.seed}: {ok} gap {r.distance:.2f} m, {r.collisions} collisions, "
            f"{r.cycles} cycles, {r.sim_time:.0f} s sim, {r.wall_time:.0f} s ({r.reason}) {r.events} "
            f"{r.plans}")  # fmt: skip


def _explore_line(r: dict[str, Any]) -> str:
    return (f"{r['world']:<10} {r['method']:<10} seed {r['seed']}: coverage {r['coverage']:.3f}, {r['collisions']} "
            f"collisions, {r['cycles']} cycles, {r['wall_time']:.0f} s {r.get('reason', '')}"
            + (f", {r['stalls']} stalls given up" if r.get("stalls") else ""))  # fmt: skip


def _path_inside(rec: CycleRecord) -> list[float] | None:
    """Diagnostics: how far [m] the plan's path stays inside the cycle's navigation polygon (along
    the path, and straight along its first direction)."""
    from mapping.navpoly import inside_polygon

    nav = next((u.navpoly for u in rec.updates.values() if u.navpoly is not None), None)
    path = rec.plan.path if rec.plan is not None else np.zeros((0, 2))
    if nav is None or len(nav.polygon) < 3 or len(path) < 2:
        return None

    def inside(pts: np.ndarray, arc: np.ndarray) -> float:
        # from the robot on (it may stand on the polygon's edge, where a star polygon's vertex is near it)
        out = np.concatenate([[False], ~inside_polygon(pts[1:], nav.polygon)])
        return float(arc[int(np.argmax(out)) - 1]) if out.any() else float(arc[-1])

    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    d = (path[1] - path[0]) / max(1e-9, float(np.hypot(*(path[1] - path[0]))))
    s = np.arange(0.0, 1.5, 0.02)
    return [round(inside(path, arc), 2), round(inside(path[0] + s[:, None] * d[None, :], s), 2)]


def run_all(worlds: list[str], methods: list[str], seeds: range, budget: int, time_scale: float,
            jobs: int = 1) -> list[RunResult]:  # fmt: skip
    return _in_parallel(run_in_process, _run_line, worlds, methods, seeds, budget, time_scale, jobs)


def explore_all(worlds: list[str], methods: list[str], seeds: range, budget: int, time_scale: float,
                jobs: int = 1) -> list[dict[str, Any]]:  # fmt: skip
    return _in_parallel(explore_in_process, _explore_line, worlds, methods, seeds, budget, time_scale, jobs)


def explore_table(results: list[dict[str, Any]], goal: float = EXPLORE_GOAL) -> str:
    rows: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in results:
        rows.setdefault((r["world"], r["method"]), []).append(r)
    out = [f"{'world':<10} {'method':<10} {'>=' + str(goal):>8} {'mean':>6} {'min':>6} {'collide':>8} {'cycles':>7} "
           f"{'wall s':>7}"]  # fmt: skip
    for (world, method), rs in rows.items():
        cov = [r["coverage"] for r in rs]
        ok = sum(c >= goal and r["collisions"] == 0 for c, r in zip(cov, rs, strict=True))
        out.append(
            f"{world:<10} {method:<10} {f'{ok}/{len(rs)}':>8} {sum(cov) / len(cov):>6.3f} {min(cov):>6.3f} "
            f"{sum(max(0, r['collisions']) for r in rs):>8} {sum(r['cycles'] for r in rs) / len(rs):>7.1f} "
            f"{sum(r['wall_time'] for r in rs) / len(rs):>7.1f}"
        )
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    import argparse
    import tempfile

    ap = argparse.ArgumentParser(prog="python -m robotd.acceptance", description=__doc__)
    ap.add_argument("--worlds", default=",".join(GOAL_WORLDS))
    ap.add_argument("--methods", default="focus,edges")
    ap.add_argument("--runs", type=int, default=10, help="noise seeds per (world, method)")
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + runs - 1")
    ap.add_argument("--budget", type=int, default=80, help="cycles per run")
    ap.add_argument("--time-scale", type=float, default=2.0)
    ap.add_argument("--log-level", default="error", choices=["debug", "info", "warning", "error"])
    ap.add_argument("--explore", action="store_true", help="explore mode: seen share of the reachable free area")
    ap.add_argument("--jobs", type=int, default=1, help="runs at once (each in its own process)")
    ap.add_argument("--failures", type=Path, help="failed runs with their per-cycle track (JSON lines)")
    ap.add_argument("--tracks", type=Path, help="every run with its per-cycle track (JSON lines)")
    ap.add_argument("--one", metavar="WORLD,METHOD,SEED", help=argparse.SUPPRESS)  # a child of --jobs
    args = ap.parse_args(argv)
    from robotd.logs import setup_logging

    setup_logging(args.log_level, "console")
    if args.one:
        world, method, seed = args.one.split(",")
        with tempfile.TemporaryDirectory(prefix="robotd-acceptance-") as tmp:
            if args.explore:
                doc = asyncio.run(run_explore(world, method, int(seed), budget_cycles=args.budget,
                                              time_scale=args.time_scale, state_dir=Path(tmp)))  # fmt: skip
            else:
                run = run_once(world, method, int(seed), budget_cycles=args.budget, time_scale=args.time_scale,
                               state_dir=Path(tmp))  # fmt: skip
                doc = dataclasses.asdict(asyncio.run(run))
        print(json.dumps(doc), flush=True)
        return 0
    worlds, methods = args.worlds.split(","), args.methods.split(",")
    seeds = range(args.first_seed, args.first_seed + args.runs)
    if args.explore:
        explored = explore_all(worlds, methods, seeds, args.budget, args.time_scale, args.jobs)
        print(explore_table(explored))
        runs = [(r, r["coverage"] >= EXPLORE_GOAL and r["collisions"] == 0) for r in explored]
    else:
        results = run_all(worlds, methods, seeds, args.budget, args.time_scale, args.jobs)
        print(table(results))
        runs = [(dataclasses.asdict(r), r.reached and r.collisions == 0) for r in results]
    for path, which in ((args.failures, [r for r, ok in runs if not ok]), (args.tracks, [r for r, _ in runs])):
        if path is not None:
            with path.open("w") as f:
                f.writelines(json.dumps(r) + "\n" for r in which)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
