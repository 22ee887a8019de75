"""Ground-truth figures for `robotd eval`, computed from the result (world frame) and the world.

Each method's acceptance figures from its issue. They use only what result.json holds plus the
world file and the camera geometry of the run, so an outside check can recompute them.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mapping.camera import CameraPose, camera_pose, project
from mapping.navpoly import inside_polygon

MATCH_RADIUS = 0.05  # [m] a feature within this of a true edge found that edge
MAX_EDGE_RANGE = 8.0  # [m] world.md: an edge is seen within 8 m


def _true_camera(r: Any, view: Any) -> CameraPose:
    x, y, h = r.truth
    return camera_pose(x, y, h, view.mount, view.pan, view.tilt)


def scan_line_visible(world: Any, cam: CameraPose, intr: Any, max_range: float = MAX_EDGE_RANGE) -> list[Any]:
    """The edges the camera's central scan lines can see: spanning the camera height (z0 < z < z1),
    their point at that height in the image, within `max_range` and not occluded on the way.

    Departure from world.md's "seen" (in view, within 8 m, not occluded at mid-height): the edge
    method looks only at the scan lines through the optical centre, so an edge that does not span
    the camera height (a door lintel, a box lower than the camera) or that is hidden at that
    height (behind a low box) cannot be detected by it at all. world.md's figures are reported too
    (`*_world`).
    """
    from drivers.sim.truth import first_hit, vertical_edges

    z = float(cam.position[2])
    edges = [e for e in vertical_edges(world) if e.z0 < z < e.z1]
    if not edges:
        return []
    pts = np.array([[e.x, e.y, z] for e in edges])
    uv, front = project(pts, cam, intr)
    inside = front & (uv[:, 0] >= -0.5) & (uv[:, 0] <= intr.width - 0.5)
    inside &= (uv[:, 1] >= -0.5) & (uv[:, 1] <= intr.height - 0.5)
    vec = pts - cam.position
    dist = np.linalg.norm(vec, axis=1)
    cand = np.flatnonzero(inside & (dist <= max_range))
    if cand.size == 0:
        return []
    t = first_hit(world, cam.position, vec[cand] / dist[cand, None])
    return [edges[i] for i in cand[t >= dist[cand] - 1e-3]]


def _parallax(p: np.ndarray, cams: list[np.ndarray]) -> float:
    """Largest angle [rad] at point p between two of the camera positions."""
    if len(cams) < 2:
        return 0.0
    c = np.array(cams)
    a = np.arctan2(c[:, 1] - p[1], c[:, 0] - p[0])
    return float(np.abs(np.angle(np.exp(1j * (a[:, None] - a[None, :])))).max())


def _found(seen_xy: np.ndarray, feats: np.ndarray) -> list[float]:
    out = []
    for ex, ey in seen_xy:
        if len(feats):
            d = float(np.min(np.hypot(feats[:, 0] - ex, feats[:, 1] - ey)))
            if d <= MATCH_RADIUS:
                out.append(d)
    return out


def edges_metrics(world: Any, result: dict[str, Any], rec: Any) -> dict[str, Any]:
    """found_fraction: edges seen by the scan lines (`scan_line_visible`, from any LOOK) with a
    feature within `MATCH_RADIUS`; false_fraction: features farther than that from every true
    vertical edge. Also: the same recall over world.md's "seen" (`*_world`), and over the
    "placeable" edges (seen by the scan lines from >= 2 LOOKs spanning >= 3 deg at the edge: an edge
    on the line of travel has no parallax and no monocular method can place it).
    """
    from drivers.sim.truth import vertical_edges, visible_edges

    seen: dict[tuple[float, float], list[np.ndarray]] = {}
    seen_world: set[tuple[float, float]] = set()
    for r in rec.records:
        v = r.look.views[0]
        cam = _true_camera(r, v)
        for e in visible_edges(world, cam, v.intrinsics, MAX_EDGE_RANGE):
            seen_world.add((round(e.x, 4), round(e.y, 4)))
        for e in scan_line_visible(world, cam, v.intrinsics):
            seen.setdefault((round(e.x, 4), round(e.y, 4)), []).append(cam.position[:2].copy())
    feats = np.array([[f["x"], f["y"]] for f in result["features"]]).reshape(-1, 2)
    all_edges = np.array([[e.x, e.y] for e in vertical_edges(world)]).reshape(-1, 2)
    seen_xy = np.array(list(seen.keys())).reshape(-1, 2)
    world_xy = np.array(sorted(seen_world)).reshape(-1, 2)
    place_xy = np.array(
        [k for k, cams in seen.items() if len(cams) >= 2 and _parallax(np.array(k), cams) >= math.radians(3.0)]
    ).reshape(-1, 2)
    errors = _found(seen_xy, feats)
    found_world, found_place = len(_found(world_xy, feats)), len(_found(place_xy, feats))
    false = 0
    for fx, fy in feats:
        if not len(all_edges) or float(np.min(np.hypot(all_edges[:, 0] - fx, all_edges[:, 1] - fy))) > MATCH_RADIUS:
            false += 1

    def frac(a: int, b: int) -> float:
        return round(a / b, 4) if b else 0.0

    return {
        "edges_seen": len(seen_xy),
        "edges_found": len(errors),
        "found_fraction": frac(len(errors), len(seen_xy)),
        "feature_median_error_m": round(float(np.median(errors)), 4) if errors else None,
        "features": len(feats),
        "false_features": false,
        "false_fraction": frac(false, len(feats)),
        "edges_seen_world": len(world_xy),
        "found_fraction_world": frac(found_world, len(world_xy)),
        "edges_placeable": len(place_xy),
        "found_fraction_placeable": frac(found_place, len(place_xy)),
    }


def footprint_cells(world: Any, rec: Any, resolution: float, origin: tuple[float, float], shape: tuple[int, int],
                    max_range: float = 4.0) -> np.ndarray:  # fmt: skip
    """Floor cells whose centre projects into at least one LOOK's image (occlusion ignored)."""
    rows, cols = shape
    xs = origin[0] + (np.arange(cols) + 0.5) * resolution
    ys = origin[1] + (np.arange(rows) + 0.5) * resolution
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    out = np.zeros(gx.size, bool)
    for r in rec.records:
        v = r.look.views[0]
        cam = _true_camera(r, v)
        uv, front = project(pts, cam, v.intrinsics)
        inside = front & (uv[:, 0] >= 0) & (uv[:, 0] <= v.intrinsics.width - 1)
        inside &= (uv[:, 1] >= 0) & (uv[:, 1] <= v.intrinsics.height - 1)
        inside &= np.hypot(pts[:, 0] - cam.position[0], pts[:, 1] - cam.position[1]) <= max_range
        out |= inside
    return out.reshape(rows, cols)


