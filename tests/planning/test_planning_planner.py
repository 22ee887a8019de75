"""BoticelliPlanner end to end: closed loops on synthetic scenes, reached flags, grid obstacles,
viewpoints, construction from config, and the never-into-an-obstacle property."""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mapping.navpoly import inside_polygon
from mapping.types import Feature, NavPolygon, OccupancyGrid, Pose2D
from planning.planner import BoticelliPlanner, PlannerParams, make_planner, params_from_dict
from planning.types import Plan, PlanInput

RADIUS = 0.26


def line(a: tuple[float, float], b: tuple[float, float], spacing: float = 0.05) -> np.ndarray:
    n = max(2, math.ceil(math.dist(a, b) / spacing) + 1)
    return np.linspace(np.array(a, float), np.array(b, float), n)


def ring(c: tuple[float, float], r: float, n: int = 16) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.column_stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a)])


SCENES: dict[str, tuple[tuple[float, float], tuple[float, float], np.ndarray]] = {
    "open": ((0.0, 0.0), (4.0, 3.0), np.zeros((0, 2))),
    "wall": ((0.0, 0.0), (4.0, 0.0), line((2, -2), (2, 2))),
    "u_trap": (
        (0.0, 0.0),
        (4.0, 0.0),
        np.vstack([line((1.5, -1.2), (2.5, -1.2)), line((2.5, -1.2), (2.5, 1.2)), line((2.5, 1.2), (1.5, 1.2))]),
    ),
    "door": ((0.0, 0.0), (3.0, 1.5), np.vstack([line((1.5, -3), (1.5, -0.6)), line((1.5, 0.6), (1.5, 3))])),
    "clutter": (
        (0.0, 0.0),
        (4.0, 0.5),
        np.vstack([ring(tuple(c), 0.2) for c in np.random.default_rng(5).uniform([0.8, -1.5], [3.2, 1.5], (6, 2))]),
    ),
}


def inp(pose: Pose2D, goal: tuple[float, float] | None, obst: np.ndarray, **kw: Any) -> PlanInput:
    kw.setdefault("exploration_points", np.zeros((0, 2)))
    return PlanInput(pose=pose, mode=kw.pop("mode", "auto"), goal=goal, obstacle_points=obst, **kw)


def seg_clearance(a: tuple[float, float], b: tuple[float, float], pts: np.ndarray) -> float:
    if len(pts) == 0:
        return math.inf
    s = np.linspace(np.array(a), np.array(b), 25)
    return float(np.hypot(s[:, None, 0] - pts[None, :, 0], s[:, None, 1] - pts[None, :, 1]).min())


def drive(planner: BoticelliPlanner, scene: str, cycles: int = 60) -> tuple[Plan, list[Plan], float]:
    """Plan, jump to the target, repeat: the last plan, all plans and the smallest clearance."""
    start, goal, obst = SCENES[scene]
    pose = Pose2D(*start, 0.0)
    plans: list[Plan] = []
    clear = math.inf
    for _ in range(cycles):
        plan = planner.plan(inp(pose, goal, obst))
        plans.append(plan)
        if plan.reached or plan.target is None:
            break
        clear = min(clear, seg_clearance((pose.x, pose.y), plan.target, obst))
        assert math.dist((pose.x, pose.y), plan.target) <= 0.3 + 1e-9
        pose = Pose2D(plan.target[0], plan.target[1], 0.0)
    return plans[-1], plans, clear


@pytest.mark.parametrize("scene", list(SCENES))
def test_grid_planner_reaches_the_goal_without_entering_the_radius(scene: str) -> None:
    last, plans, clear = drive(BoticelliPlanner(kind="grid"), scene)
    assert last.reached, last.reason
    assert last.reason == "goal reached"
    assert clear >= RADIUS
    assert len(plans) < 40  # no dithering: about path length / step
    info = plans[0].info
    assert info["kind"] == "grid" and info["t_total"] > 0 and info["sweeps"] > 0


def test_aln_planner_reaches_the_goal_without_entering_the_radius() -> None:
    # (the other scenes' closed loops with the ALN: bench/bench_planning.py)
    last, plans, clear = drive(BoticelliPlanner(kind="aln"), "open")
    assert last.reached, last.reason
    assert clear >= RADIUS
    assert plans[0].info["leaves"] > 1 and plans[0].info["rounds"] > 1


