"""The short CI version of the autonomy acceptance (`python -m robotd.acceptance` is the full one):
the real daemon on simulated devices finds its way to the office goal post and stops near it."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from drivers.sim.world import load_world
from robotd.acceptance import GOAL_HALF_SIZE, run_explore, run_once

EXPLORE_CYCLES = 45
# measured: seed 0 reaches 0.80 (and stops) in 26-34 cycles since the planner keeps pursuing a far
# frontier viewpoint (21 before; one CI run had 0.68 at 25); the full acceptance runs to 80 %
EXPLORE_COVERAGE = 0.7


@pytest.mark.slow
@pytest.mark.timeout(900)  # ~30 s on a quiet 2-core machine
async def test_focus_pioneer_reaches_the_office_goal_without_collision(tmp_path: Path) -> None:
    w = load_world(Path("config/worlds/office.yaml"))
    assert w.goal is not None
    start_gap = math.hypot(w.goal.x - w.start.x, w.goal.y - w.start.y) - GOAL_HALF_SIZE - 0.26
    # the acceptance budget (80): office/focus took 19-60 cycles over seeds 0-9 (28 mean); seed 0 alone
    # varies with the daemon's timing: 23 in a batch, 31 and 44 in single runs, and one CI run was
    # still 2.45 m off at 60 (the sonar grid's detours)
    r = await run_once("office", "focus", 0, budget_cycles=80, time_scale=2.0, state_dir=tmp_path)
    print(f"\noffice/focus: gap {r.distance:.2f} m, {r.collisions} collisions, {r.cycles} cycles, "
          f"{r.sim_time:.0f} s simulated, {r.wall_time:.0f} s ({r.reason})")  # fmt: skip
    assert r.collisions == 0
    assert start_gap > 4.0
    assert r.reached, f"ended {r.distance:.2f} m from the goal post ({r.reason}, {r.events})"
    assert r.reason == "goal_reached"  # the robot knows it is there and stops


@pytest.mark.slow
@pytest.mark.timeout(900)
async def test_edges_pioneer_explores_the_arena_without_collision(tmp_path: Path) -> None:
    # the run ends once it has seen what the test asks (the full acceptance goes on to 0.80)
    r = await run_explore("arena", "edges", 0, budget_cycles=EXPLORE_CYCLES, time_scale=2.0, state_dir=tmp_path,
                          stop_at=EXPLORE_COVERAGE)  # fmt: skip
    print(f"\narena/edges explore: coverage {r['coverage']:.3f} of the reachable free area, {r['collisions']} "
          f"collisions, {r['cycles']} cycles, {r['wall_time']:.0f} s ({r['reason']})")  # fmt: skip
    assert r["collisions"] == 0
    assert r["coverage"] >= EXPLORE_COVERAGE
