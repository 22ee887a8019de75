"""The sonar grid places walls where they are from wide-beam echoes, and keeps passages open."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapping.sonar_grid import SonarGrid, SonarGridParams

# a Pioneer 2 ring: front discs at -90..90 deg (x, y, angle), robot frame
RING = [
    (0.069, 0.136, math.radians(90)),
    (0.114, 0.119, math.radians(50)),
    (0.148, 0.078, math.radians(30)),
    (0.166, 0.027, math.radians(10)),
    (0.166, -0.027, math.radians(-10)),
    (0.148, -0.078, math.radians(-30)),
    (0.114, -0.119, math.radians(-50)),
    (0.069, -0.136, math.radians(-90)),
]


def _ray(px: float, py: float, a: float, segs: list[tuple[float, float, float, float]], far: float) -> float:
    best = far
    dx, dy = math.cos(a), math.sin(a)
    for x1, y1, x2, y2 in segs:
        ex, ey = x2 - x1, y2 - y1
        den = dx * ey - dy * ex
        if abs(den) < 1e-12:
            continue
        t = ((x1 - px) * ey - (y1 - py) * ex) / den
        u = ((x1 - px) * dy - (y1 - py) * dx) / den
        if t > 0 and 0 <= u <= 1:
            best = min(best, t)
    return best


def _readings(x: float, y: float, h: float, segs: list[tuple[float, float, float, float]]) -> list[float | None]:
    """What the simulator's discs hear: the nearest echo over 5 rays across the 25 deg beam."""
    out: list[float | None] = []
    c, s = math.cos(h), math.sin(h)
    for sx, sy, sa in RING:
        wx, wy = x + c * sx - s * sy, y + s * sx + c * sy
        r = min(_ray(wx, wy, h + sa + d, segs, 5.0) for d in np.radians(np.linspace(-12.5, 12.5, 5)))
        out.append(None if r >= 5.0 else r)
    return out


def _drive(
    grid: SonarGrid, path: list[tuple[float, float, float]], segs: list[tuple[float, float, float, float]]
) -> None:
    for k, (x, y, h) in enumerate(path):
        grid.add_reading(x, y, h, _readings(x, y, h, segs), RING, 0.25)
        if k % 6 == 5:  # a cycle: a 0.3 m move
            grid.decay()


def _box(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float, float, float]]:
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


def test_a_plain_wall_beside_the_robot_is_placed_on_the_wall() -> None:
    wall = [(-1.0, 0.8, 4.0, 0.8)]  # 0.8 m to the left of a drive along y = 0
    g = SonarGrid()
    _drive(g, [(0.05 * k, 0.0, 0.0) for k in range(50)], wall)
    pts = g.occupied_points(1.25, 0.0, 3.0)
    assert len(pts) >= 20
    assert np.all(np.abs(pts[:, 1] - 0.8) <= 0.1)  # on the wall, none in the free floor before it
    assert np.ptp(pts[:, 0]) >= 1.5  # along the stretch the side disc swept


def test_a_box_corner_seen_obliquely_leaves_the_passage_beside_it_open() -> None:
    # a box to the front left, its corner at (1.5, 0.4); the robot drives past on y = 0
    box = _box(1.5, 0.4, 2.1, 1.0)
    g = SonarGrid()
    _drive(g, [(0.05 * k, 0.0, 0.0) for k in range(50)], box)
    pts = g.occupied_points(1.0, 0.0, 3.0)
    assert len(pts) > 0
    # every occupied cell is near the box, and the robot's lane (|y| < 0.25) is clear
    d_box = np.maximum(np.maximum(1.5 - pts[:, 0], pts[:, 0] - 2.1), np.maximum(0.4 - pts[:, 1], pts[:, 1] - 1.0))
    assert np.all(d_box <= 0.12)
    assert np.all(np.abs(pts[:, 1]) > 0.25)


@pytest.mark.parametrize("known", [False, True])
def test_the_known_goal_post_explains_its_echoes_and_leaves_the_way_to_it_open(known: bool) -> None:
    # the office's goal corner: a 0.2 m post 0.4 m from a wall; the robot drives toward the gap
    # between them, which keeps a cell of the gap at the post's range in a side disc's beam
    post = _box(4.4, 4.4, 4.6, 4.6)
    wall = [(5.0, 0.0, 5.0, 6.0)]
    g = SonarGrid()
    path = [(3.8 + 0.05 * k * math.cos(0.75), 3.38 + 0.05 * k * math.sin(0.75), 0.75) for k in range(9)]
    for x, y, h in path:
        g.add_reading(x, y, h, _readings(x, y, h, post + wall), RING, 0.25, [(4.5, 4.5, 0.1414)] if known else [])
    pts = g.occupied_points(4.0, 3.7, 2.0)
    gap = pts[(pts[:, 0] < 4.8) & (np.hypot(pts[:, 0] - 4.5, pts[:, 1] - 4.5) > 0.2)]
    if known:
        assert len(gap) == 0  # nothing between the post and the wall
        assert np.count_nonzero(pts[:, 0] >= 4.85) >= 5  # the wall is still there
    else:
        assert len(gap) > 0  # what the post's echoes do on their own