@pytest.mark.parametrize(
    ("goal", "obst"),
    [
        ((3.0, 0.0), np.zeros((0, 2))),
        ((-2.0, 2.5), np.zeros((0, 2))),
        ((0.5, -3.0), np.zeros((0, 2))),
        ((3.0, 0.0), line((1.5, -0.6), (1.5, 2.0))),  # short wall: around its lower end
    ],
)
def test_aln_first_step_matches_the_grid(goal: tuple[float, float], obst: np.ndarray) -> None:
    def first(kind: Literal["grid", "aln"]) -> float:
        plan = BoticelliPlanner(kind=kind).plan(inp(Pose2D(0, 0, 0), goal, obst))
        assert plan.target is not None
        return math.atan2(plan.target[1], plan.target[0])

    g, a = first("grid"), first("aln")
    assert abs(math.remainder(g - a, 2 * math.pi)) < math.radians(25), (math.degrees(g), math.degrees(a))


def test_reached_in_auto_within_the_goal_tolerance() -> None:
    pl = BoticelliPlanner(PlannerParams(goal_tolerance=0.3))
    assert pl.plan(inp(Pose2D(0, 0, 0), (0.29, 0.0), np.zeros((0, 2)))).reached
    far = pl.plan(inp(Pose2D(0, 0, 0), (0.31, 0.0), np.zeros((0, 2))))
    assert not far.reached and far.target is not None
    assert math.dist(far.target, (0.31, 0.0)) <= 0.3


def test_goal_post_reached_as_close_as_the_obstacles_allow() -> None:
    # the goal post is an obstacle: its points ring the goal, the robot centre stays outside
    post = ring((3.0, 0.0), 0.36, 24)
    pl = BoticelliPlanner()
    pose = Pose2D(0.0, 0.0, 0.0)
    for _ in range(30):
        plan = pl.plan(inp(pose, (3.0, 0.0), post))
        if plan.reached or plan.target is None:
            break
        assert seg_clearance((pose.x, pose.y), plan.target, post) >= RADIUS
        pose = Pose2D(plan.target[0], plan.target[1], 0.0)
    assert plan.reached, plan.reason
    assert "as close as" in plan.reason
    assert math.dist((pose.x, pose.y), (3.0, 0.0)) < 0.36 + RADIUS + 0.15


def test_a_goal_the_sonar_blocks_short_of_is_reached_only_near_it() -> None:
    # free to the planner, but the last move was held still by the sonar (walls beside the post)
    pl = BoticelliPlanner(PlannerParams(goal_tolerance=0.3, goal_blocked_reach=0.7))
    none = np.zeros((0, 2))
    near = pl.plan(inp(Pose2D(0, 0, 0), (0.6, 0.0), none, blocked=True))
    assert near.reached and "sonar" in near.reason
    assert not pl.plan(inp(Pose2D(0, 0, 0), (0.6, 0.0), none)).reached  # not blocked: go on
    assert not pl.plan(inp(Pose2D(0, 0, 0), (1.5, 0.0), none, blocked=True)).reached  # too far: replan
    # held while heading away from the goal (a wall beside the way): not there yet
    assert pl.plan(inp(Pose2D(0, 0, math.radians(40)), (0.6, 0.0), none, blocked=True)).reached
    assert not pl.plan(inp(Pose2D(0, 0, math.radians(-137)), (0.6, 0.0), none, blocked=True)).reached


def test_a_free_goal_behind_a_small_obstacle_is_not_reached_early() -> None:
    # within goal_blocked_reach and the way is a detour, but the greedy path gets to the goal
    plan = BoticelliPlanner().plan(inp(Pose2D(0, 0, 0), (0.7, 0.0), np.array([[0.4, 0.0]])))
    assert not plan.reached and plan.target is not None
    assert np.hypot(plan.path[:, 0] - 0.7, plan.path[:, 1]).min() <= 0.3


