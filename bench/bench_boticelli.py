"""Boticelli THINK stages on full arena scans (15 pan positions x 2 frames, 640x480 -> 160x120).

Times per scan: depth acquisition (features, 5x5 SSD tracking, triangulation) for the 15 pairs, ALN
training of the occupancy function (in one batch, and pair by pair as the daemon does it while
the PTU scans, with what is left for THINK after the last pair), inversion plus polygon; the
remembered scans' part of the polygon (the ends two scans agree on and the walls' feet of the last
8, the doubted floor of the last 16); and the voxel-grid baseline's time and memory next to the
ALN's. CPU time (process_time, the fair figure on a shared machine) is the one held against the
goals; wall time is printed beside it. Rendering is not timed.

Run from the repo root: python bench/bench_boticelli.py
"""

from __future__ import annotations

import functools
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TypeVar

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import robotd  # noqa: F401  first: the daemon's one BLAS thread (robotd/blas.py), set before numpy loads

# isort: split
import numpy as np

from drivers.sim.render import Renderer
from drivers.sim.world import load_world
from mapping.boticelli_method import (
    BOTICELLI_INTRINSICS,
    BoticelliMethod,
    BoticelliParams,
    scan_views,
)
from mapping.navpoly import evidence_ends, local_polygon, nav_polygon
from mapping.occupancy_fn import VoxelGrid, fit_occupancy, grid_free_range, grid_from_points, training_samples
from mapping.stereo import depth_from_pair
from mapping.types import Look, NavPolygon, Pose2D, View

T = TypeVar("T")

ROOT = Path(__file__).resolve().parents[1]
POSES = (Pose2D(2.0, 2.0, 0.3), Pose2D(1.0, 0.9, 2.0), Pose2D(3.0, 3.1, -2.4))


def timed(fn: Callable[[], T]) -> tuple[T, float, float]:
    """fn() with its CPU and wall time [s]."""
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c0, time.perf_counter() - t0


def bench_scan(method: BoticelliMethod, views: list[View], pose: Pose2D) -> dict[str, float]:
    """Time the THINK stages of one scan (each stage on the inputs the previous one produced)."""
    params = method.params
    method.think(Look(tuple(views), pose))  # the full THINK once, for the scan frame and kept points
    scan = method.last
    assert scan is not None
    row: dict[str, float] = {"features": len(scan.points)}
    pairs = list(zip(views[0::2], views[1::2], strict=True))
    _, row["depth_cpu"], row["depth_wall"] = timed(lambda: [depth_from_pair(a, b, params.stereo) for a, b in pairs])
    X, y = training_samples(scan.frame, scan.cameras, scan.points, scan.evidence, scan.sigma_r, params.occupancy.sensor)
    occ, row["aln_cpu"], row["aln_wall"] = timed(lambda: fit_occupancy(scan.frame, X, y, params.occupancy))
    row |= {"aln_samples": len(y), "aln_leaves": occ.aln.n_leaves, "aln_bytes": occ.aln.nbytes}
    angles = scan.local.angles

    def polygon() -> NavPolygon:
        occ.inverse = occ.aln.invert(2)  # the inversion itself (swap min/max, rescale weights) ...
        free_h = method.free_ranges(occ, angles)  # ... used at every polygon height
        reach = method.reach(scan.frame, scan.points, angles)
        surface = method.surface(pose, scan.points)
        loc = local_polygon(
            angles, free_h, (0.0, 0.0), method.robot_radius, params.navpoly, reach, method.blind, surface
        )
        return nav_polygon(pose, loc, params.navpoly)

    runs = [timed(polygon) for _ in range(20)]
    row["poly_cpu"] = statistics.median(r[1] for r in runs)
    row["poly_wall"] = statistics.median(r[2] for r in runs)

    def grid() -> VoxelGrid:
        g = grid_from_points(
            scan.frame, scan.cameras, scan.points, scan.evidence, scan.sigma_r, params.grid, params.occupancy.sensor
        )
        for h in params.navpoly.heights:
            grid_free_range(g, scan.frame, angles, h - method.mount.z, params.grid, params.navpoly.r_max)
        return g

    g, row["grid_cpu"], row["grid_wall"] = timed(grid)
    row["grid_bytes"] = g.nbytes
    # the daemon's way: pairs 1-14 integrated during the scan (`prepare`), THINK does the rest; with
    # the default (the batch fit on pairs 1-14 during the scan, 1 epoch over all in THINK), the
    # batch fit in THINK (occupancy.prefit_last 0), and training pair by pair (occupancy.pair_epochs 3)
    batch = replace(params, occupancy=replace(params.occupancy, prefit_last=0))
    pairwise = replace(params, occupancy=replace(params.occupancy, pair_epochs=3))
    for key, p in (("prefit", params), ("batch", batch), ("pairwise", pairwise)):
        m = BoticelliMethod(p, method.intrinsics)
        t_prep = time.process_time()
        for n in range(2, len(views) - 1, 2):
            m.prepare(Look(tuple(views[:n]), pose))
        row[f"{key}_prep_cpu"] = time.process_time() - t_prep
        _, row[f"{key}_left_cpu"], row[f"{key}_left_wall"] = timed(functools.partial(m.think, Look(tuple(views), pose)))
    return row


