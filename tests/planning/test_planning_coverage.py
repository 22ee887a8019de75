"""Floor coverage by the camera model and its frontier (exploration points for every method)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from mapping.camera import CameraMount, Intrinsics, camera_pose
from planning.coverage import CoverageParams, FloorCoverage, floor_band

INTR = Intrinsics.from_fov(320, 240, math.radians(60))
MOUNT = CameraMount(0.0, 0.0, 0.5)  # level camera 0.5 m up: the floor shows from ~1.5 m on
NONE = np.zeros((0, 2))


def seen_at(cov: FloorCoverage, x: float, y: float) -> bool:
    c, r = np.floor((np.array([x, y]) - cov.origin) / cov.params.resolution).astype(int)
    return bool(cov.seen[r, c])


def test_a_view_marks_the_floor_in_its_wedge_only() -> None:
    cov = FloorCoverage(CoverageParams(max_range=3.0))
    new = cov.add_view(camera_pose(0.0, 0.0, 0.0, MOUNT), INTR, NONE)
    assert new > 50 and math.isclose(cov.seen_area(), new * 0.01)
    assert seen_at(cov, 2.5, 0.0) and seen_at(cov, 2.5, 0.8)  # ahead, inside the 30 deg half-angle
    assert not seen_at(cov, 2.5, 2.0)  # outside the field of view
    assert not seen_at(cov, 0.5, 0.0)  # below the image: too near for a level camera at 0.5 m
    assert not seen_at(cov, -2.0, 0.0) and not seen_at(cov, 3.5, 0.0)  # behind; beyond max_range
    assert cov.add_view(camera_pose(0.0, 0.0, 0.0, MOUNT), INTR, NONE) == 0


def test_known_obstacles_hide_what_lies_behind_them() -> None:
    cov = FloorCoverage()
    cov.add_view(camera_pose(0.0, 0.0, 0.0, MOUNT), INTR, np.array([[1.8, 0.0]]))
    assert seen_at(cov, 1.7, 0.0) and not seen_at(cov, 2.6, 0.0)
    assert seen_at(cov, 2.6, 0.6)  # another bearing


def test_frontier_is_the_rim_of_the_seen_floor_and_keeps_clear_of_obstacles() -> None:
    cov = FloorCoverage(CoverageParams(max_range=3.0))
    for k in range(8):  # look all round from the origin (overlapping views)
        cov.add_view(camera_pose(0.0, 0.0, k * math.pi / 4, MOUNT), INTR, NONE)
    pts = cov.frontier(NONE, clearance=0.26)
    r = np.hypot(pts[:, 0], pts[:, 1])
    assert len(pts) >= 12
    # the rim: the inner edge (~1.5 m, the floor the level camera cannot see) and the outer (3 m)
    assert np.all((np.abs(r - 3.0) < 0.35) | (r < 1.9))
    assert np.any(np.abs(r - 3.0) < 0.35) and np.any(r < 1.9)
    blocked = cov.frontier(np.array([[3.0, 0.0]]), clearance=0.5)
    assert np.all(np.hypot(blocked[:, 0] - 3.0, blocked[:, 1]) >= 0.5)


def test_the_raster_grows_without_moving_what_was_seen() -> None:
    cov = FloorCoverage(CoverageParams(max_range=2.5))
    cov.add_view(camera_pose(0.0, 0.0, 0.0, MOUNT), INTR, NONE)
    before = cov.seen_area()
    cov.add_view(camera_pose(20.0, -15.0, math.pi, MOUNT), INTR, NONE)  # far outside the first raster
    assert seen_at(cov, 2.0, 0.0) and seen_at(cov, 18.0, -15.0)
    assert math.isclose(cov.seen_area(), 2 * before, rel_tol=0.05)


def wall(x: float, y0: float, y1: float) -> np.ndarray:
    ys = np.arange(y0, y1, 0.05)
    return np.column_stack([np.full(len(ys), x), ys])


def test_a_wall_the_sonar_found_later_hides_the_floor_and_weakens_the_frontier_behind_it() -> None:
    # a plain wall at x = 2 the camera method did not see: the first view counts the floor behind
    # it as seen and its rim there is a frontier; once the sonar has the wall, the rim behind it
    # pulls less (the way round is long: a waypoint on this side stands for it), and the wall
    # hides the floor from later views
    cov = FloorCoverage(CoverageParams(max_range=3.0, wall_looks=1))
    cov.add_view(camera_pose(0.0, 0.0, 0.0, MOUNT), INTR, NONE)
    rim = cov.frontier(NONE, clearance=0.26)
    assert np.any(rim[:, 0] > 2.2)
    pts, w = cov.targets(rim, (0.0, 0.0), 0.2)
    np.testing.assert_array_equal(pts, rim)  # no walls: all of it, in full
    np.testing.assert_array_equal(w, 1.0)
    cov.add_walls(wall(2.0, -20.0, 20.0), NONE)
    rim = cov.frontier(NONE, clearance=0.26)
    pts, w = cov.targets(rim, (0.0, 0.0), 0.2)
    behind = rim[:, 0] > 2.0
    assert behind.any() and (~behind).sum() >= 3
    np.testing.assert_array_equal(w[: len(rim)], np.where(behind, 0.25, 1.0))
    assert len(pts) == len(rim) + 1 and pts[-1, 0] < 2.0 - 0.2 and w[-1] == 1.0  # the waypoint, this side
    cov.add_view(camera_pose(0.0, 0.0, math.radians(30), MOUNT), INTR, NONE)
    assert not seen_at(cov, 2.6, 1.6)  # behind the wall in the new view's wedge
    assert seen_at(cov, 1.6, 0.9)


def test_the_frontier_beyond_a_door_gives_a_waypoint_in_the_doorway() -> None:
    cov = FloorCoverage(CoverageParams(max_range=3.0, wall_looks=1))
    cov.add_view(camera_pose(0.0, 0.0, 0.0, MOUNT), INTR, NONE)  # sees floor beyond x = 2 round y = 0
    cov.add_walls(np.vstack([wall(2.0, -20.0, 2.5), wall(2.0, 3.5, 20.0)]), NONE)  # a 1 m door at y = 3
    rim = cov.frontier(NONE, clearance=0.26)
    pts, w = cov.targets(rim, (0.0, 0.0), 0.2)
    assert len(pts) == len(rim) + 1 and w[-1] == 1.0
    assert math.dist(pts[-1], (2.0, 3.0)) < 0.7, pts[-1]


def test_a_look_tries_the_floor_it_sees_from_near_once_however_many_frames_saw_it() -> None:
    # a frontier point is given up after a few tries: LOOKs that saw it from near and still left
    # the floor beyond it unseen; standing beside it, looking away, is no try
    cov = FloorCoverage(CoverageParams(max_range=3.0))
    box = np.array([[1.95, 0.0]])  # hides the floor beyond 1.9 m on its bearing
    frames = [(camera_pose(0.0, 0.0, a, MOUNT), INTR) for a in (0.0, 0.05)]  # two frames, one LOOK
    assert cov.add_look(frames, box, near=2.0) > 0
    near, far, open_ = np.array([[1.85, 0.0]]), np.array([[2.8, 0.5]]), np.array([[1.8, 0.5]])
    assert seen_at(cov, 1.85, 0.0) and seen_at(cov, 2.8, 0.5) and not seen_at(cov, 2.1, 0.0)
    assert cov.tried(near)[0] == 1 and cov.tried(far)[0] == 0  # seen from 2.8 m: not near enough to try
    assert cov.tried(open_)[0] == 0  # the view went on past it: no try, whatever else lies round it
    cov.add_look([(camera_pose(1.5, 0.0, math.pi, MOUNT), INTR)], box, near=2.0)  # beside it, looking away
    assert cov.tried(near)[0] == 1
    cov.add_look([(camera_pose(0.2, 0.0, 0.0, MOUNT), INTR)], box, near=2.0)
    assert cov.tried(near)[0] == 2 and cov.tried(np.array([[40.0, 0.0]]))[0] == 0  # outside the raster: none


def test_where_the_frame_ends_the_floor_its_view_stops_at_is_no_try() -> None:
    # the focus paper's camera sees the floor 0.26 to 1.3 m ahead: the floor past the band's far
    # end is out of its image, not hidden, however often it looks there
    focus = Intrinsics.from_fov(640, 480, math.radians(48), math.radians(37))
    mount = CameraMount(0.0, 0.0, 1.09, tilt0=math.radians(-58))
    cov = FloorCoverage(CoverageParams(max_range=3.0))
    for _ in range(3):
        cov.add_look([(camera_pose(0.0, 0.0, 0.0, mount), focus)], NONE, near=2.0)
    rim = np.array([[x, 0.0] for x in np.arange(0.3, 1.5, 0.1) if seen_at(cov, x, 0.0)])
    assert rim[-1, 0] > 1.2 and not seen_at(cov, rim[-1, 0] + 0.1, 0.0)  # the band's far end
    assert (cov.tried(rim) == 0).all()
    boxed = FloorCoverage(cov.params)
    boxed.add_look([(camera_pose(0.0, 0.0, 0.0, mount), focus)], wall(1.0, -0.3, 0.3), near=2.0)
    assert not seen_at(boxed, 1.05, 0.0) and boxed.tried(np.array([[0.95, 0.0]]))[0] == 1  # a box 1 m out: a try


def test_the_waypoint_stays_until_the_robot_is_at_it_or_loses_sight_of_it() -> None:
    # two doors as far from the robot: found afresh each cycle, a step toward one door's waypoint
    # can make the other door nearer, and the robot went to and fro between two poses
    cov = FloorCoverage(CoverageParams(max_range=3.0, wall_looks=1, waypoint_reach=0.5))
    cov.add_view(camera_pose(0.0, 0.0, 0.0, MOUNT), INTR, NONE)
    cov.add_walls(np.vstack([wall(2.0, -20.0, -3.0), wall(2.0, -2.0, 2.0), wall(2.0, 3.0, 20.0)]), NONE)
    rim = cov.frontier(NONE, clearance=0.26)
    first = cov.targets(rim, (0.0, 0.1), 0.2)[0][-1]
    assert first[1] > 1.5 and cov.waypoint is not None and np.array_equal(cov.waypoint, first)  # the north door
    fresh = FloorCoverage(cov.params)
    fresh.seen, fresh.walls, fresh._sonar, fresh.origin = (
        cov.seen.copy(),
        cov.walls.copy(),
        cov._sonar.copy(),
        cov.origin.copy(),
    )
    assert fresh.targets(rim, (0.0, -0.1), 0.2)[0][-1][1] < -1.5  # from 0.2 m south, afresh: the south door
    np.testing.assert_array_equal(cov.targets(rim, (0.0, -0.1), 0.2)[0][-1], first)  # kept
    near = (first[0] - 0.3, first[1] - 0.2)  # within reach of it: the next one
    assert math.dist(cov.targets(rim, near, 0.2)[0][-1], first) > 0.1
    cov.waypoint = first
    cov.add_walls(wall(1.0, -5.0, 5.0), NONE)  # now out of sight from the start
    pts = cov.targets(cov.frontier(NONE, clearance=0.26), (0.0, 0.0), 0.2)[0]
    assert not any(np.array_equal(p, first) for p in pts)


def test_a_wall_is_what_the_sonar_finds_at_three_looks_and_its_beams_can_clear_it() -> None:
    cov = FloorCoverage()
    both = np.vstack([wall(2.0, -1.0, 1.0), wall(-2.0, -1.0, 1.0)])
    cov.add_walls(both, NONE)
    cov.add_walls(both, NONE)
    assert not cov.walls.any()  # a wide beam's arc is briefly occupied beside what it hit
    cov.add_walls(both, NONE)
    n = int(cov.walls.sum())
    assert n > 0
    cov.add_walls(NONE, NONE)  # the sonar says nothing (faded, or out of reach): kept
    assert int(cov.walls.sum()) == n
    cov.add_walls(NONE, wall(2.0, -1.0, 1.0))  # a beam went through: it was a wrong arc
    assert 0 < int(cov.walls.sum()) < n
    assert not cov.walls[cov._cells(np.array([[2.0, 0.0]]))].any()
    assert cov.walls[cov._cells(np.array([[-2.0, 0.0]]))].all()


def room_unseen_beyond_x3() -> tuple[FloorCoverage, np.ndarray, np.ndarray]:
    """A raster seen up to x = 3 m and unseen beyond, with its cell centres' x and y."""
    cov = FloorCoverage()
    cov._ensure(np.array([-3.0, -3.0]), np.array([6.0, 6.0]))
    x = cov.origin[0] + (np.arange(cov.seen.shape[1]) + 0.5) * 0.1
    y = cov.origin[1] + (np.arange(cov.seen.shape[0]) + 0.5) * 0.1
    gx, gy = np.meshgrid(x, y)
    cov.seen[:] = gx < 3.0
    return cov, gx, gy