def test_explore_visits_exploration_points_and_reports_done() -> None:
    pts = np.array([[1.5, 0.5], [-1.0, 1.5], [0.5, -2.0]])
    pose = Pose2D(0.0, 0.0, 0.0)
    pl = BoticelliPlanner()
    visited = 0
    plan = None
    for _ in range(60):
        # like the daemon: an exploration point the robot has come close to is explored
        near = np.hypot(pts[:, 0] - pose.x, pts[:, 1] - pose.y) < 0.3
        visited += int(near.sum())
        pts = pts[~near]
        plan = pl.plan(inp(pose, None, np.zeros((0, 2)), mode="explore", exploration_points=pts))
        if plan.reached:
            break
        assert plan.target is not None, plan.reason
        pose = Pose2D(plan.target[0], plan.target[1], 0.0)
    assert plan is not None and plan.reached and plan.reason == "nothing left to explore"
    assert visited == 3


def test_unreachable_exploration_points_do_not_keep_it_exploring() -> None:
    obst = np.array([[1.0, 0.0]])
    plan = BoticelliPlanner().plan(
        inp(Pose2D(0, 0, 0), None, obst, mode="explore", exploration_points=np.array([[1.05, 0.0]]))
    )
    assert plan.reached and "unreachable" in plan.reason


def test_auto_without_a_goal_looks_for_it() -> None:
    plan = BoticelliPlanner().plan(
        inp(Pose2D(0, 0, 0), None, np.zeros((0, 2)), exploration_points=np.array([[1.0, 1.0]]))
    )
    assert not plan.reached and plan.target is not None and plan.reason == "looking for the goal"
    assert plan.target[0] > 0 and plan.target[1] > 0


def test_occupied_grid_cells_are_obstacles() -> None:
    # a wall of occupied cells at x in [1.9, 2.1], y in [-2, 2]; no obstacle points at all
    res = 0.1
    prob = np.full((60, 60), 0.5, np.float32)  # origin (-1, -3): columns x, rows y
    prob[10:50, 29:31] = 0.95
    grid = OccupancyGrid(prob, res, (-1.0, -3.0))
    occ = np.column_stack(
        [(np.nonzero(prob > 0.65)[1] + 0.5) * res - 1.0, (np.nonzero(prob > 0.65)[0] + 0.5) * res - 3.0]
    )
    pose = Pose2D(0.0, 0.0, 0.0)
    pl = BoticelliPlanner()
    for _ in range(40):
        plan = pl.plan(inp(pose, (4.0, 0.0), np.zeros((0, 2)), grid=grid))
        if plan.reached or plan.target is None:
            break
        # the robot centre keeps the radius from every occupied cell's square
        assert seg_clearance((pose.x, pose.y), plan.target, occ) >= RADIUS + res / 2
        pose = Pose2D(plan.target[0], plan.target[1], 0.0)
    assert plan.reached, plan.reason


def test_navigation_polygon_bounds_the_step() -> None:
    a = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    none = np.zeros((0, 2))

    def plan_in(d: np.ndarray) -> tuple[Plan, NavPolygon]:
        nav = NavPolygon(Pose2D(0, 0, 0), np.column_stack([d * np.cos(a), d * np.sin(a)]), none, none)
        return BoticelliPlanner().plan(inp(Pose2D(0, 0, 0), (3.0, 0.0), none, navpoly=nav)), nav

    # short all round: a short step toward the goal at +x
    plan, _ = plan_in(np.where(np.abs(a) < 0.4, 0.1, 0.12))
    assert plan.target is not None
    assert 0.04 <= math.hypot(*plan.target) <= 0.12 + 1e-9 and plan.target[0] > 0.08
    # short toward the goal, open beside it: a full step aside, inside the polygon, that ends
    # nearer the goal than the short one (a cycle costs one scan whatever its step)
    plan, nav = plan_in(np.where(np.abs(a) < 0.4, 0.1, 1.0))
    assert plan.target is not None and plan.info["inside_polygon"]
    tx, ty = plan.target
    assert math.hypot(tx, ty) == pytest.approx(0.3, abs=0.01)
    assert inside_polygon(np.array([plan.target]), nav.polygon)[0]
    assert math.hypot(3.0 - tx, ty) < 3.0 - 0.1 - 0.1
    assert inside_polygon(plan.path[1:], nav.polygon).all()  # the path shown is the one taken


