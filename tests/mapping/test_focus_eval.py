"""Focus grid acceptance through `robotd eval` (the daemon, simulated devices, the real drivers):
the corridor run of the paper, first 5 frames of its table 1, floor brightness 10 % to 100 %."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]


SEEDS = (0, 1)  # odometry and sensor noise; the gate is on the mean, every run is printed


def eval_run(tmp: Path, world: Path, route: Path, seed: int) -> dict[str, Any]:
    out = tmp / f"out-{seed}"
    proc = subprocess.run(
        [sys.executable, "-m", "robotd", "eval", "--world", str(world), "--method", "focus", "--route", str(route),
         "--seed", str(seed), "--out", str(out)],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    result: dict[str, Any] = json.loads((out / "result.json").read_text())
    # the frames come from the route's poses: a leg the safety veto held short would score other views
    route_poses = yaml.safe_load(route.read_text())
    for got, want in zip(result["poses"], route_poses, strict=True):
        assert math.hypot(got["x"] - want["x"], got["y"] - want["y"]) < 0.1, (got, want)
    metrics: dict[str, Any] = result["metrics"]
    return metrics


@pytest.mark.slow
@pytest.mark.timeout(900)  # three daemon runs; ~25 s on a quiet 2-core machine
@pytest.mark.parametrize("brightness", [0.1, 1.0])  # the two ends of the 10 % to 100 % range
def test_focus_accuracy_through_eval(tmp_path: Path, brightness: float) -> None:
    world = yaml.safe_load((ROOT / "config/worlds/corridor.yaml").read_text())
    world["brightness"] = brightness
    wpath = tmp_path / "corridor.yaml"
    wpath.write_text(yaml.safe_dump(world))
    route = yaml.safe_load((ROOT / "config/routes/focus-corridor.yaml").read_text())[:5]
    rpath = tmp_path / "route.yaml"
    rpath.write_text(yaml.safe_dump(route))
    ious = []
    for seed in SEEDS:
        m = eval_run(tmp_path, wpath, rpath, seed)
        print(f"\nfocus corridor brightness {brightness:.1f} seed {seed}: occupied IoU (seen) {m['occupied_iou']}, "
              f"IoU (footprint) {m['occupied_iou_footprint']}, obstacle cells marked free "
              f"{m['obstacle_cells_marked_free']}, free agreement {m['free_agreement']}")  # fmt: skip
        assert m["obstacle_cells_marked_free"] == 0
        ious.append(m["occupied_iou"])
    assert sum(ious) / len(ious) >= 0.8, ious