def test_a_frontier_point_pulls_by_the_unseen_floor_round_it() -> None:
    cov, gx, gy = room_unseen_beyond_x3()  # an unseen room beyond x = 3 ...
    cov.seen[np.hypot(gx - 1.0, gy - 1.0) < 0.2] = False  # ... and a speck behind a box
    w = cov.gain(np.array([[2.95, 0.0], [1.25, 1.0], [-2.0, -2.0]]))
    assert w[0] > 0.8  # the room's rim: about half of its disc unseen
    assert 0.1 <= w[1] < 0.3  # the speck's
    assert w[2] == 0.1  # nothing unseen near: the floor weight
    cov.walls[gx > 3.0] = True  # unless what lies beyond is wall
    assert cov.gain(np.array([[2.95, 0.0]]))[0] < 0.2


def test_in_explore_a_point_pulls_by_the_unseen_floor_a_look_from_it_would_show() -> None:
    cov, gx, gy = room_unseen_beyond_x3()  # an unseen room beyond x = 3 ...
    cov.seen[np.hypot(gx + 1.0, gy + 1.0) < 0.2] = False  # ... and a speck behind a box, out of its view
    w = cov.view_gain(np.array([[2.95, 0.0], [-0.75, -1.0], [-2.0, 2.0]]), NONE)
    assert w[0] == 1.0  # the room's rim: half a disc of 3 m unseen
    assert w[1] < 0.3  # the speck's
    assert w[2] == 0.1  # nothing unseen in view: the floor weight
    # a wall along x = 3 with a door at |y| < 0.5: its foot shows nothing, the doorway the room
    cov.walls[(np.abs(gx - 3.05) < 0.06) & (np.abs(gy) > 0.5)] = True
    foot, door = cov.view_gain(np.array([[2.95, 2.0], [2.6, 0.0]]), NONE)
    assert foot < 0.3 and door == 1.0
    assert cov.gain(np.array([[2.95, 2.0]]))[0] > 0.3  # (the unseen floor near the foot rates it higher)
    assert cov.view_gain(np.array([[2.6, 0.0]]), wall(3.2, -0.6, 0.6))[0] < 0.3  # a box in the doorway hides it


