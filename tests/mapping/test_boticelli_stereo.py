"""Boticelli single-camera stereo: features, evidence, closest approach, tracking and depth on rendered walls."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.render import Renderer
from drivers.sim.world import World, parse_world
from mapping.boticelli_method import BOTICELLI_INTRINSICS, BOTICELLI_MOUNT, drop_tilt
from mapping.camera import camera_pose
from mapping.stereo import (
    StereoParams,
    closest_approach,
    depth_from_pair,
    reduce_image,
    select_features,
    tukey_evidence,
)
from mapping.types import Pose2D, View

INTR = BOTICELLI_INTRINSICS.scaled(320, 240)  # rendered at half the capture size to keep tests fast
PARAMS = StereoParams(reduce=2)  # -> the paper's 160x120 depth images


def _wall_world(distance: float, texture: str = "camouflage") -> World:
    """A camouflage wall across the x axis at `distance`, with the robot at the origin facing it."""
    tex = {"pattern": texture, "colour": [85, 105, 60], "colour2": [190, 170, 120], "scale": 0.15, "seed": 3}
    if texture == "plain":
        tex = {"pattern": "plain", "colour": [128, 128, 128]}
    return parse_world(
        {
            "version": 1,
            "walls": [
                {"points": [[distance, -3.0], [distance, 3.0]], "thickness": 0.05, "height": 1.5, "texture": tex}
            ],
            "start": {"x": 0.0, "y": 0.0},
        }
    )


def _pair(world: World, pan: float = 0.0, seed: int = 0, tilt: float = -10.0) -> tuple[View, View]:
    ren = Renderer(world, INTR)
    rng = np.random.default_rng(seed)
    t0 = math.radians(tilt)
    t1 = drop_tilt(BOTICELLI_MOUNT, t0, 0.02)
    pose = Pose2D(0.0, 0.0, 0.0)
    out = []
    for tilt in (t0, t1):
        cp = camera_pose(0.0, 0.0, 0.0, BOTICELLI_MOUNT, pan, tilt)
        out.append(View(ren.render(cp, noise_sigma=2.0, rng=rng), 0.0, pose, INTR, BOTICELLI_MOUNT, pan, tilt))
    return out[0], out[1]


def test_drop_tilt_lowers_the_camera_two_cm() -> None:
    t0 = math.radians(-28.0)
    t1 = drop_tilt(BOTICELLI_MOUNT, t0, 0.02)
    z0 = camera_pose(0, 0, 0, BOTICELLI_MOUNT, 0.0, t0).position[2]
    z1 = camera_pose(0, 0, 0, BOTICELLI_MOUNT, 0.0, t1).position[2]
    assert z0 - z1 == pytest.approx(0.02, abs=1e-9)
    assert t1 < t0  # tilting down on the forward arm lowers the camera
    with pytest.raises(ValueError):
        drop_tilt(BOTICELLI_MOUNT, t0, 0.5)  # more than the arm can give


def test_tukey_biweight_evidence() -> None:
    E = np.array([0.0, 400.0, 800.0, 1599.0, 1600.0, 5000.0])
    ev = tukey_evidence(E, 1600.0)
    assert ev[0] == 1.0
    assert ev[2] == pytest.approx((1 - 0.25) ** 2)
    assert np.all(np.diff(ev) <= 0)
    assert ev[4] == 0.0 and ev[5] == 0.0 and ev[3] > 0.0


def test_closest_approach_of_two_rays() -> None:
    rng = np.random.default_rng(1)
    target = rng.uniform(-3, 3, (50, 3)) + np.array([0.0, 0.0, 5.0])
    c1, c2 = np.zeros(3), np.array([0.0, -0.02, 0.0])
    d1 = (target - c1) / np.linalg.norm(target - c1, axis=1, keepdims=True)
    d2 = (target - c2) / np.linalg.norm(target - c2, axis=1, keepdims=True)
    r, r2, gap = closest_approach(c1, d1, c2, d2)
    np.testing.assert_allclose(r, np.linalg.norm(target - c1, axis=1), rtol=1e-6)
    np.testing.assert_allclose(r2, np.linalg.norm(target - c2, axis=1), rtol=1e-6)
    assert gap.max() < 1e-6
    # skew rays: the gap is their distance
    r, _, gap = closest_approach(np.zeros(3), np.array([[1.0, 0, 0]]), np.array([0.0, 0, 1.0]), np.array([[0, 1.0, 0]]))
    assert r[0] == pytest.approx(0.0) and gap[0] == pytest.approx(1.0)


def test_features_are_pixels_of_high_vertical_derivative() -> None:
    img = np.full((120, 160), 100, np.uint8)
    img[60:, :80] = 200  # a horizontal edge on the left half (strong d/dv) ...
    img[:, 120:] = 30  # ... and a vertical edge on the right (no d/dv away from its ends)
    g = reduce_image(img, 1)
    f = select_features(g, 50, 3.0)
    assert 0 < len(f) <= 50
    assert np.all(np.abs(f[:, 1] - 59.5) <= 1.5)  # on the horizontal edge's rows
    assert np.all(f[:, 0] < 81)
    assert len(select_features(np.full((120, 160), 90.0, np.float32), 50, 3.0)) == 0


def test_reduce_image_averages_to_the_paper_resolution() -> None:
    img = np.zeros((480, 640, 3), np.uint8)
    img[:, 320:] = 255
    g = reduce_image(img, 4)
    assert g.shape == (120, 160)
    assert g[:, :80].max() == 0 and g[:, 80:].min() == pytest.approx(255.0)


@pytest.mark.parametrize("distance", [1.0, 2.0, 3.0])
def test_depth_of_a_wall_from_a_two_cm_drop(distance: float) -> None:
    a, b = _pair(_wall_world(distance))
    df = depth_from_pair(a, b, PARAMS)
    wall = df.points[:, 2] > 0.05
    assert wall.sum() >= 40
    # the wall is the plane x = distance - 0.025 (its near face); the rest is floor (z = 0)
    face = distance - 0.025
    rel = np.abs(df.points[wall, 0] - face) / face
    assert np.median(rel) < 0.03
    assert np.mean(rel < 0.1) > 0.9
    assert np.all(np.abs(df.points[~wall, 2]) < 0.1)
    assert np.all((df.evidence > 0) & (df.evidence <= 1))
    assert np.all(df.error < PARAMS.e_max)
    # the uncertainty model grows with depth
    assert np.median(df.sigma_r) > 0
    if distance > 1.5:
        near = depth_from_pair(*_pair(_wall_world(1.0)), PARAMS)
        assert np.median(df.sigma_r[wall]) > 2 * np.median(near.sigma_r[near.points[:, 2] > 0.05])


def test_plain_wall_gives_no_depth_and_bands_limit_columns() -> None:
    a, b = _pair(_wall_world(1.5, "plain"))
    df = depth_from_pair(a, b, PARAMS)
    # only the wall's bottom edge against the floor has texture across it
    assert np.all(np.abs(df.points[:, 2]) < 0.1) if len(df.r) else True
    a, b = _pair(_wall_world(1.5))
    band = depth_from_pair(a, b, PARAMS, column_band=(60.0, 100.0))
    assert len(band.uv1) > 0
    assert np.all((band.uv1[:, 0] >= 60) & (band.uv1[:, 0] <= 100))


def test_mismatched_image_size_is_an_error() -> None:
    a, b = _pair(_wall_world(2.0))
    small = View(a.image[:100], a.t, a.pose, a.intrinsics, a.mount, a.pan, a.tilt)
    with pytest.raises(ValueError, match="does not match"):
        depth_from_pair(small, b, PARAMS)


def test_horizontal_stripes_give_no_false_near_depths() -> None:
    """A horizontally striped surface 1 m ahead, seen looking down as a scan does near the robot:
    along the (vertical) search line every stripe period matches, and the far end of the search
    (0.15 m from the camera) matched about as well as the truth. Those features are dropped, not
    turned into confident depths a few cm in front of the camera (they closed the polygon)."""
    world = parse_world(
        {
            "version": 1,
            "walls": [
                {
                    "points": [[1.0, -3.0], [1.0, 3.0]],
                    "thickness": 0.05,
                    "height": 1.5,
                    "texture": {
                        "pattern": "stripes",
                        "colour": [180, 80, 30],
                        "colour2": [235, 225, 200],
                        "scale": 0.12,
                        "direction": "horizontal",
                    },
                }
            ],
            "start": {"x": 0.0, "y": 0.0},
        }
    )
    for seed in range(3):
        df = depth_from_pair(*_pair(world, seed=seed, tilt=-28.0), PARAMS)
        wall = df.points[:, 2] > 0.05
        assert np.all(df.r[wall] > 0.5), np.sort(df.r[wall])[:5]
