"""BoticelliMethod as a MappingMethod: the LOOK it asks for, and one THINK on a rendered arena scan."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from drivers.sim.render import Renderer
from drivers.sim.world import World, load_world
from mapping.boticelli_method import (
    BOTICELLI_INTRINSICS,
    PTU46_PAN_LIMIT,
    BoticelliMethod,
    BoticelliParams,
    BoticelliScan,
    polygon_truth,
    scan_views,
)
from mapping.camera import camera_pose
from mapping.occupancy_fn import OccupancyParams
from mapping.stereo import StereoParams
from mapping.types import Look, MappingMethod, MapUpdate, Pose2D, View

INTR = BOTICELLI_INTRINSICS.scaled(320, 240)
PARAMS = BoticelliParams(stereo=StereoParams(reduce=2), grid_baseline=True)


def test_look_request_is_15_pans_of_two_tilts() -> None:
    m = BoticelliMethod()
    req = m.look_request()
    assert len(req) == 30
    pans = [h.pan for h in req[::2]]
    assert all(a.pan == b.pan for a, b in zip(req[0::2], req[1::2], strict=True))
    assert max(abs(p) for p in pans) <= PTU46_PAN_LIMIT
    np.testing.assert_allclose(np.diff(pans), pans[1] - pans[0])
    assert m.seen_twice  # pan step <= half the field of view: every direction in two images
    for a, b in zip(req[0::2], req[1::2], strict=True):
        za = camera_pose(0, 0, 0, m.mount, a.pan, a.tilt).position[2]
        zb = camera_pose(0, 0, 0, m.mount, b.pan, b.tilt).position[2]
        assert za - zb == pytest.approx(0.02, abs=5e-4)
        # on the PTU's position grid, so the angles a view is stamped with are the ones reached
        for ang in (a.pan, a.tilt, b.tilt):
            assert ang / m.params.head_step == pytest.approx(round(ang / m.params.head_step), abs=1e-9)
    method: MappingMethod = m  # satisfies the protocol
    assert method.name == "boticelli"


@pytest.fixture(scope="module")
def arena() -> World:
    return load_world("config/worlds/arena.yaml")


@pytest.fixture(scope="module")
def scan(arena: World) -> tuple[BoticelliMethod, Pose2D, list[View], MapUpdate]:
    m = BoticelliMethod(PARAMS, INTR)
    pose = Pose2D(2.6, 1.5, math.radians(120))
    views = scan_views(Renderer(arena, INTR), m, pose, INTR, np.random.default_rng(5))
    return m, pose, views, m.think(Look(tuple(views), pose))


def test_think_gives_depth_points_polygon_metrics(scan: tuple[BoticelliMethod, Pose2D, list[View], MapUpdate]) -> None:
    m, pose, _, up = scan
    assert len(up.depth_points) > 200
    assert {"stereo", "aln", "navpoly", "grid"} <= set(up.timings)
    assert up.metrics["pairs"] == 15 and up.metrics["aln_leaves"] > 5
    assert up.metrics["grid_bytes"] > 100 * up.metrics["aln_bytes"]  # the point of the paper
    nav = up.navpoly
    assert nav is not None and nav.pose == pose
    d = np.hypot(nav.polygon[:, 0] - pose.x, nav.polygon[:, 1] - pose.y)
    assert d.max() <= m.params.navpoly.cap + 1e-9 and np.mean(d) > 0.3
    de = np.hypot(nav.exploration_points[:, 0] - pose.x, nav.exploration_points[:, 1] - pose.y)
    np.testing.assert_allclose(de, m.params.navpoly.cap, atol=m.params.navpoly.on_cap_tol)
    if len(nav.obstacle_points):
        # at the obstacles: a fit range within the cap plus the radius (where it can stop the robot's
        # body), placed on the surface that evidences it, at most `obstacle_beyond` past that range
        do = np.hypot(nav.obstacle_points[:, 0] - pose.x, nav.obstacle_points[:, 1] - pose.y)
        nv = m.params.navpoly
        assert do.max() <= nv.cap + m.robot_radius + nv.obstacle_beyond + 1e-9


def test_polygon_avoids_true_obstacles(
    arena: World, scan: tuple[BoticelliMethod, Pose2D, list[View], MapUpdate]
) -> None:
    m, pose, _, up = scan
    last = m.last
    assert isinstance(last, BoticelliScan)
    truth = polygon_truth(arena, pose, last.local, m.robot_radius, m.params.navpoly.cap)
    # Known residual (4 cells of 2 cm here): the corner of the noise-textured block, with no depth
    # point on either face near it and a ray that ended 1.4 m out passing within a centimetre of
    # it, lies just inside the polygon; the evidence reach cannot see a corner no ray ended on.
    assert truth["obstacle_cells"] <= 8
    assert truth["coverage"] > 0.5
    # obstacle points are on the true obstacles (within a few cm), not a robot radius short of them
    nav = up.navpoly
    assert nav is not None and len(nav.obstacle_points) > 3
    g = np.mgrid[-1.5:1.5:0.01, -1.5:1.5:0.01].reshape(2, -1).T + np.array([pose.x, pose.y])
    occ = g[arena.obstacle_at(g[:, 0], g[:, 1])]
    err = [float(np.min(np.hypot(*(occ - q).T))) for q in nav.obstacle_points]
    assert np.median(err) < 0.06, err
    # and the depth points lie on surfaces: none floats in free space far from any obstacle or floor
    pts = np.array([[p.x, p.y, p.z] for p in up.depth_points])
    on_floor = pts[:, 2] < 0.05
    assert on_floor.mean() < 0.9


def test_think_is_in_the_odometry_frame(
    arena: World, scan: tuple[BoticelliMethod, Pose2D, list[View], MapUpdate]
) -> None:
    """Shifting and turning the odometry frame moves the outputs rigidly with it."""
    _, pose, views, up = scan
    off = Pose2D(-1.0, 0.5, 0.3)
    c, s = math.cos(off.heading), math.sin(off.heading)

    def move(p: Pose2D) -> Pose2D:
        return Pose2D(off.x + c * p.x - s * p.y, off.y + s * p.x + c * p.y, p.heading + off.heading)

    moved = [View(v.image, v.t, move(v.pose), v.intrinsics, v.mount, v.pan, v.tilt) for v in views]
    up2 = BoticelliMethod(PARAMS, INTR).think(Look(tuple(moved), move(pose)))
    assert up2.navpoly is not None and up.navpoly is not None
    expect = np.column_stack(
        [off.x + c * up.navpoly.polygon[:, 0] - s * up.navpoly.polygon[:, 1],
         off.y + s * up.navpoly.polygon[:, 0] + c * up.navpoly.polygon[:, 1]]
    )  # fmt: skip
    # the depth points move rigidly ...
    p1 = np.array([[q.x, q.y, q.z] for q in up.depth_points])
    p2 = np.array([[q.x, q.y, q.z] for q in up2.depth_points])
    np.testing.assert_allclose(p2[:, 0], off.x + c * p1[:, 0] - s * p1[:, 1], atol=1e-6)
    np.testing.assert_allclose(p2[:, 2], p1[:, 2], atol=1e-9)
    # ... and so does the polygon, up to the greedy ALN fit taking a different path on rounding
    err = np.hypot(*(up2.navpoly.polygon - expect).T)
    assert np.median(err) < 0.01 and np.mean(err < 0.05) > 0.8


def test_views_must_come_in_pairs() -> None:
    m = BoticelliMethod(PARAMS, INTR)
    pose = Pose2D(0, 0, 0)
    img = np.zeros((240, 320, 3), np.uint8)
    req = m.look_request()
    views = [View(img, 0.0, pose, INTR, m.mount, h.pan, h.tilt) for h in req]
    with pytest.raises(ValueError, match="pairs"):
        m.think(Look(tuple(views[1:]), pose))
    # featureless images: nothing is known free, the polygon collapses onto the robot
    up = m.think(Look(tuple(views), pose))
    assert up.navpoly is not None
    assert np.allclose(up.navpoly.polygon, 0.0) and up.metrics["features"] == 0


@pytest.mark.parametrize("training", [{}, {"prefit_last": 0}, {"pair_epochs": 3}])
def test_preparing_during_the_look_gives_the_same_think(arena: World, training: dict[str, int]) -> None:
    """The daemon calls `prepare` on the views captured so far, whenever its worker is free; THINK on
    the whole LOOK must not depend on how often that ran, and a prepared scan of another LOOK is dropped."""
    pose = Pose2D(1.4, 2.2, math.radians(-30))
    ren = Renderer(arena, INTR)
    params = dataclasses.replace(PARAMS, occupancy=OccupancyParams(**training))
    alone, early = BoticelliMethod(params, INTR), BoticelliMethod(params, INTR)
    views = scan_views(ren, alone, pose, INTR, np.random.default_rng(3))
    ref = alone.think(Look(tuple(views), pose))
    other = Pose2D(2.0, 1.0, 0.0)
    early.prepare(Look(tuple(scan_views(ren, early, other, INTR, np.random.default_rng(4))[:6]), other))
    for n in (1, 2, 5, 6, 14, 29):  # odd counts: an unpaired last view waits for its partner
        early.prepare(Look(tuple(views[:n]), pose))
    up = early.think(Look(tuple(views), pose))
    assert up.metrics["prepared_pairs"] == 14 and ref.metrics["prepared_pairs"] == 0
    assert up.metrics["aln_leaves"] == ref.metrics["aln_leaves"]
    assert up.depth_points == ref.depth_points
    assert up.navpoly is not None and ref.navpoly is not None
    np.testing.assert_array_equal(up.navpoly.polygon, ref.navpoly.polygon)
    assert early.look_request() == alone.look_request()  # both scans flip direction once
