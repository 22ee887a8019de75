"""Navigation polygon: robot-disc sweep, intersection over heights, cap, obstacle/exploration points."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.navpoly import (
    LocalPolygon,
    NavPolyParams,
    agreed_ends,
    doubted_floor,
    evidence_ends,
    horizontal,
    inside_polygon,
    kept_ends,
    local_polygon,
    nav_polygon,
    points_in_star,
    ray_reach,
    sample_points,
    seen_free,
    swept_limit,
    to_odometry,
)
from mapping.types import NavPolygon, Pose2D

ANG = np.linspace(-math.pi, math.pi, 360, endpoint=False)


def test_horizontal_distance_from_range_and_height() -> None:
    np.testing.assert_allclose(horizontal(np.array([1.0, 0.5, 0.3]), -0.6), [0.8, 0.0, 0.0])


def test_swept_disc_stops_before_a_point() -> None:
    pt = np.array([[1.0, 0.0]])
    d = swept_limit(np.array([0.0, math.pi / 2, math.pi, math.atan2(0.1, 1.0)]), pt, 0.2, 5.0)
    assert d[0] == pytest.approx(0.8)  # head-on: centre stops a radius short
    assert d[1] == 5.0 and d[2] == 5.0  # sideways and away: never touches
    # grazing: the point is 0.1 m off the path of a 0.2 m disc
    assert 0.8 < d[3] < 1.0
    # a point inside the disc blocks every direction with a component towards it, not away
    d = swept_limit(np.array([0.0, math.pi]), np.array([[0.1, 0.0]]), 0.2, 5.0)
    assert d[0] == 0.0 and d[1] == 5.0


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(-2, 2), st.floats(-2, 2)), min_size=1, max_size=20), st.floats(0.05, 0.4))
def test_swept_disc_never_overlaps_a_point(pts: list[tuple[float, float]], radius: float) -> None:
    b = np.array(pts)
    b = b[np.hypot(b[:, 0], b[:, 1]) > radius + 1e-6]
    if len(b) == 0:
        return
    d = swept_limit(ANG, b, radius, 3.0)
    for t in (0.25, 0.5, 1.0):
        centres = np.column_stack([np.cos(ANG), np.sin(ANG)]) * (t * d)[:, None]
        gap = np.linalg.norm(centres[:, None, :] - b[None], axis=2).min(axis=1)
        assert np.all(gap >= radius - 1e-9)


def test_polygon_of_a_round_room_is_the_cap() -> None:
    p = NavPolyParams()
    loc = local_polygon(ANG, np.full((3, 360), 3.0), (0.0, 0.0), 0.2, p)
    np.testing.assert_allclose(loc.dist, p.cap)
    obst, expl = sample_points(loc, p)
    assert len(obst) == 0
    assert len(expl) == math.ceil(2 * math.pi * p.cap / p.point_spacing)
    np.testing.assert_allclose(np.hypot(expl[:, 0], expl[:, 1]), p.cap)


def test_intersection_over_heights_shrink_and_points() -> None:
    p = NavPolyParams()
    free = np.full((3, 360), 3.0)
    wall = np.abs(ANG) < math.radians(30)
    free[1, wall] = 0.7 / np.cos(ANG[wall])  # a wall at x = 0.7 seen at one height only
    loc = local_polygon(ANG, free, (0.0, 0.0), 0.2, p)
    # straight ahead the robot centre stops 0.2 m before the wall; beside the wall sector, the cap
    assert loc.dist[180] == pytest.approx(0.5, abs=1e-6)
    assert loc.dist[180 + 90] == pytest.approx(p.cap)
    obst, expl = sample_points(loc, p)
    assert len(obst) > 0 and len(expl) > 0
    # obstacle points are on the wall itself, not on the polygon a radius short of it
    np.testing.assert_allclose(obst[:, 0], 0.7, atol=0.01)
    # nothing of the polygon is within the robot radius of the wall
    g = np.mgrid[-1.2:1.2:0.01, -1.2:1.2:0.01].reshape(2, -1).T
    inside = points_in_star(loc, g)
    assert not np.any(inside & (g[:, 0] > 0.7 - 0.2 + 0.01) & (np.abs(g[:, 1]) < 0.3))


def test_obstacle_points_sit_on_the_surface_that_evidences_them() -> None:
    """A textured post 1.3 m ahead: the fit's 0.2 level crosses 0.3 m before it and, with its bounded
    pan slope, over +-25 deg around it. Obstacle points go on the post, and only beside it; the
    smeared sector in front of bare floor gets none (it used to ring the post, closing the way)."""
    p = NavPolyParams()
    free = np.full((2, 360), 3.0)
    smear = np.abs(ANG) < math.radians(25)
    free[:, smear] = 1.0
    post = np.array([[1.3 * math.cos(t), 1.3 * math.sin(t)] for t in np.radians(np.linspace(-3, 3, 7))])
    without = sample_points(local_polygon(ANG, free, (0.0, 0.0), 0.2, p), p)[0]
    assert np.ptp(np.degrees(np.arctan2(without[:, 1], without[:, 0]))) > 40  # the ring
    obst, _ = sample_points(local_polygon(ANG, free, (0.0, 0.0), 0.2, p, surface=post), p)
    assert len(obst) >= 1
    np.testing.assert_allclose(np.hypot(obst[:, 0], obst[:, 1]), 1.3, atol=1e-9)
    # beside the post: within the evidence window plus its 3 deg half-width
    assert np.all(np.abs(np.arctan2(obst[:, 1], obst[:, 0])) <= p.reach_window + math.radians(3) + 1e-9)
    # a surface far beyond the fit's range (another object behind) places nothing
    behind = post * 2.0
    assert len(sample_points(local_polygon(ANG, free, (0.0, 0.0), 0.2, p, surface=behind), p)[0]) == 0


def test_robot_disc_is_free_even_when_the_fit_says_otherwise() -> None:
    p = NavPolyParams()
    free = np.full((1, 360), 2.0)
    free[0, 100] = 0.0  # a spurious zero range in one direction
    loc = local_polygon(ANG, free, (0.0, 0.0), 0.2, p)
    assert loc.free.min() == pytest.approx(0.2)
    assert loc.dist[100] == 0.0  # ... still blocks moving towards it
    assert loc.dist[(100 + 180) % 360] == pytest.approx(p.cap)  # ... but not away from it


def test_points_in_star_matches_a_circle() -> None:
    loc = LocalPolygon(ANG, np.full(360, 0.8), np.full(360, 0.8))
    g = np.random.default_rng(0).uniform(-1, 1, (2000, 2))
    r = np.hypot(g[:, 0], g[:, 1])
    inside = points_in_star(loc, g)
    assert np.all(inside[r < 0.79]) and not np.any(inside[r > 0.81])


def test_navpolygon_is_in_the_odometry_frame() -> None:
    p = NavPolyParams()
    loc = local_polygon(ANG, np.full((1, 360), 3.0), (0.0, 0.0), 0.2, p)
    pose = Pose2D(2.0, -1.0, math.pi / 2)
    nav = nav_polygon(pose, loc, p)
    assert nav.pose == pose
    np.testing.assert_allclose(np.hypot(nav.polygon[:, 0] - 2.0, nav.polygon[:, 1] + 1.0), p.cap)
    np.testing.assert_allclose(to_odometry(pose, np.array([[1.0, 0.0]])), [[2.0, 0.0]], atol=1e-12)
    assert nav.obstacle_points.shape == (0, 2) and nav.exploration_points.shape[1] == 2


def test_wall_feet_are_obstacle_points_close_enough_to_keep_the_body_off_the_wall() -> None:
    """A plain wall's foot (robot frame, every 1 cm along y = 0.5) becomes obstacle points in the
    odometry frame, so thinned that a disc kept one radius from each cannot reach the wall line by
    more than 15 mm between them."""
    p = NavPolyParams()
    loc = local_polygon(ANG, np.full((1, 360), 3.0), (0.0, 0.0), 0.2, p)
    wall = np.column_stack([np.arange(-0.8, 0.8, 0.01), np.full(160, 0.5)])
    pose = Pose2D(2.0, -1.0, math.pi / 2)
    plain = nav_polygon(pose, loc, p)
    added = nav_polygon(pose, loc, p, walls=wall).obstacle_points[len(plain.obstacle_points) :]
    np.testing.assert_allclose(added[:, 0], 2.0 - 0.5)  # y = 0.5 ahead of a robot facing +y: x = 1.5
    gap = float(np.max(np.diff(np.sort(added[:, 1]))))
    assert 10 <= len(added) <= 30 and math.sqrt(0.2**2 - (gap / 2) ** 2) >= 0.2 - 0.015, gap
    off = nav_polygon(pose, loc, dataclasses.replace(p, wall_spacing=0.0), walls=wall)
    assert len(off.obstacle_points) == len(plain.obstacle_points)


def test_unknown_sector_is_not_free_and_does_not_close_the_polygon() -> None:
    """The fit says free everywhere, but no ray went into a 40 degree sector: unknown there."""
    p = NavPolyParams()
    reach = np.full(360, 3.0)
    sector = np.abs(ANG - math.pi / 2) < math.radians(20)
    reach[sector] = 0.0
    loc = local_polygon(ANG, np.full((2, 360), 3.0), (0.0, 0.0), 0.2, p, reach)
    assert np.all(loc.dist[sector] == 0.0)  # pulled in onto the robot
    obst, expl = sample_points(loc, p)
    a_expl = np.arctan2(expl[:, 1], expl[:, 0])
    assert not np.any(np.abs(a_expl - math.pi / 2) < math.radians(20))  # nothing claimed free there
    assert len(obst) == 0  # unknown is not an obstacle
    # ... and only that sector: beside it and opposite, the cap
    for deg in (0, 180, -90, 60):
        assert loc.dist[(deg + 180) % 360] == pytest.approx(p.cap)


def test_reach_to_a_surface_bounds_the_disc_like_an_obstacle() -> None:
    """Rays ended 0.8 m out ahead (e.g. at the foot of a plain wall the fit knows nothing about):
    the body keeps its radius and the margin from there (where the floor ends is a few cm off)."""
    p = NavPolyParams()
    reach = np.full(360, 3.0)
    ahead = np.abs(ANG) < math.radians(30)
    reach[ahead] = 0.8
    loc = local_polygon(ANG, np.full((2, 360), 3.0), (0.0, 0.0), 0.2, p, reach)
    stop = 0.8 - 0.2 - p.body_margin
    assert p.body_margin > 0 and loc.dist[180] == pytest.approx(stop)
    bare = local_polygon(ANG, np.full((2, 360), 3.0), (0.0, 0.0), 0.2, replace(p, body_margin=0.0), reach)
    assert bare.dist[180] == pytest.approx(0.6)
    g = np.mgrid[-1.2:1.2:0.01, -1.2:1.2:0.01].reshape(2, -1).T
    inside = points_in_star(loc, g)
    a, r = np.arctan2(g[:, 1], g[:, 0]), np.hypot(g[:, 0], g[:, 1])
    assert not np.any(inside & (np.abs(a) < math.radians(30)) & (r > stop + 0.01))
    # beside the sector the disc keeps the margin too, moving past the ends at a slant
    ends = 0.8 * np.column_stack([np.cos(ANG[ahead]), np.sin(ANG[ahead])])
    centres = inside & (r > 0.05)
    gap = np.linalg.norm(g[centres][:, None, :] - ends[None], axis=2).min(axis=1)
    assert gap.min() >= 0.2 + p.body_margin - 0.02
    obst, expl = sample_points(loc, p)
    assert len(obst) == 0 and len(expl) > 0
    assert not np.any(np.abs(np.arctan2(expl[:, 1], expl[:, 0])) < math.radians(30))


def test_blind_zone_extrapolation_does_not_close_the_polygon() -> None:
    """A low height's fit says 0.1 m all round, but the camera sees that height only from 0.5 m."""
    p = NavPolyParams()
    free = np.full((2, 360), 3.0)
    free[0] = 0.1
    closed = local_polygon(ANG, free, (0.0, 0.0), 0.2, p)
    assert closed.dist.max() == 0.0
    loc = local_polygon(ANG, free, (0.0, 0.0), 0.2, p, blind=np.array([0.5, 0.0]))
    np.testing.assert_allclose(loc.dist, 0.3)  # the blind distance is kept, less the radius
    free[1, 170:190] = 0.6  # what the upper height sees still counts
    loc = local_polygon(ANG, free, (0.0, 0.0), 0.2, p, blind=np.array([0.5, 0.0]))
    assert loc.dist[180] == pytest.approx(0.3)


