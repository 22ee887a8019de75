"""The cycle's goal bookkeeping: a goal post seen near a commanded goal corrects the goal's drift."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from drivers.clock import FakeClock
from drivers.sim.render import Renderer
from drivers.sim.world import parse_world
from mapping.camera import CameraMount, Intrinsics
from mapping.types import Look, Pose2D, View
from robotd.config import load_config
from robotd.cycle import Cycle

INTR = Intrinsics.from_fov(640, 480, math.radians(60))
MOUNT = CameraMount(0.1, 0.0, 0.6)


@pytest.fixture(scope="module")
def look() -> Look:
    """One frame from (-2.5, 0.3) facing east, the goal post at the origin (world = odometry frame)."""
    doc: dict[str, Any] = {
        "version": 1,
        "floor": {"texture": {"pattern": "noise", "colour": [128, 118, 100], "contrast": 0.06, "scale": 0.02}},
        "walls": [{"points": [[-8, -8], [8, -8], [8, 8], [-8, 8], [-8, -8]], "height": 2.4,
                   "texture": {"pattern": "plain", "colour": [205, 200, 190]}}],
        "start": {"x": -2.5, "y": 0.3, "heading": 0},
        "goal": {"position": [0.0, 0.0]},
    }  # fmt: skip
    pose = Pose2D(-2.5, 0.3, 0.0)
    view = View(np.zeros((1, 1, 3), np.uint8), 0.0, pose, INTR, MOUNT)
    img = Renderer(parse_world(doc, "test"), INTR).render(view.camera_pose(), rng=np.random.default_rng(0))
    return Look(views=(View(img, 0.0, pose, INTR, MOUNT),), pose=pose)


def cycle() -> tuple[Cycle, list[str]]:
    events: list[str] = []
    c = Cycle(load_config(None), FakeClock(), None, None, None, [], None,  # type: ignore[arg-type]
              lambda kind, *a: events.append(kind))  # fmt: skip
    return c, events


def test_a_sighting_near_the_commanded_goal_replaces_its_drifted_position(look: Look) -> None:
    c, _ = cycle()
    c.set_goal(0.35, -0.25)  # the commanded point, off by the odometry drift of the run
    c._look_for_goal(look)
    assert c.goal is not None and math.hypot(*c.goal) < 0.08
    assert c.goal_source == "command" and c.goal_commanded == (0.35, -0.25)


def test_a_post_far_from_the_commanded_goal_is_not_it(look: Look) -> None:
    c, _ = cycle()
    c.set_goal(3.0, 2.0)
    c._look_for_goal(look)
    assert c.goal == (3.0, 2.0)


def test_without_a_command_the_sighting_is_the_goal(look: Look) -> None:
    c, events = cycle()
    c._look_for_goal(look)
    assert c.goal is not None and math.hypot(*c.goal) < 0.08
    assert c.goal_source == "detected" and events == ["goal_seen"]


def test_the_snap_radius_grows_with_the_path_driven_since_the_command(look: Look) -> None:
    """A long drive drifts the commanded point by more than the 1 m snap: the post, sighted 1.6 m
    from it, is still the goal once the robot has driven far enough for that drift."""
    c, _ = cycle()
    c.set_goal(1.3, -0.9)  # 1.58 m off the post
    c._look_for_goal(look)
    assert c.goal == (1.3, -0.9)  # no path driven yet: too far to be it
    # LOOKs 6 m apart (blank frames: no sighting), then the one that sees the post: 24 m driven
    for x in (3.5, -2.5, 3.5):
        pose = Pose2D(x, 0.3, 0.0)
        c._look_for_goal(Look(views=(View(np.zeros((480, 640, 3), np.uint8), 0.0, pose, INTR, MOUNT),), pose=pose))
    c._look_for_goal(look)
    assert c.path_since_goal == pytest.approx(24.0)
    assert c.goal is not None and math.hypot(*c.goal) < 0.08
    c.set_goal(1.3, -0.9)  # a new command starts from its own point again
    assert c.goal_snap() == pytest.approx(1.0)


def test_the_goal_search_of_a_scan_runs_during_the_look(look: Look, monkeypatch: pytest.MonkeyPatch) -> None:
    """The LOOK's worker searches each pair's upper frame as it comes; THINK uses what it found, and
    searches again only where a cmd/goal since then changed the search."""
    import robotd.cycle

    blank = View(np.zeros((480, 640, 3), np.uint8), 0.0, look.pose, INTR, MOUNT)
    scan = Look(views=(look.views[0], blank, look.views[0], blank), pose=look.pose)
    c, _ = cycle()
    c.set_goal(0.35, -0.25)
    c._detect_goal_early(scan)
    calls: list[int] = []
    real = robotd.cycle.detect_goal

    def counted(*a: Any, **k: Any) -> Any:
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(robotd.cycle, "detect_goal", counted)
    c._look_for_goal(scan)
    assert calls == [] and c.goal is not None and math.hypot(*c.goal) < 0.08
    assert len(c.goal_sightings) == 2
    c._detect_goal_early(scan)  # before the next command ...
    c.set_goal(0.3, -0.2)  # ... which moves the search disc
    calls.clear()
    c._look_for_goal(scan)
    assert len(calls) == 2 and c.goal is not None and math.hypot(*c.goal) < 0.08
