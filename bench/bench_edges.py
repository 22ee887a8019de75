"""Edge evidence grid method: time per frame per stage at 640 x 480 (goal: edges + pose + votes +
peaks + features <= 10 ms per frame).

Frames: the office world's 20-frame acceptance drive rendered once by the simulator, odometry with
1 % / 0.5 deg/m error; the method runs over them `REPEATS` times and the medians are printed.
Run from the repo root: python bench/bench_edges.py
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import robotd  # noqa: F401  first: the daemon's one BLAS thread (robotd/blas.py), set before numpy loads

# isort: split
import numpy as np

from drivers.sim.render import Renderer
from drivers.sim.world import load_world
from mapping.camera import CameraMount, Intrinsics, camera_pose
from mapping.edge_method import STAGES, EdgeMethod, EdgeParams, odometry_along, straight_route
from mapping.types import Look, View

REPEATS = 5
GOAL_STAGES = ("edges", "pose", "votes", "peaks", "features")


def main() -> None:
    world = load_world(Path(__file__).resolve().parents[1] / "config/worlds/office.yaml")
    intr = Intrinsics.from_fov(640, 480, math.radians(60))
    mount = CameraMount(x=0.1, z=0.55)
    route = straight_route(world.start.x, world.start.y, world.start.heading, steps=20, step=0.1)
    odo = odometry_along(route, 0.01, math.radians(0.5), 0)
    ren = Renderer(world, intr)
    rng = np.random.default_rng(0)
    frames = [ren.render(camera_pose(p.x, p.y, p.heading, mount), noise_sigma=2.0, rng=rng) for p in route]

    per_stage: dict[str, list[float]] = {k: [] for k in STAGES}
    goal: list[float] = []
    think: list[float] = []
    cpu: list[float] = []
    replays = replayed = 0
    for _ in range(REPEATS):
        m = EdgeMethod(EdgeParams(), None, mount)
        for i, (img, op) in enumerate(zip(frames, odo, strict=True)):
            t0, c0 = time.perf_counter(), time.process_time()
            upd = m.think(Look(views=(View(img, 0.1 * i, op, intr, mount),), pose=op))
            think.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            for k in STAGES:
                per_stage[k].append(upd.timings[k])
            goal.append(sum(upd.timings[k] for k in GOAL_STAGES))
        replays += m.replays
        replayed += m.replayed_frames
    ms = 1e3
    for k in STAGES:
        print(f"edges_stage_{k}: {ms * statistics.median(per_stage[k]):.2f} ms/frame median")
    print(
        f"edges_core_per_frame: {ms * statistics.median(goal):.2f} ms median, "
        f"{ms * float(np.percentile(goal, 90)):.2f} ms p90 (goal <= 10; {' + '.join(GOAL_STAGES)})"
    )
    print(
        f"edges_think_per_frame: {ms * statistics.median(think):.2f} ms median, {ms * max(think):.1f} ms max "
        f"(all stages; the max is a frame that replays the drive after an odometry recalibration)"
    )
    print(
        f"edges_think_cpu_per_frame: {ms * statistics.mean(cpu):.2f} ms mean CPU time, replays included "
        "(wall times above inflate on a shared machine; CPU time does less)"
    )
    processed = len(cpu) + replayed
    print(
        f"edges_cpu_per_processed_frame: {ms * sum(cpu) / processed:.2f} ms CPU "
        f"({processed / len(cpu):.1f} frame passes per frame with the replays)"
    )
    print(f"edges_replays_per_drive: {replays / REPEATS:.1f} (20 frames)")


if __name__ == "__main__":
    main()
