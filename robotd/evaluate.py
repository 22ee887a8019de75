"""`robotd eval`: any mapping method on any sim world along a route, written for an outside check.

It runs the daemon itself (simulated devices on ptys, the real drivers, the control loop, the
configured camera and the method, odometry noise from `--seed`) with the route as its plan: the
robot drives to each route pose through the control loop, and the method LOOKs and THINKs there.
Outputs are mapped from the odometry frame into the world frame with the start pose, and nothing
else, then written as `DIR/result.json` (+ `grid.pgm`/`grid.yaml`). The format is fixed in
../shared/specs/world.md.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from mapping.types import MapUpdate, OccupancyGrid, Pose2D
from robotd.config import Config, ConfigError, load_config
from robotd.cycle import CycleRecord
from robotd.persist import atomic_write

METHOD_CONFIGS = {
    "edges": "config/pioneer-edges.yaml",
    "focus": "config/pioneer-focus.yaml",
    "boticelli": "config/boticelli.yaml",
}
ROUTE_DIR = Path("config/routes")


class EvalError(Exception):
    """Bad arguments or files (exit status 2)."""


@dataclass(frozen=True)
class Frame2D:
    """A rigid transform world <- odometry: the start pose [m, m, rad]."""

    x: float
    y: float
    heading: float

    def point(self, x: float, y: float) -> tuple[float, float]:
        c, s = math.cos(self.heading), math.sin(self.heading)
        return self.x + c * x - s * y, self.y + s * x + c * y

    def points(self, pts: np.ndarray) -> np.ndarray:
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        c, s = math.cos(self.heading), math.sin(self.heading)
        return np.stack([self.x + c * pts[:, 0] - s * pts[:, 1], self.y + s * pts[:, 0] + c * pts[:, 1]], axis=1)

    def pose(self, p: Pose2D) -> tuple[float, float, float]:
        x, y = self.point(p.x, p.y)
        return x, y, _wrap(p.heading + self.heading)

    def inverse_pose(self, x: float, y: float, heading: float) -> Pose2D:
        c, s = math.cos(self.heading), math.sin(self.heading)
        dx, dy = x - self.x, y - self.y
        return Pose2D(c * dx + s * dy, -s * dx + c * dy, _wrap(heading - self.heading))

    def cov(self, cov: Any) -> list[list[float]]:
        c, s = math.cos(self.heading), math.sin(self.heading)
        r = np.array([[c, -s], [s, c]])
        return (r @ np.asarray(cov, dtype=np.float64) @ r.T).tolist()


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def load_route(path: Path) -> list[tuple[float, float, float]]:
    """A route file: a list of {x, y, heading} (world frame, metres and degrees)."""
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise EvalError(f"{path}: cannot read route: {exc}") from exc
    if isinstance(data, dict) and "route" in data:
        data = data["route"]
    if not isinstance(data, list) or not data:
        raise EvalError(f"{path}: a route is a non-empty list of {{x, y, heading}}")
    out = []
    for i, p in enumerate(data):
        if not isinstance(p, dict) or set(p) - {"x", "y", "heading"} or not {"x", "y"} <= set(p):
            raise EvalError(f"{path}: [{i}]: must be {{x, y, heading}} (heading optional, degrees)")
        vals = [p["x"], p["y"], p.get("heading", 0.0)]
        if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in vals):
            raise EvalError(f"{path}: [{i}]: x, y, heading must be numbers")
        out.append((float(vals[0]), float(vals[1]), math.radians(float(vals[2]))))
    return out


def default_route(method: str, world: Any) -> list[tuple[float, float, float]]:
    """The method's acceptance route for a world if one is shipped, else a straight drive.

    The straight drive: from the start pose along its heading in 100 mm steps (20 of them), but
    never closer than 0.6 m to an obstacle.
    """
    shipped = ROUTE_DIR / f"{method}-{world.name}.yaml"
    if shipped.exists():
        return load_route(shipped)
    s = world.start
    free = world.ray_range(s.x, s.y, s.heading, 10.0) - 0.6
    steps = max(1, min(20, int(free / 0.1)))
    return [(s.x + math.cos(s.heading) * 0.1 * i, s.y + math.sin(s.heading) * 0.1 * i, s.heading)
            for i in range(steps + 1)]  # fmt: skip


@dataclass
class Recording:
    frame: Frame2D
    robot_radius: float = 0.26
    records: list[CycleRecord] = field(default_factory=list)
    t0: float = 0.0
    # the daemon's events (links, vetoes, stale or blocked moves, modes): what explains a leg that
    # did not end where the route asked
    events: list[dict[str, Any]] = field(default_factory=list)


def grid_to_world(grid: OccupancyGrid, fr: Frame2D) -> OccupancyGrid:
    """Resample an odometry-frame grid onto a world-aligned grid at the same resolution."""
    rows, cols = grid.prob.shape
    res = grid.resolution
    ox, oy = grid.origin
    corners = np.array([[ox, oy], [ox + cols * res, oy], [ox, oy + rows * res], [ox + cols * res, oy + rows * res]])
    wc = fr.points(corners)
    wx0, wy0 = np.floor(wc.min(axis=0) / res) * res
    wx1, wy1 = np.ceil(wc.max(axis=0) / res) * res
    out_cols, out_rows = round((wx1 - wx0) / res), round((wy1 - wy0) / res)
    # destination cell centre (world) -> odometry -> source cell index
    c, s = math.cos(fr.heading), math.sin(fr.heading)
    # world = R @ odom + t  =>  odom = R^T (world - t)
    # src_col = (odom_x - ox)/res - 0.5 ; dst world_x = wx0 + (col + 0.5) res
    a = np.array([[c, s], [-s, c]])  # R^T: destination cells to source cells (same resolution)
    t_world = np.array([wx0 + 0.5 * res, wy0 + 0.5 * res]) - np.array([fr.x, fr.y])
    offset = (np.array([[c, s], [-s, c]]) @ t_world - np.array([ox, oy])) / res - 0.5
    m = np.hstack([a, offset.reshape(2, 1)]).astype(np.float64)
    warped = cv2.warpAffine(
        grid.prob.astype(np.float32), m, (out_cols, out_rows), flags=cv2.WARP_INVERSE_MAP | cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_CONSTANT, borderValue=0.5,
    )  # fmt: skip
    return OccupancyGrid(np.asarray(warped, dtype=np.float32), res, (float(wx0), float(wy0)))


def write_grid(out: Path, grid: OccupancyGrid) -> dict[str, str]:
    from robotd.payloads import grid_to_pgm

    img = np.flipud(grid_to_pgm(grid.prob))
    ok, buf = cv2.imencode(".pgm", img)
    if not ok:
        raise RuntimeError("PGM encoding failed")
    atomic_write(out / "grid.pgm", buf.tobytes())
    meta = {
        "image": "grid.pgm", "resolution": grid.resolution, "origin": [grid.origin[0], grid.origin[1], 0.0],
        "occupied_thresh": 0.65, "free_thresh": 0.196, "negate": 0,
    }  # fmt: skip
    atomic_write(out / "grid.yaml", yaml.safe_dump(meta, sort_keys=False).encode())
    return {"image": "grid.pgm", "yaml": "grid.yaml"}


def build_result(method: str, world: Any, seed: int, rec: Recording, out: Path) -> dict[str, Any]:
    fr = rec.frame
    poses = []
    depth: list[dict[str, float]] = []
    navpolys: list[dict[str, Any]] = []
    last: MapUpdate | None = None
    for r in rec.records:
        ox, oy, oh = fr.pose(r.look.pose)
        tx, ty, th = r.truth if r.truth is not None else (float("nan"),) * 3
        poses.append({
            "t": round(r.look.views[0].t - rec.t0, 4), "x": tx, "y": ty, "heading": math.degrees(th),
            "x_odo": ox, "y_odo": oy, "heading_odo": math.degrees(oh),
        })  # fmt: skip
        u = r.updates.get(method)
        if u is None:
            continue
        last = u
        for p in u.depth_points:
            wx, wy = fr.point(p.x, p.y)
            depth.append({"x": wx, "y": wy, "z": p.z, "evidence": p.evidence, "look": len(poses) - 1})
        if u.navpoly is not None:
            nav = u.navpoly
            px, py, ph = fr.pose(nav.pose)
            navpolys.append({
                "look": len(poses) - 1, "pose": {"x": px, "y": py, "heading": math.degrees(ph)},
                "polygon": fr.points(nav.polygon).tolist() if len(nav.polygon) else [],
                "obstacle_points": fr.points(nav.obstacle_points).tolist() if len(nav.obstacle_points) else [],
                "exploration_points": fr.points(nav.exploration_points).tolist() if len(nav.exploration_points) else [],
            })  # fmt: skip
    features = []
    grid_ref: dict[str, str] | None = None
    method_metrics: dict[str, Any] = {}
    if last is not None:
        for f in last.features:
            wx, wy = fr.point(f.x, f.y)
            features.append({"x": wx, "y": wy, "cov": fr.cov(f.cov), "confidence": f.confidence, "seen": f.seen})
        if last.grid is not None:
            grid_ref = write_grid(out, grid_to_world(last.grid, fr))
        method_metrics = {k: v for k, v in last.metrics.items() if _jsonable(v)}
    result: dict[str, Any] = {
        "version": 1, "method": method, "world": world.name, "seed": seed, "frames": len(rec.records),
        "poses": poses, "features": features, "grid": grid_ref, "depth_points": depth, "navpolys": navpolys,
        "metrics": {}, "events": [{**e, "t": round(e["t"] - rec.t0, 3)} for e in rec.events],
    }  # fmt: skip
    from robotd.evalmetrics import metrics_for

    result["metrics"] = metrics_for(method, world, result, out, rec, method_metrics)
    return result


def _jsonable(v: Any) -> bool:
    return isinstance(v, int | float | str | bool) or (
        isinstance(v, list | tuple) and all(isinstance(x, int | float) for x in v)
    )


def eval_config(method: str, world_path: Path, config: str | None, seed: int, time_scale: float, out: Path) -> Config:
    path = config or METHOD_CONFIGS[method]
    overrides = [
        f"sim.world={world_path}", f"sim.seed={seed}", f"mapping.methods=[{method}]", f"sim.time_scale={time_scale}",
        "zenoh.listen=[tcp/127.0.0.1:0]", f"robot.state_dir={out / 'state'}", "logging.level=warning",
    ]  # fmt: skip
    return load_config(path, overrides)


async def run_eval(method: str, world_path: Path, config: str | None, route_path: Path | None, seed: int,
                   out: Path, time_scale: float = 4.0) -> dict[str, Any]:  # fmt: skip
    from drivers.sim.world import WorldError, load_world
    from robotd.daemon import Daemon

    try:
        world = load_world(world_path)
    except (WorldError, OSError) as exc:
        raise EvalError(str(exc)) from exc
    route = load_route(route_path) if route_path else default_route(method, world)
    out.mkdir(parents=True, exist_ok=True)  # noqa: ASYNC240 (once, before anything runs)
    try:
        cfg = eval_config(method, world_path, config, seed, time_scale, out)
    except ConfigError as exc:
        raise EvalError(str(exc)) from exc
    if cfg.camera.source != "sim":
        raise EvalError(f"{cfg.source}: camera.source must be sim for eval")
    s = world.start
    fr = Frame2D(s.x, s.y, s.heading)
    rec = Recording(fr, robot_radius=cfg.robot.radius)
    daemon = Daemon(cfg)

    def on_ready(d: Daemon) -> None:
        assert d.cycle is not None
        d.cycle.route = [fr.inverse_pose(x, y, h) for x, y, h in route]
        d.cycle.on_record = rec.records.append

    daemon.on_ready = on_ready
    publish = daemon.event

    def event(kind: str, data: dict[str, Any] | None = None, level: str = "info") -> None:
        t = round(daemon.clock.now(), 3)
        rec.events.append({"t": t, "kind": kind, **{k: v for k, v in (data or {}).items() if _jsonable(v)}})
        publish(kind, data, level)

    daemon.event = event  # type: ignore[method-assign]
    task = asyncio.create_task(daemon.run())
    try:
        while daemon.cycle is None or not daemon.cycle.route_done.is_set():
            if task.done():
                task.result()
                raise EvalError("the daemon stopped before the route was done")
            await asyncio.sleep(0.1)
    finally:
        daemon.stop_event.set()
        await task
    rec.t0 = rec.records[0].look.views[0].t if rec.records else 0.0
    result = build_result(method, world, seed, rec, out)
    import json

    atomic_write(out / "result.json", json.dumps(result, indent=1, allow_nan=False, default=float).encode())
    return result