def test_the_floor_band_of_a_level_and_of_a_tilted_camera() -> None:
    # level at 0.5 m, 45 deg vertical field (240 / 320 of 60 deg wide): floor from 0.5 / tan(22.5 deg)
    near, far = floor_band(camera_pose(0.0, 0.0, 0.0, MOUNT), INTR, 3.0)
    vfov = 2 * math.atan(120 / INTR.fy)
    assert math.isclose(near, 0.5 / math.tan(vfov / 2), rel_tol=0.02) and far == 3.0
    # the focus paper's camera: 1.09 m up, 58 deg down, 37 deg tall: 0.26 to 1.3 m ahead
    focus = Intrinsics.from_fov(640, 480, math.radians(48), math.radians(37))
    near, far = floor_band(camera_pose(0.0, 0.0, 0.0, CameraMount(0.0, 0.0, 1.09, tilt0=math.radians(-58))), focus, 3.0)
    assert abs(near - 0.26) < 0.02 and abs(far - 1.31) < 0.03
    up = camera_pose(0.0, 0.0, 0.0, CameraMount(0.0, 0.0, 0.5, tilt0=math.radians(40)))
    assert floor_band(up, INTR, 3.0) == (0.0, 0.0)  # sees no floor


def test_a_frontier_viewpoint_stands_back_on_the_seen_side_facing_the_point() -> None:
    cov = FloorCoverage(CoverageParams(max_range=3.0))
    # the robot at the origin looked east: the floor 1.5-3 m east is seen, the rest is not
    cov.add_view(camera_pose(0.0, 0.0, 0.0, MOUNT), INTR, NONE)
    far_rim = np.array([[2.95, 0.0]])  # the far edge of the seen wedge, unseen beyond it to the east
    vp, heading = cov.viewpoints(far_rim, 1.0, NONE, 0.3)
    assert np.allclose(vp, [[1.95, 0.0]], atol=0.15)  # 1 m back, west, on seen floor
    assert abs(math.remainder(heading[0] - 0.0, math.tau)) < math.radians(10)  # facing east, at the point
    # the near rim (the camera's blind zone lies west of it): standing back means further east
    near_rim = np.array([[1.0, 0.0]])
    vp, heading = cov.viewpoints(near_rim, 1.0, NONE, 0.3)
    assert vp[0, 0] > 1.4 and abs(math.remainder(heading[0] - math.pi, math.tau)) < math.radians(15)
    # an obstacle where the viewpoint would be: nearer (3/4 or 1/2 of the way), never onto it
    vp, _ = cov.viewpoints(far_rim, 1.0, np.array([[1.95, 0.0]]), 0.3)
    assert np.hypot(vp[0, 0] - 1.95, vp[0, 1]) >= 0.3 and vp[0, 0] < 2.95
    # no seen side at all (a point in unseen floor): the point itself, no heading
    vp, heading = cov.viewpoints(np.array([[-2.0, 0.0]]), 1.0, NONE, 0.3)
    assert np.allclose(vp, [[-2.0, 0.0]]) and np.isnan(heading[0])


