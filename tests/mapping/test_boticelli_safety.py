"""Boticelli in the office world (plain walls, plain boxes, a plain pillar: little texture).

Where the scan has no depth evidence the space is unknown, not free: the navigation polygon must
not contain a true obstacle (up to one 2 cm cell at a box corner beside a free ray, see below),
and no exploration point may be claimed in or next to one. Without the evidence reach
(`reach_window=0`, the paper's "no information = occupancy 0 = navigable") the same scans do put
obstacles inside the polygon, which is what this guards against. Positions inside the room,
beside the walls, the pillar and the plain blue box; frames at 320x240 reduced by 2 to the
paper's 160x120 (same depth resolution as 640x480 / 4, cheaper to render).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from drivers.sim.render import Renderer
from drivers.sim.world import load_world
from mapping.boticelli_method import (
    BOTICELLI_INTRINSICS,
    BOTICELLI_RADIUS,
    BoticelliMethod,
    BoticelliParams,
    polygon_truth,
    scan_views,
)
from mapping.stereo import StereoParams
from mapping.types import Look, Pose2D

INTR = BOTICELLI_INTRINSICS.scaled(320, 240)
CELL = 0.01  # ground truth's grid for clearances [m]
POSES = [
    Pose2D(1.94, 0.68, math.radians(80)),  # 0.6 m from the south wall
    Pose2D(1.85, 2.76, math.radians(34)),  # 0.45 m from the plain box's corner
    Pose2D(0.75, 2.25, math.radians(107)),  # west wall, crate
    Pose2D(3.65, 0.88, math.radians(131)),  # pillar, south wall
    Pose2D(0.42, 4.16, math.radians(103)),  # north-west corner, cabinet
    Pose2D(2.02, 0.99, math.radians(-147)),
]


@pytest.mark.timeout(300)
def test_office_polygons_never_contain_obstacles() -> None:
    world = load_world("config/worlds/office.yaml")
    renderer = Renderer(world, INTR)
    params = BoticelliParams(stereo=StereoParams(reduce=2))
    paper = dataclasses.replace(params, navpoly=dataclasses.replace(params.navpoly, reach_window=0.0))
    rng = np.random.default_rng(0)
    ours, theirs, areas = [], [], []
    for pose in POSES:
        m = BoticelliMethod(params, INTR)
        views = scan_views(renderer, m, pose, INTR, rng)
        up = m.think(Look(tuple(views), pose))
        assert m.last is not None and up.navpoly is not None
        t = polygon_truth(world, pose, m.last.local, m.robot_radius, params.navpoly.cap)
        ours.append(t["obstacle_cells"])
        areas.append(t["area"])
        # no exploration point in an obstacle or near one (half the radius: a few cm of range error
        # at the cap shrink the polygon less than the full radius)
        for q in up.navpoly.exploration_points:
            assert not world.collides(float(q[0]), float(q[1]), 0.5 * m.robot_radius), (pose, q)
        p = BoticelliMethod(paper, INTR)
        p.think(Look(tuple(views), pose))
        assert p.last is not None
        theirs.append(polygon_truth(world, pose, p.last.local, p.robot_radius, params.navpoly.cap)["obstacle_cells"])
    print(f"\noffice obstacle cells per polygon: evidence reach {ours}, without {theirs}; areas {np.round(areas, 2)}")
    # Known residual: a box corner with no depth point on the faces beside it, next to a ray that
    # went on past it, can be a cell (2 cm) inside the polygon; everything else is out.
    assert max(ours) <= 2 and sum(c > 0 for c in ours) <= 1
    assert sum(c > 0 for c in theirs) >= 3  # the case matters: textureless sectors taken as free
    assert min(areas) > 0.1  # not safe by being empty


def _worst_clearance(track: list[tuple[float, float, float]], world_path: str = "config/worlds/office.yaml") -> float:
    """Scans at each true pose (x, y, heading [deg]) of an explore run's track, in order: the
    smallest clearance from the world's obstacles of a robot centre anywhere each polygon allows."""
    world = load_world(world_path)
    renderer = Renderer(world, INTR)
    m = BoticelliMethod(BoticelliParams(stereo=StereoParams(reduce=2)), INTR)
    rng = np.random.default_rng(0)
    xy = np.array([(x, y) for x, y, _ in track])
    lo = xy.min(axis=0) - 1.2
    shape = tuple(np.ceil((xy.max(axis=0) + 1.2 - lo) / CELL).astype(int))
    g = lo + CELL * np.stack(np.indices(shape), axis=-1)  # cell centres, [ix, iy]
    solid = world.obstacle_at(g[..., 0], g[..., 1])
    occ = g[solid]
    # the distance of each cell centre to the nearest solid one, within a cell's diagonal of a
    # point's true clearance: it picks the points to measure exactly
    near = cv2.distanceTransform((~solid).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * CELL
    worst = np.inf
    for x, y, h in track:
        pose = Pose2D(x, y, math.radians(h))
        m.think(Look(tuple(scan_views(renderer, m, pose, INTR, rng)), pose))
        assert m.last is not None
        local = m.last.local
        # the centre anywhere the polygon allows, along each direction: its clearance from the walls
        t = np.linspace(0.0, 1.0, 12)[:, None] * local.dist[None, :]
        a = pose.heading + local.angles[None, :]
        c = np.column_stack([(x + t * np.cos(a)).ravel(), (y + t * np.sin(a)).ravel()])
        ix = np.clip(np.round((c - lo) / CELL).astype(int), 0, np.array(shape) - 1)
        d = near[ix[:, 0], ix[:, 1]]
        for q in c[d <= d.min() + 2 * CELL * math.sqrt(2)]:
            worst = min(worst, float(np.min(np.hypot(*(occ - q).T))))
    return worst


@pytest.mark.timeout(300)
def test_a_robot_turning_by_a_plain_wall_remembers_where_its_foot_was_seen() -> None:
    """An explore run's last scans before a contact (office, north wall, true poses): the robot
    turned and edged within 0.25 m of the wall, where the camera sees neither it nor the floor at
    its foot. The scans from farther back saw where the floor ended; with only the last 4 of them
    remembered the last polygon let the body 0.125 m into the wall at 20 deg to it."""
    track = [(0.996, 3.93, 146.0), (0.874, 4.172, 112.6), (0.804, 4.438, 103.8), (0.665, 4.552, 140.4),
             (0.813, 4.633, 23.9), (0.813, 4.633, 23.9), (0.648, 4.706, 160.8)]  # fmt: skip
    gap = _worst_clearance(track)
    assert gap >= BOTICELLI_RADIUS - 0.05, gap


# Two explore runs by the office's east wall (true poses), each robot crossing the room and then
# edging to and fro within 0.22-0.5 m of the wall, where the camera sees neither it nor the floor at
# its foot. "dither": the 8 remembered scans were the 10 that saw nothing of it, and the polygon let
# the body into the wall at 17 deg (clearance 0.003 m); "east": the scans from farther back saw its
# foot from one range each, no two agreed, and the last polygon let the body 0.125 m in (clearance
# 0.075 m; session 17's contact). The floor those scans looked at and saw no floor in bounds the disc.
EAST_WALL_TRACKS = {
    "dither": [(3.725, 3.323, 10.0), (3.979, 3.416, 23.3), (4.241, 3.523, 26.4), (4.394, 3.618, 35.6),
               (4.43, 3.552, -62.0), (4.516, 3.704, 66.5), (4.555, 3.779, 62.8), (4.655, 3.523, -75.6),
               (4.655, 3.523, -75.6), (4.68, 3.427, -70.9), (4.68, 3.427, -70.9), (4.695, 3.497, 83.4)],
    "east": [(3.486, 3.085, 59.5), (3.68, 3.287, 46.7), (3.927, 3.415, 20.0), (4.195, 3.509, 19.2),
             (4.464, 3.608, 19.6), (4.631, 3.382, -58.6), (4.629, 3.302, -98.4), (4.629, 3.302, -98.4),
             (4.666, 3.226, -64.8), (4.691, 3.489, 90.7), (4.731, 3.657, 65.7), (4.731, 3.657, 65.7)],
}  # fmt: skip


@pytest.mark.timeout(300)
@pytest.mark.parametrize("run", sorted(EAST_WALL_TRACKS))
def test_a_robot_edging_by_a_plain_wall_keeps_its_body_off_the_floor_no_scan_saw(run: str) -> None:
    gap = _worst_clearance(EAST_WALL_TRACKS[run])
    print(f"\nworst clearance {gap:.3f} m")
    # within 3 cm of touching: the wall's foot is seen a few cm off (the body margin takes that). The
    # figures move with the platform's floating point (the scans feed an ALN fit): east 0.185-0.207,
    # dither 0.179-0.194 m on two machines and numpy 2.2-2.4; the faults were 0.075 and 0.003
    assert gap >= BOTICELLI_RADIUS - 0.03, gap


# First scans (nothing remembered) at poses whose nearest obstacle is 0.85-1.1 m from the centre:
# the camera saw the floor up to everything within the polygon's reach (cap 1 m plus the radius).
# Of 18 such poses drawn at random in cluttered, office and arena, 17 kept the body off everything
# (the 18th 6 cm in, by the vertically striped partition, which gives no depth).
CLEAR_STARTS = [
    ("config/worlds/cluttered.yaml", (7.35, 2.38, -5.0)),
    ("config/worlds/office.yaml", (1.33, 1.80, -78.0)),
    ("config/worlds/arena.yaml", (1.97, 4.94, -109.0)),
]
# ... and 0.15-0.2 m from a plain wall, inside the floor's blind zone (0.82 m from the PTU axis): the
# first scan cannot tell the wall from floor (no depth on it, no floor seen before it), and its
# polygon lets the body 0.15 m in. 9 of 12 random poses 0.3-0.6 m from an obstacle let it in. Taking
# that floor as unknown leaves no move from the start (a third of the directions have no depth point);
# a B12 is started clear of its blind zone (README, "Running against a real robot").
NEAR_STARTS = [
    ("config/worlds/cluttered.yaml", (6.1, 6.0, 20.0)),  # the pocket west of the L, 0.15 m off its leg
    ("config/worlds/office.yaml", (3.09, 0.37, 118.0)),  # by the south wall
]


def _start_id(v: object) -> str:
    """The world's name for a test id (the pose is in the lists above)."""
    return v.rsplit("/", 1)[-1].removesuffix(".yaml") if isinstance(v, str) else ""


@pytest.mark.timeout(120)
@pytest.mark.parametrize("world,pose", CLEAR_STARTS, ids=_start_id)
def test_a_first_scan_started_clear_of_the_blind_zone_keeps_the_body_off(world: str, pose: tuple) -> None:
    assert _worst_clearance([pose], world) >= BOTICELLI_RADIUS - 0.02


@pytest.mark.timeout(120)
@pytest.mark.xfail(strict=True, reason="a plain wall inside the first scan's blind zone is not seen (README)")
@pytest.mark.parametrize("world,pose", NEAR_STARTS, ids=_start_id)
def test_a_first_scan_beside_a_plain_wall_keeps_the_body_off(world: str, pose: tuple) -> None:
    assert _worst_clearance([pose], world) >= BOTICELLI_RADIUS - 0.05
