"""The floor a Boticelli LOOK counts as seen stops where its evidence of the floor ended.

A B12 has no sonar and the office's walls are plain: by the camera model alone (`FloorCoverage`
with no obstacles) a scan facing a wall counts the floor up to 3 m behind it as seen, and the
exploration frontier lies outside the room. With the scan's `floor_ends` as occluders it must
count next to nothing behind the walls and still most of the floor the camera truly saw.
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
# facing the east wall from 1.2 m, and the north-west corner
POSES = [Pose2D(3.8, 1.2, 0.0), Pose2D(1.0, 3.9, math.radians(135))]


def _seen(frames: list, occluders: np.ndarray) -> tuple[FloorCoverage, np.ndarray]:
    """The coverage of one LOOK, and the centres (N, 2) of the cells it counts as seen."""
    cov = FloorCoverage()
    cov.add_look(frames, occluders, 2.0)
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
        for occluders in (np.zeros((0, 2)), up.floor_ends):
            cov, c = _seen(frames, occluders)
            behind = (c[:, 0] < 0.0) | (c[:, 0] > 5.0) | (c[:, 1] < 0.0) | (c[:, 1] > 5.0)
            truth = np.zeros_like(cov.seen)
            for cp, intr in frames:
                truth |= visible_free(world, cp, intr, 0.1, tuple(cov.origin), cov.seen.shape, max_range=3.0)
            shares.append((behind.mean(), np.count_nonzero(cov.seen & truth) / np.count_nonzero(truth)))
        (behind0, _), (behind1, truly1) = shares
        print(f"\n{pose}: behind the walls {behind0:.2f} -> {behind1:.2f}, true floor counted {truly1:.2f}")
        assert behind0 >= 0.2  # the case matters: the camera model alone counts much behind them
        assert behind1 <= 0.05, pose
        assert truly1 >= 0.5, pose  # not safe by seeing nothing