def test_an_arc_from_far_is_evidence_until_one_from_near_places_it_and_then_it_stays() -> None:
    wall = [(3.0, -2.0, 3.0, 2.0)]  # ahead of a drive along y = 0
    g = SonarGrid()
    _drive(g, [(0.05 * k, 0.0, 0.0) for k in range(20)], wall)  # ranges 2.0-2.8 m: arcs 0.9-1.2 m wide
    assert g.logodds.max() > SonarGridParams().occupied  # the evidence is there ...
    assert len(g.occupied_points(1.0, 0.0, 3.0)) == 0  # ... but not placed well enough for an obstacle
    hiding = g.occupied_points(1.0, 0.0, 3.0, trusted=False)  # ... though enough to hide what lies behind
    assert len(hiding) and np.all(np.abs(hiding[:, 0] - 3.0) <= 0.15)
    assert g.occupancy().prob.max() <= 0.6  # and the published map does not call it one either
    _drive(g, [(1.0 + 0.05 * k, 0.0, 0.0) for k in range(12)], wall)  # to 1.25 m from the wall
    ahead = g.occupied_points(1.5, 0.0, 3.0)
    assert len(ahead) and np.all(np.abs(ahead[:, 0] - 3.0) <= 0.1)
    occ = g.occupancy()
    assert occ.prob.shape == g.logodds.shape and occ.resolution == 0.05
    xs, ys = occ.cell_centres()
    wall = occ.prob > 0.65
    assert np.count_nonzero(wall) >= len(ahead) and np.all(np.abs(xs[wall] - 3.0) <= 0.1)
    assert occ.prob[(np.abs(ys) < 0.1) & (xs > 1.5) & (xs < 2.5)].max() < 0.5  # the floor before it is free
    # stepping back does not lose it (the planner's world does not depend on where the robot stands)
    _drive(g, [(1.55 - 0.05 * k, 0.0, 0.0) for k in range(8)], [])
    assert len(g.occupied_points(1.5, 0.0, 3.0)) == len(ahead)


def test_a_standing_robot_does_not_count_one_reading_many_times() -> None:
    g = SonarGrid()
    wall = [(-1.0, 0.8, 4.0, 0.8)]
    for _ in range(100):
        g.add_reading(0.0, 0.0, 0.0, _readings(0.0, 0.0, 0.0, wall), RING, 0.25)
    assert g.logodds.max() <= SonarGridParams().l_occ + 1e-6


def test_each_disc_counts_its_own_new_range_even_where_others_just_did() -> None:
    # a Pioneer SIP brings half the ring: the other half's ranges at the same pose are new evidence
    g = SonarGrid()
    wall = [(-1.0, 0.8, 4.0, 0.8), (-1.0, -0.8, 4.0, -0.8)]
    ranges = _readings(0.0, 0.0, 0.0, wall)
    first = [r if i < 4 else None for i, r in enumerate(ranges)]
    second = [r if i >= 4 else None for i, r in enumerate(ranges)]
    assert g.add_reading(0.0, 0.0, 0.0, first, RING, 0.25)
    assert g.add_reading(0.0, 0.0, 0.0, second, RING, 0.25)
    assert not g.add_reading(0.0, 0.0, 0.0, ranges, RING, 0.25)  # all of them again: nothing new
    rows = (np.arange(g.logodds.shape[0]) + 0.5) * g.p.resolution + g.origin[1]
    assert g.logodds[np.abs(rows - 0.8) < 0.05].max() > 0 and g.logodds[np.abs(rows + 0.8) < 0.05].max() > 0


def test_evidence_fades_so_drifted_walls_do_not_stay() -> None:
    g = SonarGrid()
    wall = [(-1.0, 0.8, 4.0, 0.8)]
    _drive(g, [(0.05 * k, 0.0, 0.0) for k in range(50)], wall)
    assert len(g.occupied_points(1.25, 0.0, 3.0))
    for _ in range(20):  # the cycles of the old short-term echo memory
        g.decay()
    assert len(g.occupied_points(1.25, 0.0, 3.0)) == 0


def test_the_window_follows_the_robot_and_keeps_what_it_knows() -> None:
    g = SonarGrid(SonarGridParams(size=12.0))
    wall = [(-1.0, 0.8, 40.0, 0.8)]
    _drive(g, [(0.05 * k, 0.0, 0.0) for k in range(50)], wall)
    before = g.occupied_points(1.25, 0.0, 1.0)
    g.add_reading(5.0, 0.0, 0.0, [None] * 8, RING, 0.25)  # near the window's edge: it moves
    assert g.origin[0] > -6.0
    after = g.occupied_points(1.25, 0.0, 1.0)
    assert len(after) == len(before) and np.allclose(np.sort(after, axis=0), np.sort(before, axis=0))


def test_the_robot_footprint_is_free() -> None:
    g = SonarGrid()
    g.logodds[:] = 2.5
    g.add_reading(0.0, 0.0, 0.0, [None] * 8, RING, 0.25)
    assert len(g.occupied_points(0.0, 0.0, 0.24)) == 0


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError):
        SonarGridParams(size=5.0, max_range=3.0)
    with pytest.raises(ValueError):
        SonarGridParams(l_occ=-1.0)