def test_ray_reach_window_and_lateral_limit() -> None:
    a = np.radians(np.array([0.0, 3.0, 4.5, 6.0, -4.5]))
    reach = ray_reach(a, np.array([0.0]), np.array([2.0]), math.radians(5.0), 0.15)
    assert reach[0] == 2.0 and reach[1] == 2.0  # within 0.15 m of the ray all the way
    assert reach[2] == pytest.approx(0.15 / math.sin(math.radians(4.5)))
    assert reach[3] == 0.0  # outside the window
    assert reach[4] == pytest.approx(reach[2])


def wall_floor_points(y: float, x0: float, x1: float, step: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Where a plain wall along y (robot frame) meets a textured floor: the only depth it gives."""
    x = np.arange(x0, x1, step)
    return np.arctan2(np.full_like(x, y), x), np.hypot(x, y)


def wall_limit(angles: np.ndarray, y: float, radius: float, cap: float) -> np.ndarray:
    """The true swept limit of the disc against the wall line y (all x)."""
    xs = np.arange(-3.0, 3.0, 0.005)
    return swept_limit(angles, np.column_stack([xs, np.full_like(xs, y)]), radius, cap)


def test_ray_reach_between_floor_points_stops_at_a_slanted_plain_wall() -> None:
    # the wall 0.4 m to the right; its base is seen from 0.3 to 2 m ahead (-53 to -11 deg)
    pans, dist = wall_floor_points(-0.4, 0.3, 2.0)
    a = np.radians(np.arange(-50.0, -13.0, 1.0))
    reach = ray_reach(a, pans, dist, math.radians(5.0), 0.15)
    along = 0.4 / np.sin(-a)  # the wall's base along each direction
    # every direction ends at the wall (the farthest ray within 5 deg, taken alone, went up to
    # 0.17 m past it: at -30 deg the ray at -25 deg ends 0.95 m out, the wall is 0.8 m along -30)
    assert np.all(reach <= along + 0.01) and np.all(reach >= along - 0.03)


def test_remembered_evidence_ends_keep_the_disc_off_a_plain_wall_beside_it() -> None:
    """Beside a plain wall the scan sees neither wall nor floor (blind zone): no evidence there, so
    the sector bounds only its own directions and a move at a slant swept the body into the wall.
    An earlier scan 0.6 m back saw where the floor met it; its ends bound the sweep."""
    r, y = 0.2, -0.4
    free = np.full((1, 360), 3.0)
    # this scan: floor points far ahead and behind only (|bearing| < 40 deg or > 140 deg at the wall)
    pans, dist = wall_floor_points(y, 0.48, 2.5)
    back_p, back_d = wall_floor_points(y, -2.5, -0.48)
    left = np.radians(np.arange(-180.0, 180.0, 0.5))
    left = left[(left > 0.05)]
    p_all = np.concatenate([pans, back_p, left])
    d_all = np.concatenate([dist, back_d, np.full(len(left), 2.5)])
    reach = ray_reach(ANG, p_all, d_all, math.radians(5.0), 0.15)
    assert reach[(-math.radians(45) > ANG) & (-math.radians(135) < ANG)].max() == 0.0  # the blind sector
    p = NavPolyParams(cap=1.0)
    truth = wall_limit(ANG, y, r, 1.0)
    alone = local_polygon(ANG, free, (0.0, 0.0), r, p, reach)
    slant = (-math.radians(40) < ANG) & (-math.radians(20) > ANG)
    assert np.any(alone.dist[slant] > truth[slant] + 0.05)  # the hazard: the side sweeps into the wall
    # the scan from 0.6 m back (robot frame of now: its PTU at x = -0.6) saw the wall base ahead of it
    pe, de = wall_floor_points(y, -0.6 + 0.48, 2.0)
    ends_then = np.column_stack([de * np.cos(pe), de * np.sin(pe)])  # its robot frame
    earlier = ray_reach(ANG, pe, de, math.radians(5.0), 0.15)
    ends = evidence_ends(ANG, earlier, (0.0, 0.0), r, p) + np.array([-0.6, 0.0])
    assert len(ends) and len(ends_then)
    kept = kept_ends(ends, ANG, reach, (0.0, 0.0), r, p)
    assert np.all(np.abs(kept[:, 1] - y) < 0.02)  # those on the wall, not those this scan sees past
    both = local_polygon(ANG, free, (0.0, 0.0), r, p, reach, remembered=kept)
    assert np.all(both.dist <= truth + 0.02)
    assert both.dist[np.argmin(np.abs(ANG))] >= 0.9  # along the wall it still goes


def test_kept_ends_drops_what_this_scan_sees_past_and_what_the_body_covers() -> None:
    p = NavPolyParams()
    reach = np.zeros(360)
    reach[170:190] = 2.0  # this scan sees 2 m out ahead (around 0 deg)
    ends = np.array([[1.0, 0.0], [1.98, 0.0], [0.0, 1.0], [0.1, 0.05]])
    kept = kept_ends(ends, ANG, reach, (0.0, 0.0), 0.2, p)
    # seen past (1 m < 2 m); within the margin of this scan's own end (kept); no evidence there (kept);
    # inside the body (dropped)
    assert kept.tolist() == [[1.98, 0.0], [0.0, 1.0]]


def test_a_newer_polygon_clears_the_obstacle_points_it_saw_as_free() -> None:
    # a square 1 m polygon around the origin (already shrunk by the 0.2 m radius)
    sq = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    nav = NavPolygon(Pose2D(0.0, 0.0, 0.0), sq, np.zeros((0, 2)), np.zeros((0, 2)))
    pts = np.array([[0.5, 0.2], [1.1, 0.0], [1.17, 0.5], [0.0, -1.25], [2.0, 2.0], [1.1, 1.1]])
    free = seen_free(pts, nav, radius=0.2, margin=0.05)
    # inside; 0.1 beyond the edge (within radius - margin); 0.17 beyond (not); 0.25 (an obstacle
    # at the shrink distance, what the scan itself reports); far; corner diagonal 0.14
    assert free.tolist() == [True, True, False, False, False, True]
    assert inside_polygon(pts, sq).tolist() == [True, False, False, False, False, False]


def test_the_blind_zone_clears_nothing() -> None:
    # the robot stands next to a post an earlier scan saw; this scan's polygon is only assumed free there
    sq = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    nav = NavPolygon(Pose2D(0.0, 0.0, 0.0), sq, np.zeros((0, 2)), np.zeros((0, 2)), unseen_within=0.5)
    pts = np.array([[0.3, 0.0], [0.0, -0.45], [0.7, 0.0]])
    assert seen_free(pts, nav, radius=0.2).tolist() == [False, False, True]


def test_only_evidence_ends_another_scan_agrees_on_are_remembered() -> None:
    wall = np.column_stack([np.linspace(0.0, 1.0, 21), np.full(21, -0.4)])
    lone = np.array([[0.5, 0.5]])  # a sparse patch of floor ended one scan's evidence here
    far = np.array([[3.0, 0.0]])
    older = np.vstack([wall[::2], lone, far])
    newer = wall[1::2] + np.array([0.005, 0.0])
    kept = agreed_ends([older, newer], np.zeros((0, 2)), near=1.5, agree=0.06)
    assert len(kept) == 21 and not np.any(np.all(kept == lone[0], axis=1))  # every wall end, not the lone one
    # this scan's own ends support earlier ones, but are not returned (they bound the disc already)
    kept = agreed_ends([older], wall[1::2], near=1.5, agree=0.06)
    assert len(kept) == 11 and np.all(kept[:, 1] == -0.4)


def test_a_walls_foot_is_where_views_from_different_ranges_agree_not_where_a_still_robots_do() -> None:
    """Four scans approaching a plain wall (y = 0.5) see their evidence end at its foot from 1.3 to
    0.5 m: the foot. Four scans from one place see their texture give out on a 1 m ring: no wall,
    though every ring end agrees with three others."""
    x = np.linspace(-0.6, 0.6, 25)
    wall = np.column_stack([x, np.full(25, 0.5)])
    origins = np.array([[0.0, -0.8], [0.0, -0.4], [0.0, 0.0], [0.0, 0.1]])  # the last: this scan
    noise = np.random.default_rng(0).normal(0.0, 0.01, (4, 25, 2))
    groups = [wall + noise[k] for k in range(3)]
    feet = agreed_ends(groups, wall + noise[3], 1.5, 0.06, origins, range_gap=0.3, views=3)
    assert len(feet) >= 60 and np.all(np.abs(feet[:, 1] - 0.5) < 0.05)
    # seen from the three nearest places only (0.4-0.9 m), four views are too many to ask
    assert not len(agreed_ends(groups[1:], wall, 1.5, 0.06, origins[1:], range_gap=0.3, views=4))
    a = np.linspace(-math.pi, math.pi, 90, endpoint=False)
    ring = np.column_stack([np.cos(a), np.sin(a)])
    still = [ring + noise[k, :1] for k in range(3)]
    here = np.zeros((4, 2))
    assert len(agreed_ends(still, ring, 1.5, 0.06)) == 270  # they agree ...
    assert not len(agreed_ends(still, ring, 1.5, 0.06, here, range_gap=0.3, views=3))  # ... from one range


def test_doubted_floor_is_what_a_scan_saw_past_its_evidence_and_none_saw_in_front_of() -> None:
    """A scan 1 m south of a plain wall (y = 1.0) saw the floor to its foot; past the foot it saw
    nothing. A scan farther east saw floor to 1.6 m where the first one's evidence ended early (the
    floor's texture gave out). Directions with no evidence at all (reach 0) tell nothing."""
    a = ANG
    s1 = np.where(np.sin(a) > 0.2, np.minimum(1.0 / np.maximum(np.sin(a), 1e-9), 2.5), 2.0)
    s1[(a > math.radians(-100)) & (a < math.radians(-80))] = 0.0  # no evidence southwards
    s1[(a > math.radians(-10)) & (a < math.radians(10))] = 0.7  # the texture gave out eastwards
    s2 = np.full(len(a), 1.6)
    scans = [(np.zeros(2), 0.0, s1), (np.array([1.5, 0.0]), math.pi, s2)]  # the second faces west
    cells = np.array([
        [0.0, 0.9], [0.0, 1.02], [0.3, 1.1],  # in front of the wall's foot, within 5 cm, past it
        [0.0, -1.5],  # south: no evidence
        [0.5, 0.0], [0.95, 0.0],  # east: in front of the early end, past it (the second scan saw it)
        [0.0, 2.3],  # past the foot but farther than `far`
    ])  # fmt: skip
    got = doubted_floor(cells, scans, a, far=2.0, clearance=0.05)
    assert got.tolist() == [False, True, True, False, False, False, False]
    # without the second scan, the floor past the early end is doubted
    assert doubted_floor(cells, scans[:1], a, far=2.0, clearance=0.05).tolist()[5] is True