def ends_on_bearings(origin: tuple[float, float], reach: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """A LOOK's floor ends (360 bearings) from `origin`, `reach(bearings)` [m] along each."""
    b = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    r = reach(b)
    return np.column_stack([origin[0] + r * np.cos(b), origin[1] + r * np.sin(b)])


def to_wall(origin: tuple[float, float], x_wall: float) -> Callable[[np.ndarray], np.ndarray]:
    """Evidence ending at a plain wall x = x_wall ahead (+- 0.1 m of noise), at 1.2 m elsewhere."""
    rng = np.random.default_rng(int(10 * origin[0]))

    def reach(b: np.ndarray) -> np.ndarray:
        c = np.cos(b)
        r = np.where(c > 0.3, (x_wall - origin[0]) / np.maximum(c, 1e-9), 1.2)
        return np.minimum(r, 2.9) + rng.uniform(-0.1, 0.1, len(b))

    return reach


def test_where_floor_evidence_ends_from_ranges_apart_is_a_wall_foot_and_the_frontier_there_goes() -> None:
    cov = FloorCoverage()
    # three LOOKs walking at a plain wall x = 2.5: its foot ends the evidence at ranges 2.5, 2.0, 1.5
    for x in (0.0, 0.5, 1.0):
        cov.add_ends(np.array([x, 0.0]), ends_on_bearings((x, 0.0), to_wall((x, 0.0), 2.5)), near=0.2)
        cov.add_view(camera_pose(x, 0.0, 0.0, MOUNT), INTR, ends_on_bearings((x, 0.0), to_wall((x, 0.0), 2.5)))
    feet = cov._centres(*np.nonzero(cov.walls))
    at_wall = np.abs(feet[:, 0] - 2.5) <= 0.2
    assert at_wall.sum() >= 20
    # the texture's give-out 1.2 m round each LOOK moved with the robot: no range agreed there
    assert at_wall.all()
    pts = cov.frontier(NONE, clearance=0.2)
    assert not np.any((np.abs(pts[:, 0] - 2.5) < 0.2) & (np.abs(pts[:, 1]) < 0.5))
    # but a foot is as patchy as the evidence: no weaker pull through it, no way round it
    kept, weights = cov.targets(pts, (1.0, 0.0), 0.16)
    assert len(kept) == len(pts) and np.all(weights == 1.0) and cov.waypoint is None
    # a LOOK from nearer whose evidence runs on through where the "wall" was (it was a box, moved): gone
    cov.add_ends(np.array([1.5, 0.0]), ends_on_bearings((1.5, 0.0), lambda b: np.full(len(b), 2.8)), near=0.2)
    feet = cov._centres(*np.nonzero(cov.walls))
    assert not np.any((np.abs(feet[:, 0] - 2.5) <= 0.2) & (np.abs(feet[:, 1]) < 0.3))


def test_evidence_giving_out_at_one_range_is_no_wall_however_often_it_is_seen() -> None:
    cov = FloorCoverage()
    # a robot standing still (or turning) sees its own ends again: the range never differs
    for _ in range(6):
        cov.add_ends(np.array([0.0, 0.0]), ends_on_bearings((0.0, 0.0), lambda b: np.full(len(b), 1.8)), near=0.2)
    # ends under the robot (no evidence at all on a bearing) say nothing
    cov.add_ends(np.array([1.0, 0.0]), ends_on_bearings((1.0, 0.0), lambda b: np.full(len(b), 0.1)), near=0.2)
    assert not cov.walls.any()


def test_floor_ends_bound_the_floor_from_where_they_were_measured_not_from_the_camera() -> None:
    # a camera on an arm 0.21 m ahead of the PTU axis; the scan found no floor evidence on any
    # bearing (ends 0.1 m from the axis): seen from the camera those ends lie behind it and hid nothing
    arm = CameraMount(0.21, 0.0, 0.5)
    ends = ends_on_bearings((0.0, 0.0), lambda b: np.full(len(b), 0.1))
    leaky = FloorCoverage()
    assert leaky.add_look([(camera_pose(0.0, 0.0, 0.0, arm), INTR)], ends, 2.0) > 50
    cov = FloorCoverage()
    assert cov.add_look([(camera_pose(0.0, 0.0, 0.0, arm), INTR)], NONE, 2.0, (np.zeros(2), ends)) == 0
    # evidence to 2 m ahead: counted to there, not beyond
    far = ends_on_bearings((0.0, 0.0), lambda b: np.where(np.cos(b) > 0.9, 2.0, 0.1))
    cov.add_look([(camera_pose(0.0, 0.0, 0.0, arm), INTR)], NONE, 2.0, (np.zeros(2), far))
    assert seen_at(cov, 1.85, 0.0) and not seen_at(cov, 2.3, 0.0)