def focus_metrics(world: Any, result: dict[str, Any], out: Any, rec: Any, max_range: float = 3.0) -> dict[str, Any]:
    """Occupied-cell IoU where the camera could see (its floor footprint, in line of sight: an
    obstacle's front cells, not its hidden interior), the same over the whole footprint, and true
    obstacle cells anywhere that the grid calls free (p < 0.2)."""
    from drivers.sim.truth import occupancy_raster
    from mapping.focus_method import footprint_cells, visible_cells
    from mapping.types import OccupancyGrid

    if not result.get("grid"):
        return {"error": "no grid"}
    import cv2
    import yaml

    meta = yaml.safe_load((out / "grid.yaml").read_text())
    raw = cv2.imread(str(out / "grid.pgm"), cv2.IMREAD_UNCHANGED)
    if raw is None:
        return {"error": "grid.pgm unreadable"}
    img = np.flipud(raw)  # rows from the lowest y
    res, origin = float(meta["resolution"]), (float(meta["origin"][0]), float(meta["origin"][1]))
    prob = 1.0 - img.astype(np.float64) / 254.0
    unknown = img == 205
    truth = occupancy_raster(world, res, origin, img.shape)
    grid = OccupancyGrid(prob.astype(np.float32), res, origin)
    foot = np.zeros(img.shape, bool)
    seen = np.zeros(img.shape, bool)
    for r in rec.records:
        v = r.look.views[0]
        cam = _true_camera(r, v)
        rows, cols = footprint_cells(grid, cam, v.intrinsics, max_range)
        foot[rows, cols] = True
        vis = visible_cells(truth, rows, cols, (float(cam.position[0]), float(cam.position[1])), res, origin)
        seen[rows[vis], cols[vis]] = True
    pred = (prob > 0.5) & ~unknown
    free_seen = int(np.count_nonzero(seen & ~truth))
    free_ok = int(np.count_nonzero(seen & ~truth & (prob < 0.5) & ~unknown))

    def iou(mask: np.ndarray) -> float | None:
        union = np.count_nonzero((pred | truth) & mask)
        return round(np.count_nonzero(pred & truth & mask) / union, 4) if union else None

    return {
        "seen_cells": int(np.count_nonzero(seen)),
        "occupied_iou": iou(seen),
        "occupied_iou_footprint": iou(foot),
        "obstacle_cells_marked_free": int(np.count_nonzero(truth & (prob < 0.2) & ~unknown)),
        "truth_obstacle_cells_seen": int(np.count_nonzero(truth & seen)),
        "free_agreement": round(free_ok / max(1, free_seen), 4),
    }


