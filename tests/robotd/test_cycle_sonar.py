"""The cycle turns the base's status reports into sonar-grid obstacle points for the planner."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from drivers.arcos.params import params_for
from drivers.base import BaseState
from drivers.clock import FakeClock
from drivers.sim.body import Body, RectRoom
from robotd.config import load_config
from robotd.cycle import SONAR_OBSTACLE_RANGE, Cycle


@dataclass
class ReportingBase:
    """What the cycle uses of a base driver: subscribers, disc poses, the last report."""

    sonar_poses: list[tuple[float, float, float]]
    last_state: BaseState | None = None
    subscribers: list[Any] = field(default_factory=list)

    def subscribe(self, cb: Any) -> None:
        self.subscribers.append(cb)

    def report(self, st: BaseState) -> None:
        self.last_state = st
        for cb in self.subscribers:
            cb(st)


@dataclass
class Devices:
    base: ReportingBase


def test_a_plain_wall_passed_by_the_side_discs_becomes_obstacle_points_where_it_is() -> None:
    poses = params_for("p2dx").sonar_poses()
    base = ReportingBase(poses)
    cycle = Cycle(load_config(None), FakeClock(), Devices(base), None, None, [], None,  # type: ignore[arg-type]
                  lambda *a: None)  # fmt: skip
    body = Body(env=RectRoom(-3.0, -0.8, 6.0, 3.0))  # a plain wall 0.8 m to the right of the drive
    for k in range(60):  # 3 m at 0.05 m per report
        body.x = 0.05 * k
        ranges = tuple(r if r < 5.0 else None for r in body.sonar(poses))
        base.report(BaseState(0.1 * k, body.x, 0.0, 0.0, 0.2, 0.0, 13.0, True, False, sonar=ranges))
    pts = cycle._sonar_obstacles()
    assert len(pts) >= 10
    assert np.all(np.abs(pts[:, 1] + 0.8) <= 0.08)  # on the wall, nothing on the free floor
    assert np.all(np.hypot(pts[:, 0] - body.x, pts[:, 1]) <= SONAR_OBSTACLE_RANGE + 1e-9)
    assert not cycle._sonar_reports  # consumed
    # a standing robot adds nothing more, and the evidence fades over the cycles
    for _ in range(25):
        pts = cycle._sonar_obstacles()
    assert len(pts) == 0


def test_only_the_ranges_a_report_measured_go_into_the_grid_at_its_pose() -> None:
    # a Pioneer SIP brings a few discs; the rest of the ring is older, measured where the robot
    # was then: added again at each report's pose, every echo was smeared along the path
    poses = params_for("p2dx").sonar_poses()
    base = ReportingBase(poses)
    cycle = Cycle(load_config(None), FakeClock(), Devices(base), None, None, [], None,  # type: ignore[arg-type]
                  lambda *a: None)  # fmt: skip
    ring = tuple([1.0] * 16)
    base.report(BaseState(0.0, 0.0, 0.0, 0.0, 0.2, 0.0, 13.0, True, False, sonar=ring, sonar_new=(0, 1, 2)))
    assert [r is not None for r in cycle._sonar_reports[-1][3]] == [i < 3 for i in range(16)]
    base.report(BaseState(0.1, 0.5, 0.0, 0.0, 0.2, 0.0, 13.0, True, False, sonar=ring, sonar_new=()))
    assert len(cycle._sonar_reports) == 1  # nothing new: nothing to add
    base.report(BaseState(0.2, 1.0, 0.0, 0.0, 0.2, 0.0, 13.0, True, False, sonar=ring))  # unknown: all of them
    assert all(r is not None for r in cycle._sonar_reports[-1][3])


def test_a_base_without_sonar_gives_no_points() -> None:
    base = ReportingBase([])
    cycle = Cycle(load_config(None), FakeClock(), Devices(base), None, None, [], None,  # type: ignore[arg-type]
                  lambda *a: None)  # fmt: skip
    base.report(BaseState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 13.0, True, False))
    assert len(cycle._sonar_obstacles()) == 0


def test_an_echo_where_the_goal_post_should_be_places_the_goal_along_the_line_of_sight() -> None:
    base = ReportingBase(params_for("p2dx").sonar_poses())
    cycle = Cycle(load_config(None), FakeClock(), Devices(base), None, None, [], None,  # type: ignore[arg-type]
                  lambda *a: None)  # fmt: skip
    cycle.set_goal(2.0, 0.05)  # by odometry; the post's face is really 0.65 m ahead of the robot
    cycle._goal_by_sonar(1.0, 0.0, 0.0, 0.65)
    assert cycle.goal == pytest.approx((1.75, 0.05))  # face + half the post, the lateral place kept
    # an echo far from where the post should be is something else; a goal off the corridor is not ahead
    cycle.set_goal(2.0, 0.05)
    cycle._goal_by_sonar(1.0, 0.0, 0.0, 0.4)
    assert cycle.goal == (2.0, 0.05)
    cycle.set_goal(2.0, 0.9)
    cycle._goal_by_sonar(1.0, 0.0, 0.0, 0.85)
    assert cycle.goal == (2.0, 0.9)
