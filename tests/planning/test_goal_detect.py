"""Goal post detection on frames rendered by the sim (real renderer, real OpenCV)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from drivers.sim.render import Renderer
from drivers.sim.world import World, parse_world
from mapping.camera import CameraMount, CameraPose, Intrinsics, camera_pose
from mapping.goal_detect import GoalPrior, GoalSighting, detect_goal

INTR = Intrinsics.from_fov(640, 480, math.radians(60))
SMALL = INTR.scaled(320, 240)  # for the negatives: the same camera, a quarter of the pixels
MOUNT = CameraMount(0.1, 0.0, 0.6)
WORLDS = Path(__file__).resolve().parents[2] / "config" / "worlds"


def open_world(goal: tuple[float, float] | None) -> World:
    doc: dict[str, Any] = {
        "version": 1,
        "floor": {
            "texture": {"pattern": "noise", "colour": [128, 118, 100], "contrast": 0.06, "scale": 0.02, "seed": 1}
        },
        "walls": [
            {
                "points": [[-12, -12], [12, -12], [12, 12], [-12, 12], [-12, -12]],
                "height": 2.4,
                "texture": {"pattern": "plain", "colour": [205, 200, 190]},
            }
        ],
        "start": {"x": 5, "y": 5, "heading": 0},
    }
    if goal is not None:
        doc["goal"] = {"position": list(goal)}
    return parse_world(doc, "test")


@pytest.fixture(scope="module")
def goal_renderer() -> Renderer:
    return Renderer(open_world((0.0, 0.0)), INTR)


def view_of_origin(rng: float, around: float, bearing: float, tilt: float = 0.0) -> CameraPose:
    """Camera `rng` m from the post at azimuth `around` [deg] from it, the post `bearing` [deg]
    left of the optical axis."""
    a = math.radians(around)
    cx, cy = -rng * math.cos(a), -rng * math.sin(a)
    head = a - math.radians(bearing)
    return camera_pose(cx - 0.1 * math.cos(head), cy - 0.1 * math.sin(head), head, MOUNT, 0.0, math.radians(tilt))


def errors(s: GoalSighting, pose: CameraPose) -> tuple[float, float, float]:
    """Range error [m], bearing error [deg], position error [m] for a post at the origin."""
    cam = pose.position
    true_range = math.hypot(cam[0], cam[1])
    true_az = math.atan2(-cam[1], -cam[0])
    return (
        s.range - true_range,
        math.degrees(math.remainder(s.bearing - true_az, 2 * math.pi)),
        math.hypot(s.x, s.y),
    )


@pytest.mark.parametrize("rng", [1.5, 4.0, 10.0])
def test_range_and_bearing_at_several_ranges_and_bearings(goal_renderer: Renderer, rng: float) -> None:
    for around, bearing in [(0.0, 22.0), (40.0, -22.0), (20.0, 5.0)]:
        pose = view_of_origin(rng, around, bearing)
        s = detect_goal(goal_renderer.render(pose), INTR, pose)
        assert s is not None, (rng, around, bearing)
        d_range, d_bear, d_pos = errors(s, pose)
        assert abs(d_range) < 0.03 * rng + 0.02, (rng, around, bearing, d_range)
        assert abs(d_bear) < 1.0, (rng, around, bearing, d_bear)
        assert d_pos < 0.03 * rng + 0.03
        # bearing relative to the camera: the post is `bearing` degrees to the left
        assert math.degrees(s.bearing_cam) == pytest.approx(bearing, abs=1.5)
        # check size: f * 0.1 m / depth along the optical axis, the visible faces' mean depth being
        # 0.1 / (cos t + sin t) before the post centre
        t = math.radians(around)
        depth = (rng - 0.1 / (math.cos(t) + math.sin(t))) * math.cos(math.radians(bearing))
        assert s.check_px == pytest.approx(INTR.fy * 0.1 / depth, rel=0.04)


def test_tilted_and_panned_head(goal_renderer: Renderer) -> None:
    # PTU pan 30 deg left, tilt 8 deg up, the robot turned so that the post is ahead of the head
    a = math.radians(30.0)
    pose = camera_pose(-3.0, 0.0, -a, MOUNT, a, math.radians(8.0))
    s = detect_goal(goal_renderer.render(pose), INTR, pose)
    assert s is not None
    d_range, d_bear, d_pos = errors(s, pose)
    assert abs(d_range) < 0.08 and abs(d_bear) < 1.0 and d_pos < 0.1


@pytest.mark.parametrize("rng", [1.0, 1.5])
def test_a_head_scanning_28_deg_down(goal_renderer: Renderer, rng: float) -> None:
    # the Boticelli head: 0.75 m up, the optical centre on a 21 cm arm, tilted 28 deg down (its
    # frames lean the post's edges: found only once re-projected upright)
    head = CameraMount(0.0, 0.0, 0.75, arm=(0.21, 0.0, 0.0))
    found = 0
    for around, bearing in [(0.0, 0.0), (30.0, 12.0), (-20.0, -10.0)]:
        a, b = math.radians(around), math.radians(bearing)
        x, y = -rng * math.cos(a), -rng * math.sin(a)  # the PTU axis, `rng` m from the post
        pose = camera_pose(x, y, a - b, head, 0.0, math.radians(-28.0))
        s = detect_goal(goal_renderer.render(pose), INTR, pose, prior=GoalPrior(0.3, 0.2, 1.0))
        if s is None:
            continue
        found += 1
        assert math.hypot(s.x, s.y) < 0.08, (rng, around, bearing, s)
        cam = pose.position
        true_bearing = math.remainder(math.atan2(-cam[1], -cam[0]) - (a - b), 2 * math.pi)
        assert math.degrees(s.bearing_cam) == pytest.approx(math.degrees(true_bearing), abs=3.0)
    assert found >= 2


@pytest.mark.parametrize("rng", [1.5, 4.0, 10.0])
def test_a_prior_finds_the_same_post_and_nothing_outside_its_disc(goal_renderer: Renderer, rng: float) -> None:
    for around, bearing in [(0.0, 22.0), (40.0, -22.0)]:
        pose = view_of_origin(rng, around, bearing)
        img = goal_renderer.render(pose)
        full = detect_goal(img, INTR, pose)
        assert full is not None
        # a commanded goal 0.6 m off, searched within 1 m of it: the same sighting
        near = detect_goal(img, INTR, pose, prior=GoalPrior(0.4, -0.45, 1.0))
        assert near is not None and math.hypot(near.x - full.x, near.y - full.y) < 0.02
        # a disc 2 m to the side of the post: its columns and scales hold no post
        a = math.radians(around)
        assert detect_goal(img, INTR, pose, prior=GoalPrior(-2.0 * math.sin(a), 2.0 * math.cos(a), 0.5)) is None


def test_a_prior_behind_the_camera_is_not_searched(goal_renderer: Renderer) -> None:
    pose = view_of_origin(3.0, 0.0, 0.0)  # camera at (-3.1, 0) looking along +x at the post
    assert detect_goal(goal_renderer.render(pose), INTR, pose, prior=GoalPrior(-6.0, 0.0, 1.0)) is None


def test_half_resolution_frames_use_scaled_intrinsics(goal_renderer: Renderer) -> None:
    pose = view_of_origin(3.0, 10.0, 5.0)
    img = goal_renderer.render(pose)
    small = img[::2, ::2].copy()  # the same camera at 320 x 240
    s = detect_goal(small, INTR, pose)
    assert s is not None
    assert abs(errors(s, pose)[0]) < 0.1


def test_nothing_in_an_empty_room() -> None:
    r = Renderer(open_world(None), SMALL)
    for around in (0.0, 200.0):
        pose = view_of_origin(3.0, around, 0.0)
        assert detect_goal(r.render(pose), SMALL, pose) is None


def chequered_solids(doc: dict[str, Any]) -> list[tuple[float, float]]:
    out = []
    for s in doc.get("solids", []):
        if s["texture"]["pattern"] == "checker" and s.get("z0", 0.0) < 1.0:
            p = np.asarray(s["polygon"], float)
            out.append((float(p[:, 0].mean()), float(p[:, 1].mean())))
    return out


@pytest.mark.parametrize("name", ["office", "cluttered", "corridor"])
def test_no_false_detection_without_a_goal(name: str) -> None:
    """Worlds with chequered boxes (coloured checks) and stripes but the goal removed: looking at
    every chequered box from two sides, and around at random, nothing is found."""
    doc = yaml.safe_load((WORLDS / f"{name}.yaml").read_text())
    boxes = chequered_solids(doc)
    assert boxes  # the worlds have chequered solids: the test means something
    doc.pop("goal", None)
    world = parse_world(doc, name)
    r = Renderer(world, SMALL)
    rng = np.random.default_rng(4)
    x0, y0, x1, y1 = world.bounds
    poses = []
    for bx, by in boxes:
        for side, dist in ((0.3, 1.5), (2.4, 2.2)):
            x, y = bx - dist * math.cos(side), by - dist * math.sin(side)
            if x0 < x < x1 and y0 < y < y1 and not world.collides(x, y, 0.3):
                poses.append(camera_pose(x, y, side, MOUNT))
    while len(poses) < len(boxes) * 2 + 2:
        x, y = rng.uniform(x0 + 0.4, x1 - 0.4), rng.uniform(y0 + 0.4, y1 - 0.4)
        if not world.collides(x, y, 0.3):
            poses.append(camera_pose(x, y, rng.uniform(-math.pi, math.pi), MOUNT))
    for pose in poses:
        assert detect_goal(r.render(pose), SMALL, pose) is None, pose.position


def test_found_in_the_arena_world() -> None:
    doc = yaml.safe_load((WORLDS / "arena.yaml").read_text())
    gx, gy = doc["goal"]["position"]
    r = Renderer(parse_world(doc, "arena"), INTR)
    st = doc["start"]
    pose = camera_pose(st["x"], st["y"], math.atan2(gy - st["y"], gx - st["x"]) + 0.2, MOUNT)
    s = detect_goal(r.render(pose), INTR, pose)
    assert s is not None
    assert math.hypot(s.x - gx, s.y - gy) < 0.03 * math.hypot(gx - st["x"], gy - st["y"]) + 0.03


@pytest.mark.parametrize(
    "texture",
    [
        # grey checks like the goal's but on a 0.5 m box: too wide for the post
        {"pattern": "checker", "colour": [235, 235, 235], "colour2": [25, 25, 25], "scale": 0.1},
        # grey horizontal stripes of the goal's pitch: every column in one phase
        {
            "pattern": "stripes",
            "colour": [235, 235, 235],
            "colour2": [25, 25, 25],
            "scale": 0.2,
            "direction": "horizontal",
        },
    ],
)
def test_grey_lookalikes_are_not_the_goal(texture: dict[str, Any]) -> None:
    doc: dict[str, Any] = {
        "version": 1,
        "floor": {"texture": {"pattern": "noise", "colour": [128, 118, 100], "contrast": 0.06, "scale": 0.02}},
        "walls": [
            {
                "points": [[-12, -12], [12, -12], [12, 12], [-12, 12], [-12, -12]],
                "height": 2.4,
                "texture": {"pattern": "plain", "colour": [205, 200, 190]},
            }
        ],
        "solids": [
            {"polygon": [[-0.25, -0.25], [0.25, -0.25], [0.25, 0.25], [-0.25, 0.25]], "height": 1.2, "texture": texture}
        ],
        "start": {"x": 5, "y": 5, "heading": 0},
    }
    world = parse_world(doc, "lookalike")
    r = Renderer(world, SMALL)
    for rng, around, bearing in [(2.0, 0.0, 0.0), (3.5, 30.0, 10.0), (6.0, 10.0, -15.0)]:
        pose = view_of_origin(rng, around, bearing)
        assert detect_goal(r.render(pose), SMALL, pose) is None, (rng, around, bearing)