def _anchor(result: dict[str, Any], look: int) -> Any:
    """World points placed by a LOOK's odometry pose -> placed by its true pose (N, 2) -> (N, 2)."""
    p = result["poses"][look]
    d = math.radians(p["heading"] - p["heading_odo"])
    c, s = math.cos(d), math.sin(d)
    rot = np.array([[c, -s], [s, c]])
    odo, true = np.array([p["x_odo"], p["y_odo"]]), np.array([p["x"], p["y"]])

    def f(xy: Any) -> np.ndarray:
        return (np.asarray(xy, dtype=np.float64).reshape(-1, 2) - odo) @ rot.T + true

    return f


def boticelli_metrics(world: Any, result: dict[str, Any], rec: Any, robot_radius: float,
                      cap: float = 1.0) -> dict[str, Any]:  # fmt: skip
    """The method's own accuracy, each LOOK's output re-anchored from its odometry pose to its true
    pose (the method maps locally; where odometry puts it in the world is odometry's error, and
    `poses` holds both), and the same figures as published, placed by odometry (`*_world`).

    Depth: median relative error of the depth points whose true range (from the true camera of
    their LOOK, along the same ray) is 1-3 m. Per navigation polygon: whether it contains a true
    obstacle cell; its coverage of the true free area within `cap` of the robot, counted two ways:
    `free_area_coverage` against every cell at least the robot radius from any obstacle (where the
    centre may be), `reachable_coverage` against the part of those the robot disc reaches in a
    straight line from where it stands without touching an obstacle (what a star-shaped polygon can
    describe: cells round a corner are not in it). Exploration points closer than half the radius
    to an obstacle (a few cm of range error at the cap leave the polygon less than fully shrunk),
    and the distance from each obstacle point to the nearest true obstacle, are reported too
    (obstacle points are where the obstacles are, not on the shrunk polygon).
    """
    out: dict[str, Any] = {}
    for suffix, anchored in (("", True), ("_world", False)):
        m = _boticelli_figures(world, result, rec, robot_radius, cap, anchored)
        out |= {k + suffix: v for k, v in m.items() if suffix == "" or k not in ("depth_points", "polygons")}
    return out


