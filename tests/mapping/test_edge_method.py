"""EdgeMethod end to end on a small ray-cast world (no simulator): contract, accuracy, drift."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapping.camera import CameraMount, CameraPose, Intrinsics, camera_pose, pixel_rays
from mapping.edge_method import EdgeMethod, EdgeParams, odometry_along, straight_route
from mapping.positioning import PositioningParams
from mapping.types import Look, MapUpdate, OccupancyGrid, Pose2D, View

INTR = Intrinsics.from_fov(640, 480, math.radians(60))
MOUNT = CameraMount(x=0.1, z=0.6, pan0=math.radians(35))  # looks forward-left while driving along x

# room walls (seen from inside) and boxes: footprint (counter-clockwise), RGB colour
ROOM = [(0.0, 0.0), (6.0, 0.0), (6.0, 5.0), (0.0, 5.0)]
BOXES = [
    ([(1.9, 2.1), (2.3, 2.1), (2.3, 2.5), (1.9, 2.5)], (150, 40, 40)),
    ([(2.6, 3.0), (3.1, 3.0), (3.1, 3.6), (2.6, 3.6)], (40, 60, 150)),
    ([(3.8, 1.9), (4.2, 1.9), (4.2, 2.3), (3.8, 2.3)], (60, 140, 60)),
    ([(4.4, 3.4), (4.9, 3.4), (4.9, 3.8), (4.4, 3.8)], (200, 170, 60)),
]


def _faces() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    segs, cols = [], []
    light = np.array([math.cos(0.4), math.sin(0.4)])
    for poly, col, inside in [(ROOM, (205, 200, 190), True)] + [(p, c, False) for p, c in BOXES]:
        for i in range(len(poly)):
            a, b = np.array(poly[i]), np.array(poly[(i + 1) % len(poly)])
            t = (b - a) / np.linalg.norm(b - a)
            nrm = np.array([t[1], -t[0]]) * (-1 if inside else 1)
            segs.append((a, b))
            cols.append(np.array(col) * (0.78 + 0.18 * float(nrm @ light)))
    corners = np.array([v for p, _ in BOXES for v in p] + ROOM, float)
    return np.array(segs), np.array(cols), corners


SEGS, COLS, CORNERS = _faces()


FLOOR = np.array([128.0, 118.0, 100.0])


def render(pose: CameraPose, rng: np.random.Generator, noise: float = 2.0) -> np.ndarray:
    """Column ray caster for a level camera, 4 sub-samples per column: walls and boxes of
    unbounded height on a plain floor."""
    us = (np.arange(INTR.width * 4) + 0.5) / 4 - 0.5
    d = pixel_rays(np.column_stack([us, np.full(len(us), INTR.cy)]), pose, INTR)[:, :2]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = pose.position[:2]
    a, e = SEGS[:, 0], SEGS[:, 1] - SEGS[:, 0]
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    den = np.where(np.abs(den) > 1e-12, den, 1e-12)
    w = a[None] - o
    t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
    s = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / den
    t = np.where((t > 1e-6) & (s >= 0) & (s <= 1), t, np.inf)
    k = np.argmin(t, axis=1)
    hit = t[np.arange(len(k)), k]  # horizontal range to the wall or box in each sub-column
    # floor below the horizon where its horizontal range is shorter than the hit's
    v = np.arange(INTR.height)[:, None] + 0.5 - 0.5
    slant = np.sqrt(1.0 + ((us - INTR.cx) / INTR.fx) ** 2)[None, :]
    below = v > INTR.cy
    floor_r = np.where(below, pose.position[2] * INTR.fy / np.where(below, v - INTR.cy, 1.0) * slant, np.inf)
    img = np.where((floor_r < hit[None, :])[..., None], FLOOR, COLS[k][None, :, :])  # (H, 4W, 3)
    img = img.reshape(INTR.height, INTR.width, 4, 3).mean(axis=2)[..., ::-1]
    img = img + rng.normal(0.0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


ROUTE = straight_route(0.6, 0.8, 0.0, steps=20, step=0.1)


def _run(
    params: EdgeParams, odo: list[Pose2D], seed: int = 0, route: list[Pose2D] = ROUTE
) -> tuple[EdgeMethod, MapUpdate]:
    m = EdgeMethod(params, None, MOUNT)
    rng = np.random.default_rng(seed)
    upd = MapUpdate()
    for i, (tp, op) in enumerate(zip(route, odo, strict=True)):
        img = render(camera_pose(tp.x, tp.y, tp.heading, MOUNT), rng)
        upd = m.think(Look(views=(View(img, 0.1 * i, op, INTR, MOUNT),), pose=op))
    return m, upd


def _world(f_xy: np.ndarray) -> np.ndarray:
    """Odometry frame (origin at the start pose, heading 0 = world heading 0) to world."""
    return f_xy + np.array([ROUTE[0].x, ROUTE[0].y])


def _errors(upd: MapUpdate) -> tuple[np.ndarray, np.ndarray]:
    f = _world(np.array([[q.x, q.y] for q in upd.features]).reshape(-1, 2))
    d = np.linalg.norm(f[:, None, :] - CORNERS[None, :, :], axis=2)
    return d.min(axis=1), d.min(axis=0)


@pytest.fixture(scope="module")
def clean() -> tuple[EdgeMethod, MapUpdate]:
    return _run(EdgeParams(), odometry_along(ROUTE, 0.0, 0.0, 0))


def test_contract_of_a_think(clean: tuple[EdgeMethod, MapUpdate]) -> None:
    m, upd = clean
    assert m.look_request() == []
    assert isinstance(upd.grid, OccupancyGrid)
    assert upd.grid.prob.dtype == np.float32 and upd.grid.resolution == 0.01
    assert float(upd.grid.prob.min()) >= 0.5 and float(upd.grid.prob.max()) <= 1.0
    assert float(upd.grid.prob.max()) > 0.9  # evidence piles up somewhere
    assert {"edges", "pose", "votes", "peaks", "features", "drift", "topology", "grid"} <= set(upd.timings)
    assert upd.metrics["frames"] == 20 and upd.metrics["features"] == len(upd.features)
    for f in upd.features:
        c = np.array(f.cov)
        assert np.all(np.linalg.eigvalsh(c) > 0) and 0 < f.confidence <= 1 and f.seen >= 3
        assert len(f.colour) == 3


def test_box_corners_become_accurate_features(clean: tuple[EdgeMethod, MapUpdate]) -> None:
    m, upd = clean
    per_feature, per_corner = _errors(upd)
    # the corners with contrast that sweep past the camera (box fronts, silhouettes): 8 confirmed,
    # one of them seen in the last 6 frames only and so far one peak (reported after its second)
    conf = _world(np.array([t.mean for t in m.confirmed_tracks()]))
    assert (np.linalg.norm(conf[:, None, :] - CORNERS[None, :, :], axis=2).min(axis=0) <= 0.03).sum() >= 8
    assert (per_corner <= 0.03).sum() >= 7
    # 15.0 mm since the peak search smooths by 0.5 cells (features.smooth_sigma; 1 cell gave < 15)
    assert np.median(per_feature) < 0.016
    assert (per_feature > 0.05).sum() <= 1


def test_frames_after_sideways_steps_are_placed_where_they_were_taken() -> None:
    # The same drive along x, but facing 55 deg left of it at every frame (the camera looks at the
    # boxes across the line of travel): between frames the robot turned, drove, turned back, which
    # is no single arc. Placed as an arc, every step went along the heading and no corner held.
    route = [Pose2D(p.x, p.y, math.radians(55)) for p in ROUTE]
    m, upd = _run(EdgeParams(positioning=PositioningParams(enabled=False)), odometry_along(route, 0.0, 0.0, 0),
                  route=route)  # fmt: skip
    c, s = math.cos(route[0].heading), math.sin(route[0].heading)

    def world(xy: np.ndarray) -> np.ndarray:  # odometry frame (start pose = origin) to world
        return xy @ np.array([[c, s], [-s, c]]) + np.array([route[0].x, route[0].y])

    end = world(m.pose[None, :2])[0]
    assert math.hypot(end[0] - route[-1].x, end[1] - route[-1].y) < 1e-6
    f = world(np.array([[q.x, q.y] for q in upd.features]).reshape(-1, 2))
    d = np.linalg.norm(f[:, None, :] - CORNERS[None, :, :], axis=2)
    per_feature, per_corner = d.min(axis=1), d.min(axis=0)
    # the four box corners that face the camera across the line of travel (as an arc: one feature, 0.66 m off)
    assert (per_corner <= 0.03).sum() >= 4 and per_feature.max() < 0.03, (per_corner, per_feature)


def test_grid_peaks_at_the_features(clean: tuple[EdgeMethod, MapUpdate]) -> None:
    _, upd = clean
    g = upd.grid
    assert g is not None
    for f in upd.features[:5]:
        c = int((f.x - g.origin[0]) / g.resolution)
        r = int((f.y - g.origin[1]) / g.resolution)
        assert g.prob[r - 2 : r + 3, c - 2 : c + 3].max() > 0.7


def test_covariance_shrinks_as_a_feature_is_seen_again() -> None:
    m = EdgeMethod(EdgeParams(), None, MOUNT)
    rng = np.random.default_rng(1)
    odo = odometry_along(ROUTE, 0.0, 0.0, 0)
    areas: dict[int, list[float]] = {}
    for i, (tp, op) in enumerate(zip(ROUTE, odo, strict=True)):
        img = render(camera_pose(tp.x, tp.y, tp.heading, MOUNT), rng)
        m.think(Look(views=(View(img, 0.1 * i, op, INTR, MOUNT),), pose=op))
        for t in m.features.tracks:
            areas.setdefault(t.id, []).append(float(np.linalg.det(t.cov)))
    top = sorted(m.reported_tracks(), key=lambda t: -t.fused)[:2]
    for t in top:
        a = areas[t.id]
        assert t.fused >= 5 and a[-1] < 0.5 * a[0]


def test_scale_calibration_from_the_floor_recovers_the_odometry_scale() -> None:
    # odometry that reads 2.5 % long (a wrong wheel diameter): the map comes out 2.5 % too big
    odo = [Pose2D(1.025 * p.x, p.y, p.heading) for p in odometry_along(ROUTE, 0.0, 0.0, 0)]
    m_on, on = _run(EdgeParams(), odo)
    off_p = PositioningParams(enabled=False, drift_calibration=False, scale_calibration=False)
    _, off = _run(EdgeParams(positioning=off_p), odo)
    assert abs(m_on.scale - 1 / 1.025) < 0.006
    assert m_on.scale_ratios >= 20
    e_on, _ = _errors(on)
    e_off, _ = _errors(off)
    assert np.median(e_on) < 0.015 < np.median(e_off)


def test_drift_calibration_recovers_the_heading_drift_and_the_map() -> None:
    drift = math.radians(0.6)
    # odometry that turns 0.6 deg per metre while the robot drives straight (no other error)
    odo = []
    for p in odometry_along(ROUTE, 0.0, 0.0, 0):
        s = p.x
        h = drift * s
        odo.append(Pose2D(math.sin(h) / drift if s else 0.0, (1 - math.cos(h)) / drift if s else 0.0, h))
    m_on, on = _run(EdgeParams(), odo)
    off_p = PositioningParams(enabled=False, drift_calibration=False, scale_calibration=False)
    m_off, off = _run(EdgeParams(positioning=off_p), odo)
    assert abs(m_on.drift - drift) < math.radians(0.12)
    assert m_on.replays >= 1 and m_off.replays == 0
    e_on, _ = _errors(on)
    e_off, _ = _errors(off)
    assert np.median(e_on) < 0.025
    assert np.median(e_on) < 0.6 * np.median(e_off)
    # the refined pose ends nearer the truth than the odometry
    end = (ROUTE[-1].x, ROUTE[-1].y)
    odo_end = _world(np.array([odo[-1].x, odo[-1].y]))
    assert math.dist(_world(m_on.pose[:2]), end) < math.dist(odo_end, end)


def test_topology_and_viewpoints(clean: tuple[EdgeMethod, MapUpdate]) -> None:
    m, upd = clean
    topo = m.topology
    assert topo is not None and len(topo.nodes) == len(m.reported_tracks()) + upd.metrics["surface_features"]
    assert len(topo.links) >= len(topo.nodes) - 1
    assert upd.metrics["barriers"] + upd.metrics["openings"] == len(topo.links)
    vps = m.viewpoints(3)
    assert 1 <= len(vps) <= 3 and vps == sorted(vps, key=lambda v: -v.score)
