"""The floor a Boticelli LOOK counts as seen stops where its evidence of the floor ended.

A B12 has no sonar and the office's walls are plain: by the camera model alone (`FloorCoverage`
with no obstacles) a scan facing a wall counts the floor up to 3 m behind it as seen, and the
exploration frontier lies outside the room. With the scan's `floor_ends` as occluders it must
count next to nothing behind the walls and still some of the floor the camera truly saw: on each
bearing only as far as the evidence went (measured from the PTU axis the ends are measured from;
from the cameras on the arm, gaps between the ends' bearings let 80-84 % of the true floor count,
and half the cells counted lay behind the walls from the start corner).
Frames at 320x240 reduced by 2, as in test_boticelli_safety.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.render import Renderer
from drivers.sim.truth import visible_free
from drivers.sim.world import load_world
from mapping.boticelli_method import BOTICELLI_INTRINSICS, BoticelliMethod, BoticelliParams, scan_views
from mapping.stereo import StereoParams
from mapping.types import Look, Pose2D
from planning.coverage import FloorCoverage

INTR = BOTICELLI_INTRINSICS.scaled(320, 240)
# facing the east wall from 1.2 m, the north-west corner, and the start corner (its plain walls within
# the floor's blind zone behind the robot: measured from the cameras on the arm, half the cells
# counted lay behind them)
POSES = [Pose2D(3.8, 1.2, 0.0), Pose2D(1.0, 3.9, math.radians(135)), Pose2D(0.8, 0.8, math.radians(45))]


def _seen(frames: list, ends: tuple[np.ndarray, np.ndarray] | None) -> tuple[FloorCoverage, np.ndarray]:
    """The coverage of one LOOK, and the centres (N, 2) of the cells it counts as seen."""
    cov = FloorCoverage()
    cov.add_look(frames, np.zeros((0, 2)), 2.0, ends)
    rr, cc = np.nonzero(cov.seen)
    return cov, cov._centres(rr, cc)


@pytest.mark.timeout(300)
def test_a_scan_counts_no_floor_behind_the_plain_walls_as_seen() -> None:
    world = load_world("config/worlds/office.yaml")
    renderer = Renderer(world, INTR)
    rng = np.random.default_rng(0)
    for pose in POSES:
        m = BoticelliMethod(BoticelliParams(stereo=StereoParams(reduce=2)), INTR)
        views = scan_views(renderer, m, pose, INTR, rng)
        up = m.think(Look(tuple(views), pose))
        frames = [(v.camera_pose(), v.intrinsics) for v in views]
        shares = []
        for ends in (None, (np.array([pose.x, pose.y]), up.floor_ends)):  # the PTU axis is over the centre
            cov, c = _seen(frames, ends)
            behind = (c[:, 0] < 0.0) | (c[:, 0] > 5.0) | (c[:, 1] < 0.0) | (c[:, 1] > 5.0)
            truth = np.zeros_like(cov.seen)
            for cp, intr in frames:
                truth |= visible_free(world, cp, intr, 0.1, tuple(cov.origin), cov.seen.shape, max_range=3.0)
            shares.append((behind.mean(), np.count_nonzero(cov.seen & truth) / np.count_nonzero(truth)))
        (behind0, _), (behind1, truly1) = shares
        print(f"\n{pose}: behind the walls {behind0:.2f} -> {behind1:.2f}, true floor counted {truly1:.2f}")
        assert behind0 >= 0.2  # the case matters: the camera model alone counts much behind them
        assert behind1 <= 0.05, pose
        assert truly1 >= 0.25, pose  # not safe by seeing nothing (0.42, 0.32, 0.27)