def _boticelli_figures(world: Any, result: dict[str, Any], rec: Any, robot_radius: float, cap: float,
                       anchored: bool) -> dict[str, Any]:  # fmt: skip
    import cv2

    from drivers.sim.truth import first_hit, occupancy_raster
    from mapping.navpoly import LocalPolygon, points_in_star, swept_limit

    def place(look: int, xy: Any) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return _anchor(result, look)(xy) if anchored and look < len(result["poses"]) else xy

    # the true camera that saw a point: of the LOOK's views (the first of each stereo pair when the
    # head moved), the one with the point nearest its optical axis
    cams: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for i, r in enumerate(rec.records):
        views = r.look.views[0::2] if len(r.look.views) > 1 else r.look.views
        poses = [_true_camera(r, v) for v in views]
        cams[i] = (np.array([c.position for c in poses]), np.array([c.rotation[:, 2] for c in poses]))
    rel: list[float] = []
    for p in result["depth_points"]:
        i = int(p.get("look", 0))
        if i not in cams:
            continue
        xy = place(i, [p["x"], p["y"]])[0]
        q = np.array([xy[0], xy[1], p["z"]])
        pos, axis = cams[i]
        u = q - pos
        cos = np.einsum("ij,ij->i", u, axis) / np.maximum(np.linalg.norm(u, axis=1), 1e-9)
        cam = pos[int(np.argmax(cos))]
        vec = q - cam
        d_est = float(np.linalg.norm(vec))
        if d_est <= 0:
            continue
        d_true = float(first_hit(world, cam, (vec / d_est).reshape(1, 3), floor=True)[0])
        if 1.0 <= d_true <= 3.0:
            rel.append(abs(d_est - d_true) / d_true)
    res = 0.02
    contains, expl_bad = 0, 0
    coverage: list[float] = []
    reach_cov: list[float] = []
    obst_err: list[float] = []
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    for k, nav in enumerate(result["navpolys"]):
        look = int(nav.get("look", k))
        poly = place(look, nav["polygon"])
        truth = result["poses"][look] if look < len(result["poses"]) else None
        if truth is not None and math.isfinite(truth["x"]):
            px, py = float(truth["x"]), float(truth["y"])
        else:
            px, py = nav["pose"]["x"], nav["pose"]["y"]
        n = math.ceil((cap + robot_radius + 0.1) / res)
        origin = (px - n * res, py - n * res)
        shape = (2 * n, 2 * n)
        occ = occupancy_raster(world, res, origin, shape)
        xs = origin[0] + (np.arange(shape[1]) + 0.5) * res
        ys = origin[1] + (np.arange(shape[0]) + 0.5) * res
        gx, gy = np.meshgrid(xs, ys)
        g = np.stack([gx.ravel(), gy.ravel()], 1)
        inside = inside_polygon(g, poly).reshape(shape)
        if np.any(inside & occ):
            contains += 1
        dist = cv2.distanceTransform((~occ).astype(np.uint8), cv2.DIST_L2, 5) * res
        free = (dist >= robot_radius) & (np.hypot(gx - px, gy - py) <= cap)
        if np.any(free):
            coverage.append(float(np.count_nonzero(inside & free) / np.count_nonzero(free)))
        # the ideal polygon: the same straight-line disc sweep, on the true obstacles
        occ_xy = g[occ.ravel()]
        ideal_d = swept_limit(angles, occ_xy - (px, py), robot_radius, cap)
        ideal = points_in_star(LocalPolygon(angles, ideal_d, ideal_d), g - (px, py)).reshape(shape) & free
        if np.any(ideal):
            reach_cov.append(float(np.count_nonzero(inside & ideal) / np.count_nonzero(ideal)))
        if len(occ_xy):
            for q in place(look, nav["exploration_points"]):
                expl_bad += int(float(np.min(np.hypot(*(occ_xy - q).T))) < 0.5 * robot_radius)
            obst_err += [float(np.min(np.hypot(*(occ_xy - q).T))) for q in place(look, nav["obstacle_points"])]

    def stat(v: list[float], f: Any) -> float | None:
        return round(float(f(v)), 4) if v else None

    return {
        "depth_points": len(result["depth_points"]),
        "depth_points_1_3m": len(rel),
        "depth_median_rel_error": stat(rel, np.median),
        "polygons": len(result["navpolys"]),
        "polygons_containing_obstacles": contains,
        "free_area_coverage_min": stat(coverage, min),
        "free_area_coverage_mean": stat(coverage, np.mean),
        "reachable_coverage_min": stat(reach_cov, min),
        "reachable_coverage_mean": stat(reach_cov, np.mean),
        "exploration_points_near_obstacles": expl_bad,
        "obstacle_points": len(obst_err),
        "obstacle_point_median_error_m": stat(obst_err, np.median),
    }


def metrics_for(method: str, world: Any, result: dict[str, Any], out: Any, rec: Any,
                own: dict[str, Any]) -> dict[str, Any]:  # fmt: skip
    if method == "edges":
        m = edges_metrics(world, result, rec)
    elif method == "focus":
        m = focus_metrics(world, result, out, rec)
    else:
        radius = rec.robot_radius if hasattr(rec, "robot_radius") else 0.2
        m = boticelli_metrics(world, result, rec, radius)
    if own:
        m["method"] = own
    return m
