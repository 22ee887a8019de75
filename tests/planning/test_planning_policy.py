"""Policy: best direction, greedy rollout, steps bounded by polygon, clearance and max_step."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from planning.policy import Admissible, PolicyParams, choose_target, greedy_step, rollout
from planning.rewards import HardLimits, ObstacleSet

PP = PolicyParams()
GAMMA = 0.9


def toward(goal: tuple[float, float]):  # type: ignore[no-untyped-def]
    """An analytic value: minus the distance to the goal; zero reward."""

    def value(xy: np.ndarray) -> np.ndarray:
        return -np.hypot(xy[:, 0] - goal[0], xy[:, 1] - goal[1])

    return value


def zero(xy: np.ndarray) -> np.ndarray:
    return np.zeros(len(xy))


def circle(r: float, n: int = 72, c: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.column_stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a)])


def test_best_direction_points_at_the_goal() -> None:
    adm = Admissible(HardLimits(), (0.0, 0.0), PP.check_spacing)
    for ang in np.linspace(-3, 3, 7):
        goal = (3 * math.cos(ang), 3 * math.sin(ang))
        nxt, q, q_stay = greedy_step(toward(goal), zero, adm, np.zeros(2), PP, GAMMA)
        assert nxt is not None and q > q_stay
        got = math.atan2(nxt[1], nxt[0])
        assert abs(math.remainder(got - ang, 2 * math.pi)) <= math.pi / PP.n_directions + 1e-9
        assert math.hypot(*nxt) == pytest.approx(PP.lookahead)


def test_staying_at_the_maximum() -> None:
    adm = Admissible(HardLimits(), (1.0, 1.0), PP.check_spacing)
    nxt, _, _ = greedy_step(toward((1.0, 1.0)), zero, adm, np.array([1.0, 1.0]), PP, GAMMA)
    assert nxt is None
    path = rollout(toward((1.0, 1.0)), zero, adm, np.array([1.0, 1.0]), PP, GAMMA)
    assert len(path) == 1


def test_free_length_stops_at_the_clearance() -> None:
    lim = HardLimits((ObstacleSet(np.array([[1.0, 0.0]]), 0.26),))
    adm = Admissible(lim, (0.0, 0.0), 0.01)
    ln = adm.free_length(np.zeros(2), np.array([0.0, math.pi / 2, math.pi]), 2.0)
    assert ln[0] == pytest.approx(0.74, abs=0.011) and ln[0] <= 0.74
    assert ln[1] == pytest.approx(2.0) and ln[2] == pytest.approx(2.0)


def test_step_is_bounded_by_max_step_and_goes_straight_in_the_open() -> None:
    adm = Admissible(HardLimits(), (0.0, 0.0), PP.check_spacing)
    path = rollout(toward((5.0, 2.0)), zero, adm, np.zeros(2), PP, GAMMA)
    tgt = choose_target(path, adm, 0.3, PP.min_target)
    assert tgt is not None
    assert math.hypot(*tgt) <= 0.3 + 1e-9
    assert math.hypot(*tgt) >= 0.3 - PP.lookahead
    assert abs(math.atan2(tgt[1], tgt[0]) - math.atan2(2, 5)) < 0.1


def test_step_is_bounded_by_the_polygon() -> None:
    # a star polygon: 1 m everywhere but only 0.12 m toward +x, where the goal is
    a = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    d = np.where(np.abs(a) < 0.3, 0.12, 1.0)
    poly = np.column_stack([d * np.cos(a), d * np.sin(a)])
    lim = HardLimits((), poly)
    adm_path = Admissible(lim, (0.0, 0.0), PP.check_spacing, use_polygon=False)
    adm_step = Admissible(lim, (0.0, 0.0), PP.check_spacing, use_polygon=True)
    path = rollout(toward((4.0, 0.0)), zero, adm_path, np.zeros(2), PP, GAMMA)
    assert len(path) > 3  # the path itself runs on past the polygon
    tgt = choose_target(path, adm_step, 0.3, PP.min_target)
    assert tgt is not None
    assert 0.08 < tgt[0] <= 0.12 and abs(tgt[1]) < 1e-9
    assert adm_step.segment_ok(np.zeros(2), tgt)


def test_a_step_within_the_motions_tolerance_is_no_step() -> None:
    """The polygon allows 3.5 cm toward the goal: the motion would take that target as reached at
    once and the robot, standing still, would get the same plan again; no target instead."""
    from robotd.motion import Move

    a = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    d = np.where(np.abs(a) < 0.5, 0.035, 1.0)
    lim = HardLimits((), np.column_stack([d * np.cos(a), d * np.sin(a)]))
    adm_path = Admissible(lim, (0.0, 0.0), PP.check_spacing, use_polygon=False)
    adm_step = Admissible(lim, (0.0, 0.0), PP.check_spacing, use_polygon=True)
    path = rollout(toward((4.0, 0.0)), zero, adm_path, np.zeros(2), PP, GAMMA)
    assert PP.min_target > Move(0.0, 0.0).tolerance
    assert choose_target(path, adm_step, 0.3, PP.min_step) is not None  # a greedy step's minimum allows it
    assert choose_target(path, adm_step, 0.3, PP.min_target) is None


def test_rollout_goes_around_obstacles_never_inside_the_clearance() -> None:
    # a value that knows the way around a blob of obstacle points: via (1, 1.2)
    blob = circle(0.3, 24, (1.0, 0.0))
    lim = HardLimits((ObstacleSet(blob, 0.26),))
    adm = Admissible(lim, (0.0, 0.0), 0.01, use_polygon=False)
    wp = np.array([1.0, 1.0])

    def value(xy: np.ndarray) -> np.ndarray:
        before = xy[:, 0] < wp[0]
        d_wp = np.hypot(xy[:, 0] - wp[0], xy[:, 1] - wp[1])
        d_goal = np.hypot(xy[:, 0] - 2.0, xy[:, 1])
        return np.where(before, -(d_wp + math.hypot(1.0, 1.0)), -d_goal)

    path = rollout(value, zero, adm, np.zeros(2), PolicyParams(rollout_length=4.0), GAMMA)
    assert np.hypot(*(path[-1] - np.array([2.0, 0.0]))) < 0.15
    # every point of every segment keeps the clearance
    seg = np.concatenate([np.linspace(a, b, 20) for a, b in itertools.pairwise(path)])
    assert lim.margin(seg).min() >= 0


def test_escape_only_increases_the_margin() -> None:
    # an obstacle point appeared 0.15 m ahead of the robot (clearance 0.26) and the goal is beyond
    lim = HardLimits((ObstacleSet(np.array([[0.15, 0.0]]), 0.26),))
    adm = Admissible(lim, (0.0, 0.0), PP.check_spacing)
    m0 = lim.margin(np.zeros((1, 2)))[0]
    assert m0 < 0
    goal = toward((3.0, 0.0))

    def value(xy: np.ndarray) -> np.ndarray:  # the value function pays the hard penalty inside
        return goal(xy) + 50.0 * np.minimum(0.0, lim.margin(xy))

    path = rollout(value, zero, adm, np.zeros(2), PP, GAMMA)
    tgt = choose_target(path, adm, 0.3, PP.min_target)
    assert tgt is not None
    seg = np.linspace(np.zeros(2), tgt, 30)
    assert np.all(lim.margin(seg) >= m0 - 1e-12)
    assert lim.margin(tgt[None])[0] > m0


def test_boxed_in_robot_stays() -> None:
    lim = HardLimits((ObstacleSet(circle(0.3, 60), 0.26),))
    adm = Admissible(lim, (0.0, 0.0), PP.check_spacing)
    path = rollout(toward((3.0, 0.0)), zero, adm, np.zeros(2), PP, GAMMA)
    tgt = choose_target(path, adm, 0.3, PP.min_target)
    assert tgt is None or math.hypot(*tgt) < 0.05
