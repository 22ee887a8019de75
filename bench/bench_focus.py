"""Floor focus grid: time per 640x480 frame through FocusMethod.think, per stage.

Frames are rendered once from the corridor world along the paper's Table 1 poses; thresholds come from
floor-only frames. Prints one line per figure.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import robotd  # noqa: E402, F401  first: the daemon's one BLAS thread (robotd/blas.py), set before numpy loads

# isort: split
import numpy as np  # noqa: E402

from drivers.sim.render import Renderer  # noqa: E402
from drivers.sim.world import load_world  # noqa: E402
from mapping.camera import Intrinsics, camera_pose  # noqa: E402
from mapping.floor_geometry import PAPER_HFOV, paper_mount  # noqa: E402
from mapping.focus import FocusParams  # noqa: E402
from mapping.focus_method import FocusMethod, calibrate_thresholds  # noqa: E402
from mapping.types import Look, Pose2D, View  # noqa: E402

TABLE1 = [
    (0, 0, 90), (-11, 66, 110), (-21, 108, 99), (-25, 141, 97), (-26, 176, 94), (-8, 248, 83),
    (1, 293, 76), (4, 315, 88), (4, 339, 96), (6, 375, 89), (4, 415, 100), (12, 456, 74),
]  # fmt: skip
GOAL_MS = 5.0


def main() -> None:
    world = load_world(ROOT / "config" / "worlds" / "corridor.yaml")
    intr = Intrinsics.from_fov(640, 480, PAPER_HFOV)
    mount = paper_mount()
    rng = np.random.default_rng(0)
    empty = Renderer(dataclasses.replace(world, walls=(), solids=(), goal=None), intr)
    cal = {
        b: [
            empty.render(camera_pose(float(x), float(y), float(h), mount), brightness=b, rng=rng)
            for x, y, h in rng.uniform((-3, -3, 0), (3, 3, 2 * math.pi), (4, 3))
        ]
        for b in (0.2, 1.0)
    }
    t0 = time.perf_counter()
    th = calibrate_thresholds(cal)
    t_cal = time.perf_counter() - t0
    r = Renderer(world, intr)
    poses = [Pose2D(x / 100, y / 100, math.radians(h)) for x, y, h in TABLE1]
    looks = [
        Look(
            views=(View(r.render(camera_pose(p.x, p.y, p.heading, mount), rng=rng), 0.0, p, intr, mount),),
            pose=p,
        )
        for p in poses
    ]
    method = FocusMethod(FocusParams(), intr, mount, th)
    for lk in looks:  # warm up caches (floor maps)
        method.think(lk)
    totals: list[float] = []
    cpu: list[float] = []
    stages: dict[str, list[float]] = {}
    for _ in range(25):
        method.reset()
        for lk in looks:
            t, c = time.perf_counter(), time.process_time()
            up = method.think(lk)
            totals.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
            for k, v in up.timings.items():
                stages.setdefault(k, []).append(v)
    med = 1e3 * statistics.median(totals)
    p90 = 1e3 * sorted(totals)[int(0.9 * len(totals))]
    print(f"focus_frame_time: {med:.2f} ms/frame median, {p90:.2f} ms p90 at 640x480 (goal <= {GOAL_MS:.0f} ms)")
    # process CPU time (all threads): what the frame costs when the shared machine does not preempt it
    print(f"focus_frame_cpu: {1e3 * statistics.median(cpu):.2f} ms/frame median CPU time")
    for k, v in stages.items():
        print(f"focus_stage_{k}: {1e3 * statistics.median(v):.3f} ms/frame")
    print(f"focus_calibration: {1e3 * t_cal:.0f} ms for {sum(len(v) for v in cal.values())} floor frames")


if __name__ == "__main__":
    main()