def test_a_polygon_closed_toward_the_goal_gives_the_best_move_inside_it() -> None:
    # nothing seen straight ahead (the polygon ends 1 cm out at +x), room to the upper left: the
    # greedy path leaves the polygon at once, so the step is the best one that stays inside it
    a = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    d = np.where((a > 0.6) & (a < 1.6), 0.5, 0.01)
    nav = NavPolygon(
        Pose2D(0, 0, 0), np.column_stack([d * np.cos(a), d * np.sin(a)]), np.zeros((0, 2)), np.zeros((0, 2))
    )
    goal = (3.0, 0.0)
    plan = BoticelliPlanner().plan(inp(Pose2D(0, 0, 0), goal, np.zeros((0, 2)), navpoly=nav))
    assert plan.target is not None, plan.reason
    assert plan.info["inside_polygon"]
    tx, ty = plan.target
    assert 0.6 <= math.atan2(ty, tx) <= 1.6 and 0.05 <= math.hypot(tx, ty) <= 0.5
    assert math.hypot(goal[0] - tx, goal[1] - ty) < math.hypot(*goal)  # still a move toward the goal
    # a polygon closed all round still gives no move
    none = np.zeros((0, 2))
    shut = NavPolygon(Pose2D(0, 0, 0), 0.01 * np.column_stack([np.cos(a), np.sin(a)]), none, none)
    plan = BoticelliPlanner().plan(inp(Pose2D(0, 0, 0), goal, np.zeros((0, 2)), navpoly=shut))
    assert plan.target is None and plan.reason == "the polygon bounds the next move to nothing"
    assert not plan.reached and plan.blocked_toward is None  # auto: the goal stays
    # exploring, the plan names the attractor the value leads to (for the cycle to give up)
    att = np.array([[3.0, 0.0], [-3.0, 2.0]])
    plan = BoticelliPlanner().plan(
        inp(Pose2D(0, 0, 0), None, np.zeros((0, 2)), navpoly=shut, mode="explore", exploration_points=att)
    )
    assert plan.target is None and plan.blocked_toward == (3.0, 0.0), plan.reason
    # ... and near the goal, that is as close as the robot can know to be safe
    near = PlannerParams(goal_blocked_reach=0.6)
    plan = BoticelliPlanner(near).plan(inp(Pose2D(0, 0, 0), (0.5, 0.0), np.zeros((0, 2)), navpoly=shut))
    assert plan.reached and plan.reason == "goal reached (as close as the navigation polygon allows)"


def test_viewpoint_gives_a_heading_and_is_done_once_visited() -> None:
    # a feature at (1.4, 0) uncertain along y: look at it from (0.2, 0), facing +x
    feat = Feature(1.4, 0.0, ((1e-4, 0.0), (0.0, 0.1**2)), confidence=0.9, seen=2)
    expl = np.array([[-3.0, 0.0]])
    pl = BoticelliPlanner()
    none = np.zeros((0, 2))
    plan = pl.plan(inp(Pose2D(0, 0, 0), None, none, mode="explore", exploration_points=expl, features=(feat,)))
    assert plan.info["viewpoints"] == 1
    assert plan.target is not None and math.dist(plan.target, (0.2, 0.0)) < 0.1
    assert plan.heading is not None and abs(plan.heading) < 0.05
    at = Pose2D(plan.target[0], plan.target[1], 0.0)
    pl.plan(inp(at, None, none, mode="explore", exploration_points=expl, features=(feat,)))
    again = pl.plan(inp(at, None, none, mode="explore", exploration_points=expl, features=(feat,)))
    assert again.info["viewpoints"] == 0 and again.heading is None
    assert again.target is not None and again.target[0] < at.x  # off to the exploration point


def test_an_exploration_point_with_a_heading_is_faced_at_the_end_of_the_way() -> None:
    # a frontier viewpoint 0.2 m ahead, facing north (the frontier point lies north of it)
    expl, none = np.array([[0.2, 0.0], [-3.0, 0.0]]), np.zeros((0, 2))
    headings = np.array([math.pi / 2, np.nan])
    pl = BoticelliPlanner()
    plan = pl.plan(inp(Pose2D(0, 0, 0), None, none, mode="explore", exploration_points=expl,
                       exploration_headings=headings))  # fmt: skip
    assert plan.target is not None and math.dist(plan.target, (0.2, 0.0)) < 0.1
    assert plan.heading is not None and math.isclose(plan.heading, math.pi / 2)
    # far from it, a step on the way takes no heading
    far = pl.plan(inp(Pose2D(-1.6, 0, 0), None, none, mode="explore", exploration_points=expl[:1],
                      exploration_headings=headings[:1]))  # fmt: skip
    assert far.target is not None and far.target[0] < -1.0 and far.heading is None


