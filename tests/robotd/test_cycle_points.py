"""Obstacle and exploration points accumulate across cycles; a newer navigation polygon clears the
obstacle points it saw as free, and the exploration points it or an earlier one covers."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from drivers.clock import FakeClock
from mapping.types import MapUpdate, NavPolygon, Pose2D
from robotd.config import load_config
from robotd.control import ControlState
from robotd.cycle import Cycle

SQUARE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


def _cycle() -> Cycle:
    return Cycle(load_config(None), FakeClock(), None, None, None, [], None,  # type: ignore[arg-type]
                 lambda *a: None)  # fmt: skip


def _update(x: float, obstacles: list[tuple[float, float]], unseen_within: float = 0.0,
            exploration: list[tuple[float, float]] | None = None) -> MapUpdate:  # fmt: skip
    poly, obst = SQUARE + np.array([x, 0.0]), np.array(obstacles).reshape(-1, 2)
    expl = np.array(exploration or []).reshape(-1, 2)
    nav = NavPolygon(Pose2D(x, 0.0, 0.0), poly, obst, expl, unseen_within)
    return MapUpdate(navpoly=nav)


def _exploring() -> tuple[Cycle, list[tuple[str, dict[str, object]]]]:
    """A cycle with two frontier points (2, 0) and (-2, 0), looked at from (0.5, 0) and (-0.5, 0),
    and the events it sends."""
    events: list[tuple[str, dict[str, object]]] = []
    c = Cycle(load_config(None), FakeClock(), None, None, None, [], None,  # type: ignore[arg-type]
              lambda kind, data=None, *a: events.append((kind, data or {})))  # fmt: skip
    c.coverage._ensure(np.array([-3.0, -3.0]), np.array([3.0, 3.0]))
    c.frontier = np.array([[2.0, 0.0], [-2.0, 0.0]])
    c.frontier_views = np.array([[0.5, 0.0], [-0.5, 0.0]])  # where each is looked at from
    return c, events


def test_points_accumulate_and_a_later_polygon_clears_what_it_saw_free() -> None:
    c = _cycle()
    c._accumulate({"boticelli": _update(0.0, [(1.3, 0.0), (0.0, 1.3)])})
    c._accumulate({"boticelli": _update(0.0, [(-1.3, 0.0)])})
    assert len(c.obstacles) == 3  # they accumulate
    # from x = 1.0 the robot sees (1.3, 0) as free floor (inside its polygon): a false point
    c._accumulate({"boticelli": _update(1.0, [(2.3, 0.0)])})
    kept = {tuple(np.round(p, 2)) for p in c.obstacles}
    assert kept == {(0.0, 1.3), (-1.3, 0.0), (2.3, 0.0)}


def test_nothing_is_cleared_within_the_blind_zone() -> None:
    c = _cycle()
    c._accumulate({"boticelli": _update(0.0, [(1.3, 0.0)])})  # the goal post, seen from afar
    c._accumulate({"boticelli": _update(1.0, [], unseen_within=0.5)})  # now 0.3 m from it: blind
    assert len(c.obstacles) == 1


def test_exploration_points_an_earlier_polygon_covers_are_not_new() -> None:
    # the second polygon's rim behind the robot (x = 0.5) lies inside the first: explored already
    c = _cycle()
    c._accumulate({"boticelli": _update(0.0, [], exploration=[(1.0, 0.0), (-1.0, 0.5)])})
    c._accumulate({"boticelli": _update(1.5, [], exploration=[(0.5, 0.0), (2.5, 0.0), (1.5, 1.0)])})
    kept = {tuple(np.round(p, 2)) for p in c.exploration}
    # (1.0, 0) is inside the newer polygon; (0.5, 0) inside the older one
    assert kept == {(-1.0, 0.5), (2.5, 0.0), (1.5, 1.0)}


def test_a_stall_in_place_gives_up_the_frontier_point_behind_the_pursued_viewpoint() -> None:
    from planning.types import Plan

    c, events = _exploring()
    c.exploration = np.array([[0.0, 2.0]])
    c._new_cells = 0
    for k in range(8):  # to and fro, pursuing the east viewpoint and the exploration point
        pursued = (0.5, 0.0) if k % 2 else (0.0, 2.0)
        c._watch_progress(Pose2D(0.1 * (k % 2), 0.0, 0.0), Plan((0.3, 0.0), info={"pursued": pursued}))
    assert c.coverage.tried(c.frontier).tolist() == [255, 0]  # east given up, west untouched
    assert c.exploration.shape == (0, 2)
    assert [k for k, _ in events] == ["explore_stalled"] and events[0][1]["given_up"] == 2


def test_the_attractor_no_admissible_move_goes_toward_is_given_up_at_the_second_such_plan() -> None:
    from planning.types import Plan

    c, events = _exploring()
    here = Pose2D(0.0, 0.0, 0.0)
    boxed = Plan(None, reason="the polygon bounds the next move to nothing", blocked_toward=(0.5, 0.0))
    c._watch_boxed_in(here, boxed)
    c._watch_boxed_in(here, Plan((0.3, 0.0)))  # a move in between: the count starts afresh
    c._watch_boxed_in(here, boxed)
    assert c.coverage.tried(c.frontier).tolist() == [0, 0] and not events
    c._watch_boxed_in(here, boxed)  # the same plan again from the same scan: that point is no way on
    assert c.coverage.tried(c.frontier).tolist() == [255, 0]
    assert [k for k, _ in events] == ["explore_boxed_in"] and events[0][1]["toward"] == [0.5, 0.0]


def test_exploring_a_boxed_in_robot_gives_up_the_attractors_round_the_one_it_cannot_move_toward() -> None:
    """Given up one by one, the frontier behind a plain wall held a B12 in a corner for 23 cycles."""
    from planning.types import Plan
    from robotd.cycle import BOXED_RADIUS

    c, _ = _exploring()
    c.exploration = np.array([[0.5, 0.6], [0.5, 0.5 + BOXED_RADIUS + 0.1], [-0.5, 0.3]])
    boxed = Plan(None, reason="the polygon bounds the next move to nothing", blocked_toward=(0.6, 0.0))
    for _ in range(2):
        c._watch_boxed_in(Pose2D(0.0, 0.0, 0.0), boxed, BOXED_RADIUS)
    assert c.coverage.tried(c.frontier).tolist() == [255, 0]  # the view at (-0.5, 0) is 1.1 m off: kept
    assert c.exploration.tolist() == [[0.5, 0.5 + BOXED_RADIUS + 0.1], [-0.5, 0.3]]


def test_going_to_a_goal_the_robot_explores_for_a_way_and_gives_up_what_it_cannot_move_toward() -> None:
    """Auto mode: from the second plan in a row with no move toward the goal the robot explores; an
    attractor the exploring cannot move toward either is given up as in explore mode (cluttered, by a
    partition its polygon remembered: 55 cycles boxed in)."""
    from planning.types import Plan

    c, events = _exploring()
    c.set_goal(5.0, 0.0)
    here = Pose2D(0.0, 0.0, 0.0)
    no_way = Plan(None, reason="the polygon bounds the next move to nothing")
    explored: list[Plan] = []

    def explore(plan: Plan) -> Plan:
        explored.append(plan)
        return plan

    boxed = Plan(None, reason="the polygon bounds the next move to nothing", blocked_toward=(0.5, 0.0))
    assert c._way_to_goal(here, no_way, lambda: explore(boxed)) is no_way and not explored
    assert c._way_to_goal(here, no_way, lambda: explore(boxed)) is no_way and len(explored) == 1
    assert c.coverage.tried(c.frontier).tolist() == [0, 0]
    assert c._way_to_goal(here, no_way, lambda: explore(boxed)) is no_way
    assert c.coverage.tried(c.frontier).tolist() == [255, 0]  # the east point is no way on
    assert [k for k, _ in events if k.startswith("explore")] == ["explore_boxed_in"]
    way = c._way_to_goal(here, no_way, lambda: explore(Plan((-0.3, 0.0), reason="to a frontier")))
    assert way.target == (-0.3, 0.0) and way.reason.startswith("no way to the goal")
    # a move toward the goal: the count starts afresh
    toward = Plan((0.3, 0.0), reason="toward the goal")
    assert c._way_to_goal(here, toward, lambda: explore(boxed)) is toward and len(explored) == 3
    assert c._way_to_goal(here, no_way, lambda: explore(boxed)) is no_way and len(explored) == 3


def test_a_boxed_in_explorer_backs_out_along_the_path_it_drove_and_not_in_again() -> None:
    """Against the office's east wall no move at all was admissible: 30 cycles still, every attractor
    given up, exploring ended at 0.69 of the floor."""
    from mapping.types import Look
    from planning.types import Plan, PlanInput

    wall = [4.6]

    class WallAhead:  # the planner's answer from x = wall on: the value leads through the wall
        name = "wall"

        def plan(self, inp: PlanInput) -> Plan:
            if inp.pose.x < wall[0]:
                return Plan((inp.pose.x + 0.3, 0.0), reason="exploring")
            why, path = "the polygon bounds the next move to nothing", np.array([[0.0, 0.0], [0.1, 0.0]])
            return Plan(None, reason=why, path=path, blocked_toward=(inp.pose.x + 0.8, inp.pose.y))

    c, events = _exploring()
    c.planner = WallAhead()
    c.control = SimpleNamespace(state=ControlState())  # type: ignore[assignment]  # no move blocked

    def think(x: float) -> Plan | None:
        return c.think(Look(views=(), pose=Pose2D(x, 0.0, 0.0)), "explore")[1]

    for x in (3.6, 3.9, 4.2, 4.45, 4.7):  # steps east to the wall
        think(x)
    plan = think(4.7)  # the second boxed-in plan from the same spot
    assert plan is not None and plan.target == (4.2, 0.0) and plan.reason.endswith("backing out")
    assert [k for k, _ in events] == ["explore_boxed_in", "explore_retreat"]
    # boxed in again where it backed out to: on back, not in again
    wall[0] = 4.0
    think(4.2)
    assert think(4.2).target == (3.6, 0.0)  # type: ignore[union-attr]
    # boxed in from the first LOOK on: no driven path to back along, the plan stays a plan to stay
    c2, _ = _exploring()
    c2.planner, c2.control = c.planner, c.control
    assert [c2.think(Look(views=(), pose=Pose2D(4.5, 0.0, 0.0)), "explore")[1].target for _ in range(2)] == [None, None]  # type: ignore[union-attr]