def bench_memory(method: BoticelliMethod, pose: Pose2D) -> dict[str, float]:
    """Time the remembered scans' stages with full memories: the scans `method` thought about, taken
    again from poses up to 0.3 m and 0.6 rad off (the ends and reaches of real scans)."""
    nav = method.params.navpoly
    ends, looks = list(method._ends), list(method._looks)
    rng = np.random.default_rng(7)
    for k in range(max(nav.remember, nav.doubt_scans)):
        dx, dy, dh = rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.6, 0.6)
        o, e = ends[k % len(ends)]
        shift = np.array([dx, dy])
        method._ends.append((o + shift, e + shift))
        q, reach = looks[k % len(looks)]
        method._looks.append((Pose2D(q.x + dx, q.y + dy, q.heading + dh), reach))
    assert method.last is not None and method.last.local.reach is not None
    angles, reach = method.last.local.angles, method.last.local.reach
    now = evidence_ends(angles, reach, (method.mount.x, method.mount.y), method.robot_radius, nav)
    row: dict[str, float] = {}
    for key, fn in (
        ("remembered", lambda: method.remembered(pose, angles, reach, now)),
        ("doubted", lambda: method.doubted(pose, angles)),
    ):
        runs = [timed(fn) for _ in range(10)]
        row[f"{key}_cpu"] = statistics.median(r[1] for r in runs)
        row[f"{key}_wall"] = statistics.median(r[2] for r in runs)
    return row


def main() -> None:
    world = load_world(ROOT / "config" / "worlds" / "arena.yaml")
    intr = BOTICELLI_INTRINSICS
    renderer = Renderer(world, intr)
    method = BoticelliMethod(BoticelliParams(), intr)
    rows = [
        bench_scan(method, scan_views(renderer, method, pose, intr, np.random.default_rng(k)), pose)
        for k, pose in enumerate(POSES)
    ]

    memory = bench_memory(method, POSES[-1])

    def med(key: str) -> float:
        return statistics.median(r[key] for r in rows)

    print(f"boticelli_features_per_scan: {med('features'):.0f} (15 pairs, 160x120)")
    print(
        f"boticelli_depth_15_pans: {med('depth_cpu'):.2f} s CPU ({med('depth_wall'):.2f} s wall) per scan (goal <= 1 s)"
    )
    print(
        f"boticelli_aln_training: {med('aln_cpu'):.2f} s CPU ({med('aln_wall'):.2f} s wall) for "
        f"{med('aln_samples'):.0f} samples -> {med('aln_leaves'):.0f} pieces (goal <= 2 s)"
    )
    for key in ("prefit", "batch", "pairwise"):
        print(
            f"boticelli_{key}_prepare: {med(f'{key}_prep_cpu'):.2f} s CPU for pairs 1-14 during the scan; "
            f"left for THINK after the last pair: {1000 * med(f'{key}_left_cpu'):.0f} ms CPU "
            f"({1000 * med(f'{key}_left_wall'):.0f} ms wall)"
        )
    print(
        f"boticelli_inversion_polygon: {1000 * med('poly_cpu'):.1f} ms CPU ({1000 * med('poly_wall'):.1f} ms wall) "
        f"(goal <= 20 ms)"
    )
    print(
        f"boticelli_remembered_scans: ends and walls' feet of 8 scans {1000 * memory['remembered_cpu']:.1f} ms CPU "
        f"({1000 * memory['remembered_wall']:.1f} ms wall), doubted floor of 16 scans "
        f"{1000 * memory['doubted_cpu']:.1f} ms CPU ({1000 * memory['doubted_wall']:.1f} ms wall) (in THINK)"
    )
    print(f"boticelli_aln_memory: {med('aln_bytes') / 1024:.1f} KiB")
    print(
        f"boticelli_grid_baseline: {med('grid_cpu'):.2f} s CPU ({med('grid_wall'):.2f} s wall), "
        f"{med('grid_bytes') / 2**20:.1f} MiB (5 cm voxels, 8 x 8 x 1.2 m)"
    )
    print(f"boticelli_memory_ratio_grid_over_aln: {med('grid_bytes') / med('aln_bytes'):.0f}x")


if __name__ == "__main__":
    main()