def test_make_planner_and_params_from_config() -> None:
    p = make_planner("aln", {"gamma": 0.8, "aln": {"steps": [0.4, 0.2], "rounds": [5, 5]}, "grid": {"actions": 4}})
    assert isinstance(p, BoticelliPlanner) and p.kind == "aln" and p.name == "boticelli-aln"
    assert p.params.gamma == 0.8 and p.params.aln.steps == (0.4, 0.2) and p.params.grid.actions == 4
    assert isinstance(make_planner("grid", {}), BoticelliPlanner)
    with pytest.raises(ValueError, match=r"planning\.planner"):
        make_planner("astar", {})
    with pytest.raises(ValueError, match=r"planning\.params\.gama"):
        params_from_dict({"gama": 0.9})
    with pytest.raises(ValueError, match=r"planning\.params\.grid\.cells"):
        params_from_dict({"grid": {"cells": 3}})
    with pytest.raises(ValueError, match="gamma"):
        params_from_dict({"gamma": 1.5})


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    n_clusters=st.integers(0, 6),
    explore=st.booleans(),
    with_poly=st.booleans(),
)
def test_never_a_target_inside_an_obstacle(seed: int, n_clusters: int, explore: bool, with_poly: bool) -> None:
    rng = np.random.default_rng(seed)
    obst = [np.zeros((0, 2))]
    for _ in range(n_clusters):
        c = rng.uniform(-2.5, 2.5, 2)
        kind = rng.integers(3)
        if kind == 0:
            obst.append(ring((c[0], c[1]), rng.uniform(0.05, 0.5), 12))
        elif kind == 1:
            e = c + rng.uniform(-2, 2, 2)
            obst.append(line((c[0], c[1]), (e[0], e[1])))
        else:
            obst.append(c + rng.normal(0, 0.3, (10, 2)))
    pts = np.vstack(obst)
    # a start outside the clearance (a robot inside it is the escape case, tested elsewhere)
    for _ in range(100):
        start = rng.uniform(-2, 2, 2)
        if len(pts) == 0 or np.hypot(*(pts - start).T).min() > RADIUS + 0.01:
            break
    else:
        return
    pose = Pose2D(float(start[0]), float(start[1]), 0.0)
    nav = None
    if with_poly:
        a = np.linspace(-math.pi, math.pi, 90, endpoint=False)
        d = rng.uniform(0.0, 1.0, 90)
        nav = NavPolygon(pose, np.column_stack([start[0] + d * np.cos(a), start[1] + d * np.sin(a)]), pts, pts)
    goal = tuple(rng.uniform(-3, 3, 2))
    expl = rng.uniform(-3, 3, (5, 2))
    plan = BoticelliPlanner().plan(
        PlanInput(
            pose=pose,
            mode="explore" if explore else "auto",
            goal=(float(goal[0]), float(goal[1])),
            obstacle_points=pts,
            exploration_points=expl,
            navpoly=nav,
        )
    )
    if plan.target is None:
        return
    t = np.array(plan.target)
    assert math.dist(plan.target, (pose.x, pose.y)) <= 0.3 + 1e-9
    seg = np.linspace(start, t, 40)
    if len(pts):
        assert np.hypot(seg[:, None, 0] - pts[None, :, 0], seg[:, None, 1] - pts[None, :, 1]).min() >= RADIUS
    if nav is not None:
        from planning.rewards import points_in_polygon

        assert points_in_polygon(seg[1:], nav.polygon).all()


