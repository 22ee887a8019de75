"""`robotd eval` output against the contract in ../shared/specs/world.md."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from mapping.types import OccupancyGrid
from robotd.evaluate import Frame2D, grid_to_world, load_route

ROOT = Path(__file__).resolve().parents[2]


def test_frame_transforms_round_trip() -> None:
    fr = Frame2D(1.0, 2.0, math.radians(30))
    p = fr.inverse_pose(3.0, -1.0, 0.5)
    x, y, h = fr.pose(p)
    assert math.isclose(x, 3.0) and math.isclose(y, -1.0) and math.isclose(h, 0.5)
    cov = fr.cov([[4e-4, 0.0], [0.0, 1e-4]])
    assert math.isclose(np.trace(cov), 5e-4)


def test_grid_to_world_moves_an_occupied_cell_to_its_world_place() -> None:
    prob = np.full((40, 40), 0.5, np.float32)
    prob[20, 30] = 0.9  # odometry cell centre (0.5 + 30.5*0.05, -1 + 20.5*0.05) = (2.025, 0.025)
    grid = OccupancyGrid(prob, 0.05, (0.5, -1.0))
    fr = Frame2D(1.0, 1.0, math.pi / 2)
    w = grid_to_world(grid, fr)
    rows, cols = np.nonzero(w.prob > 0.8)
    assert len(rows) == 1
    wx = w.origin[0] + (cols[0] + 0.5) * w.resolution
    wy = w.origin[1] + (rows[0] + 0.5) * w.resolution
    ex, ey = fr.point(2.025, 0.025)
    assert abs(wx - ex) <= 0.05 and abs(wy - ey) <= 0.05


def test_route_file_errors_name_the_entry(tmp_path: Path) -> None:
    p = tmp_path / "r.yaml"
    p.write_text("- {x: 1, y: 2}\n- {x: a, y: 2}\n")
    from robotd.evaluate import EvalError

    with pytest.raises(EvalError, match=r"\[1\]: x, y, heading must be numbers"):
        load_route(p)


def run_eval(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "robotd", "eval", *args], capture_output=True, text=True,
                          timeout=300, cwd=ROOT)  # fmt: skip


def test_bad_arguments_exit_2(tmp_path: Path) -> None:
    proc = run_eval("--world", str(tmp_path / "missing.yaml"), "--method", "edges", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert "missing.yaml" in proc.stderr


@pytest.mark.slow
def test_eval_writes_the_specified_result(tmp_path: Path) -> None:
    route = tmp_path / "route.yaml"
    # three LOOKs in the office world: start pose, then two 100 mm steps along the start heading
    world = yaml.safe_load((ROOT / "config/worlds/office.yaml").read_text())
    s = world["start"]
    h = math.radians(s.get("heading", 0))
    route.write_text(yaml.safe_dump([
        {"x": s["x"] + i * 0.1 * math.cos(h), "y": s["y"] + i * 0.1 * math.sin(h), "heading": s.get("heading", 0)}
        for i in range(3)
    ]))  # fmt: skip
    out = tmp_path / "out"
    proc = run_eval("--world", "config/worlds/office.yaml", "--method", "edges", "--route", str(route),
                    "--seed", "3", "--out", str(out), "--time-scale", "4")  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((out / "result.json").read_text())
    assert res["version"] == 1 and res["method"] == "edges" and res["world"] == "office" and res["seed"] == 3
    assert res["frames"] == 3 == len(res["poses"])
    for p in res["poses"]:
        assert set(p) >= {"t", "x", "y", "heading", "x_odo", "y_odo", "heading_odo"}
    last = res["poses"][-1]
    assert math.hypot(last["x"] - (s["x"] + 0.2 * math.cos(h)), last["y"] - (s["y"] + 0.2 * math.sin(h))) < 0.05
    for f in res["features"]:
        assert set(f) >= {"x", "y", "cov", "confidence", "seen"}
        assert len(f["cov"]) == 2 and len(f["cov"][0]) == 2
    assert isinstance(res["depth_points"], list) and isinstance(res["navpolys"], list)
    assert isinstance(res["metrics"], dict) and "edges_seen" in res["metrics"]
    # the daemon's events are kept (what explains a leg that went stale): the route put it in auto
    assert any(e["kind"] == "mode" and e.get("to") == "auto" for e in res["events"]), res["events"]
    assert all(isinstance(e["t"], float) for e in res["events"])
    if res["grid"]:
        meta = yaml.safe_load((out / res["grid"]["yaml"]).read_text())
        assert set(meta) >= {"image", "resolution", "origin", "occupied_thresh", "free_thresh", "negate"}
        assert (out / meta["image"]).exists()