def test_explore_keeps_heading_for_the_attractor_it_set_off_for() -> None:
    """Two frontier points 2 m north and south; the robot sets off north, and a step later sees a
    narrow (passable) gap in a wall on the way. Re-planned from scratch it would swing back south
    (and next cycle north again); the planner keeps the attractor it set off for."""
    att = np.array([[0.0, 2.0], [0.0, -2.0]])
    wall = np.array([[x, 1.0] for x in np.arange(-1.5, 1.5, 0.05) if abs(x) > 0.3])

    def explore(y: float, obst: np.ndarray) -> PlanInput:
        return inp(Pose2D(0.0, y, 0.0), None, obst, mode="explore", exploration_points=att, max_step=0.3)

    pl = BoticelliPlanner(PlannerParams())
    first = pl.plan(explore(0.05, np.zeros((0, 2))))
    assert first.target is not None and first.target[1] > 0.3
    later = pl.plan(explore(0.35, wall))
    assert later.target is not None and later.target[1] > 0.6  # on north, toward the gap
    fresh = BoticelliPlanner(PlannerParams()).plan(explore(0.35, wall))
    assert fresh.target is not None and fresh.target[1] < 0.35  # what the commitment prevents


def test_explore_pursues_a_far_attractor_past_a_weak_one_beside_the_way() -> None:
    """The committed attractor lies beyond the 1.5 m rollout; a weak one stands beside where the
    path ends. The path still heads for the committed one, so it stays the pursued one (picked as
    nearest the path's end, the commitment moved to the weak one and the robot turned to it)."""
    far, weak = np.array([0.0, 3.0]), np.array([0.6, 1.6])
    pl = BoticelliPlanner(PlannerParams())
    first = pl.plan(inp(Pose2D(0.0, 0.0, 0.0), None, np.zeros((0, 2)), mode="explore",
                        exploration_points=far[None, :], max_step=0.3))  # fmt: skip
    assert first.info["pursued"] == pytest.approx(tuple(far))
    for y in (0.2, 0.4):
        plan = pl.plan(inp(Pose2D(0.0, y, 0.0), None, np.zeros((0, 2)), mode="explore",
                           exploration_points=np.array([far, weak]), exploration_weights=np.array([1.0, 0.3]),
                           max_step=0.3))  # fmt: skip
        assert plan.info["pursued"] == pytest.approx(tuple(far))
        assert plan.target is not None and abs(plan.target[0]) < 0.05 and plan.target[1] > y + 0.25


def test_explore_stays_inside_the_region() -> None:
    """An exploration point behind a wall whose short way round leaves the region: the fence sends
    the robot the long way, inside."""
    region = np.array([[-0.6, -1.0], [3.0, -1.0], [3.0, 3.0], [-0.6, 3.0]])
    wall = line((-0.5, 1.0), (2.5, 1.0))  # the short way north is round its west end, out of the region
    att = np.array([[0.0, 2.5]])
    pose = Pose2D(0.0, 0.0, 0.0)
    kw: dict[str, Any] = {"mode": "explore", "exploration_points": att, "max_step": 0.3}
    free = BoticelliPlanner(PlannerParams()).plan(inp(pose, None, wall, **kw))
    assert free.target is not None and free.target[0] < 0.0  # west, what the fence prevents
    fenced = BoticelliPlanner(PlannerParams()).plan(inp(pose, None, wall, region=region, **kw))
    assert fenced.target is not None and fenced.target[0] > 0.0 and np.all(fenced.path[:, 0] > -0.6)
    # outside the region (it drifted out) the robot may still drive back in
    out = BoticelliPlanner(PlannerParams()).plan(inp(Pose2D(3.3, 0.0, 0.0), None, wall, region=region, **kw))
    assert out.target is not None


def test_a_plan_that_stays_because_the_value_is_highest_here_says_so() -> None:
    # the only exploration point is where the robot stands: no move is better than none
    here = BoticelliPlanner().plan(
        inp(Pose2D(0, 0, 0), None, np.zeros((0, 2)), mode="explore", exploration_points=np.array([[0.0, 0.0]]))
    )
    assert here.target is None and not here.reached and here.best_here, here.reason
    # a move on is no such plan
    on = BoticelliPlanner().plan(
        inp(Pose2D(0, 0, 0), None, np.zeros((0, 2)), mode="explore", exploration_points=np.array([[2.0, 0.0]]))
    )
    assert on.target is not None and not on.best_here
