"""The Boticelli planner: rewards from the plan input, a value function, the greedy bounded step.

armstrong-boticelli.txt: obstacle points repel, exploration points and the goal attract (reward
cones, rewards.py); Bellman's equation is solved for the value over robot positions, either on a
raster (value_grid.py, ``kind="grid"``) or with an ALN as the paper did (value_aln.py,
``kind="aln"``), re-solved at every new robot position; the robot moves along the best action
(policy.py), a step bounded by the navigation polygon, the hard clearances and `max_step`.

What attracts: in ``auto`` with a goal, the goal; in ``explore`` (and in ``auto`` while the goal
is unknown: "until the goal is reached, the robot is required to continually look for the goal")
the exploration points that are not inside the hard limits, plus viewpoints (viewpoints.py).
Obstacles are the obstacle points and, with a grid, its occupied cells.

Departure: the navigation polygon bounds the executed step but is not a penalty in the value
function. It only reaches 1 m from the robot and what lies beyond it is unknown rather than
occupied; penalising it would shut the value inside the polygon, where a goal further away could
not pull.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from mapping.aln import ALN
from planning.policy import Admissible, PolicyParams, ValueFn, choose_target, rollout
from planning.rewards import (
    GridSpec,
    HardLimits,
    ObstacleSet,
    RewardField,
    RewardParams,
    occupied_points,
    points_in_polygon,
    thin_points,
)
from planning.types import Plan, PlanInput, Planner
from planning.value_aln import ALNValueParams, solve_aln
from planning.value_grid import GridParams, solve_grid
from planning.viewpoints import ViewpointParams, ViewTarget, viewpoints

F64 = NDArray[np.float64]
Kind = Literal["grid", "aln"]


@dataclass(frozen=True)
class PlannerParams:
    gamma: float = 0.9  # discount per metre travelled (the paper gives none)
    goal_tolerance: float = 0.3  # [m] auto mode: reached within this of the goal
    # The goal post is an obstacle, so the robot centre cannot come within goal_tolerance of a
    # goal at its centre: when the greedy path cannot get that close either, reached is also when
    # within this distance and no move gets closer.
    goal_blocked_reach: float = 0.8  # [m]
    # ... and for the sonar's case, only while the robot faced the goal within this [deg]: held by a
    # wall while heading elsewhere is no arrival (cluttered, edges seed 8: held 0.9 m from the post
    # heading 137 deg away from it, odometry believing it 0.8 m away, was "reached").
    goal_blocked_bearing_deg: float = 45.0
    # Obstacle points this close to the goal are the goal post itself: they keep their hard
    # clearance but get no repelling cone, which would cancel the goal's pull.
    goal_post_radius: float = 0.45  # [m]
    use_viewpoints: bool = True
    # Explore: the attractor the last plan headed for (nearest the end of its path) keeps this
    # weight while it lasts (an attractor within commit_match of it) and the robot is not at it
    # (commit_release). Re-planned from scratch, a robot between two attractors swung between them
    # when a step toward one showed it something that made the other look better: in the office
    # it went 0.3 m back and forth for 40 cycles (the departure from the paper's pure re-solve).
    commit_gain: float = 3.0
    commit_match: float = 0.3  # [m] frontier points move a little as the frontier grows
    commit_release: float = 0.4  # [m]
    # ... and stays the pursued one while the plan's path closes in on it by this share of its length
    commit_closing: float = 0.5
    occupied_spacing: float = 0.1  # [m] occupied grid cells thinned to this for the cones
    warm_start: bool = True  # ALN: start from the previous solve
    rewards: RewardParams = field(default_factory=RewardParams)
    grid: GridParams = field(default_factory=GridParams)
    aln: ALNValueParams = field(default_factory=ALNValueParams)
    policy: PolicyParams = field(default_factory=PolicyParams)
    viewpoints: ViewpointParams = field(default_factory=ViewpointParams)

    def __post_init__(self) -> None:
        if not 0.0 < self.gamma < 1.0:
            raise ValueError("gamma: must be in (0, 1)")
        if self.goal_tolerance <= 0:
            raise ValueError("goal_tolerance: must be > 0")


@dataclass(frozen=True)
class _Scene:
    rewards: RewardField
    limits: HardLimits
    views: list[ViewTarget]
    explore: bool
    facing: F64  # the heading to face at each attractor (a viewpoint's), NaN = any


class BoticelliPlanner:
    """`planning.types.Planner`; keeps the visited viewpoints and (ALN) the last value function."""

    def __init__(self, params: PlannerParams | None = None, kind: Kind = "grid") -> None:
        if kind not in ("grid", "aln"):
            raise ValueError(f"kind: must be 'grid' or 'aln', got {kind!r}")
        self.params = params or PlannerParams()
        self.kind: Kind = kind
        self.name = f"boticelli-{kind}"
        self._visited = np.zeros((0, 2))
        self._last_aln: ALN | None = None
        self._pursued: F64 | None = None  # explore: the attractor the last plan headed for

    # --- the scene ------------------------------------------------------------------------------
    def _scene(self, inp: PlanInput) -> _Scene:
        p = self.params
        rp = p.rewards
        obst = np.asarray(inp.obstacle_points, np.float64).reshape(-1, 2)
        sets = [ObstacleSet(obst, rp.clearance_scale * inp.robot_radius)]
        cone_pts = obst
        if inp.grid is not None:
            g = inp.grid
            occ = occupied_points(g.prob, g.resolution, g.origin, rp.occupied_threshold)
            if len(occ):
                # the robot centre keeps the radius from the whole cell square
                sets.append(ObstacleSet(occ, inp.robot_radius + g.resolution * math.sqrt(0.5)))
                cone_pts = np.vstack([obst, thin_points(occ, p.occupied_spacing)])
        polygon = None if inp.navpoly is None or len(inp.navpoly.polygon) < 3 else inp.navpoly.polygon
        explore = inp.mode == "explore" or inp.goal is None
        fence = None
        region = inp.region if explore and inp.region is not None and len(inp.region) >= 3 else None
        # a robot outside the region (started there, or drifted) may drive back in
        if region is not None and points_in_polygon(np.array([[inp.pose.x, inp.pose.y]]), region)[0]:
            fence = np.asarray(region, np.float64)
        limits = HardLimits(tuple(sets), polygon, fence)
        views: list[ViewTarget] = []
        if explore:
            expl = np.asarray(inp.exploration_points, np.float64).reshape(-1, 2)
            w_in = inp.exploration_weights
            weights = np.ones(len(expl)) if w_in is None else np.asarray(w_in, np.float64).reshape(-1)
            h_in = inp.exploration_headings
            headings = np.full(len(expl), np.nan) if h_in is None else np.asarray(h_in, np.float64).reshape(-1)
            if len(expl):
                ok = ~limits.blocked(expl, use_polygon=False)
                expl, weights, headings = expl[ok], weights[ok], headings[ok]
            if p.use_viewpoints and inp.features:
                views = viewpoints(inp.features, (inp.pose.x, inp.pose.y), p.viewpoints, self._visited)
                views = [v for v in views if not limits.blocked(np.array([[v.x, v.y]]), use_polygon=False)[0]]
            if views:
                expl = np.vstack([expl, [[v.x, v.y] for v in views]])
                weights = np.concatenate([weights, [v.weight for v in views]])
                headings = np.concatenate([headings, [v.heading for v in views]])
            weights = self._committed(expl, weights, (inp.pose.x, inp.pose.y))
            rewards = RewardField(rp, cone_pts, expl, weights, None)
            facing = headings
        else:
            gxy = np.asarray(inp.goal, np.float64)
            if len(cone_pts):
                cone_pts = cone_pts[np.hypot(*(cone_pts - gxy).T) > p.goal_post_radius]
            rewards = RewardField(rp, cone_pts, np.zeros((0, 2)), None, inp.goal)
            facing = np.zeros(0)
        return _Scene(rewards, limits, views, explore, facing)

    def _committed(self, attractors: F64, weights: F64, here: tuple[float, float]) -> F64:
        """The weights with the pursued attractor's raised, while it lasts and is not reached."""
        p, q = self.params, self._pursued
        if q is None or not len(attractors) or math.hypot(q[0] - here[0], q[1] - here[1]) <= p.commit_release:
            self._pursued = None
            return weights
        d = np.hypot(attractors[:, 0] - q[0], attractors[:, 1] - q[1])
        k = int(np.argmin(d))
        if d[k] > p.commit_match:
            self._pursued = None
            return weights
        out = weights.copy()
        out[k] *= p.commit_gain
        return out

    def _pursue(self, scene: _Scene, path: F64) -> None:
        """Explore: remember the attractor the path the robot sets off on heads for: the committed
        one while the path closes in on it, else the one nearest the path's end.

        The rollout is 1.5 m long; an attractor farther than that is rarely the one nearest the end,
        and picking the nearest alone moved the commitment to whatever stood beside the way (office,
        edges: 18 of 84 LOOKs switched while the committed attractor was still there)."""
        att, q = scene.rewards.attractors, self._pursued
        if not scene.explore or not len(att) or not len(path):
            self._pursued = None
            return
        mark = path[-1]
        if q is not None and len(path) >= 2:
            length = float(np.hypot(*np.diff(path, axis=0).T).sum())
            if math.dist(path[0], q) - math.dist(path[-1], q) >= self.params.commit_closing * length:
                mark = q  # the committed one as it stands now (it may have moved a little)
        self._pursued = _nearest(att, mark).copy()

    def _box(self, inp: PlanInput, scene: _Scene) -> GridSpec:
        """The known area: robot, goal, attractors and obstacles plus a margin; the resolution
        coarsens so that a side has at most max_cells cells."""
        gp = self.params.grid
        pts = [np.array([[inp.pose.x, inp.pose.y]]), scene.rewards.attractors]
        pts += [s.points for s in scene.limits.obstacles]
        if scene.rewards.goal is not None:
            pts.append(np.array([scene.rewards.goal]))
        allp = np.vstack(pts)
        lo = allp.min(axis=0) - gp.margin
        hi = allp.max(axis=0) + gp.margin
        mid, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, gp.min_extent / 2)
        lo, hi = mid - half, mid + half
        res = max(gp.resolution, float((hi - lo).max()) / gp.max_cells)
        lo = np.floor(lo / res) * res  # snapped, so a still robot keeps the same raster
        shape = np.minimum(np.ceil((hi - lo) / res - 1e-9).astype(int), gp.max_cells)
        return GridSpec((float(lo[0]), float(lo[1])), res, (int(shape[1]), int(shape[0])))

    # --- the plan -------------------------------------------------------------------------------
    def plan(self, inp: PlanInput) -> Plan:
        t0 = time.perf_counter()
        p = self.params
        here = np.array([inp.pose.x, inp.pose.y])
        scene = self._scene(inp)
        info: dict[str, Any] = {"kind": self.kind, "explore": scene.explore}
        # viewpoints the robot stands at now are done
        for v in scene.views:
            if math.hypot(v.x - here[0], v.y - here[1]) < p.viewpoints.reach:
                self._visited = np.vstack([self._visited, [[v.x, v.y]]])
        goal = inp.goal
        if not scene.explore and goal is not None:
            d_goal = math.hypot(goal[0] - here[0], goal[1] - here[1])
            info["goal_distance"] = d_goal
            if d_goal <= p.goal_tolerance:
                return self._done(t0, info, "goal reached")
            facing = abs(math.remainder(math.atan2(goal[1] - here[1], goal[0] - here[0]) - inp.pose.heading, math.tau))
            if inp.blocked and d_goal <= p.goal_blocked_reach and facing <= math.radians(p.goal_blocked_bearing_deg):
                # the sonar will not let the robot nearer (the post, or walls beside it)
                return self._done(t0, info, "goal reached (as close as the sonar allows)")
        exploration_left = len(scene.rewards.attractors) - len(scene.views)
        if scene.explore and exploration_left == 0:
            reason = (
                "nothing left to explore"
                if len(inp.exploration_points) == 0
                else ("only unreachable exploration points left")
            )
            return self._done(t0, info, reason)
        spec = self._box(inp, scene)
        t1 = time.perf_counter()
        value: ValueFn
        if self.kind == "grid":
            blocked = scene.limits.raster(spec)
            R = scene.rewards.raster(spec) + np.where(blocked, p.rewards.collision, 0.0)
            t2 = time.perf_counter()
            sol = solve_grid(spec, R, p.grid, p.gamma, ~blocked)
            value = sol
            info.update(
                cells=spec.shape[0] * spec.shape[1],
                resolution=spec.resolution,
                sweeps=sol.total_sweeps,
                fine_sweeps=sol.sweeps,
                converged=sol.converged,
            )
        else:
            t2 = t1
            warm = self._last_aln if p.warm_start else None
            asol = solve_aln(scene.rewards, scene.limits, spec.extent, (inp.pose.x, inp.pose.y), p.aln, p.gamma, warm)
            self._last_aln = asol.aln
            value = asol
            info.update(rounds=asol.rounds, leaves=asol.aln.n_leaves, samples=asol.n_samples, converged=asol.converged)
        t3 = time.perf_counter()

        def reward(xy: F64) -> F64:
            return scene.rewards.evaluate(xy)

        adm_path = Admissible(scene.limits, (float(here[0]), float(here[1])), p.policy.check_spacing, False)
        adm_step = Admissible(scene.limits, (float(here[0]), float(here[1])), p.policy.check_spacing, True)
        stop = None
        if goal is not None and not scene.explore:
            gx, gy, tol = goal[0], goal[1], p.goal_tolerance

            def stop(q: F64) -> bool:
                return math.hypot(q[0] - gx, q[1] - gy) <= tol

        path = rollout(value, reward, adm_path, here, p.policy, p.gamma, stop)
        target = choose_target(path, adm_step, inp.max_step, p.policy.min_target)
        inside = False
        if len(path) >= 2 and scene.limits.polygon is not None and not _full_step(target, here, inp.max_step):
            # the way the value leads leaves the navigation polygon before a full step (an unseen
            # plain wall cuts it short there): the best move among those that stay inside it, as the
            # paper's policy takes only the actions applicable in the navigable area, when it ends
            # where the value is higher. A cycle costs the same scan however short its step: the
            # short step to the polygon's edge made a third of the moves 0.1 m long (cluttered goal,
            # by the partition), and standing still would only repeat the scan; from a step aside
            # the camera sees the way from a new angle.
            inner = rollout(value, reward, adm_step, here, p.policy, p.gamma, stop)
            alt = choose_target(inner, adm_step, inp.max_step, p.policy.min_target)
            if alt is not None and (target is None or _better(value, alt, target)):
                path, target, inside = inner, alt, True
        self._pursue(scene, path if target is not None else np.zeros((0, 2)))
        if self._pursued is not None:
            info["pursued"] = (float(self._pursued[0]), float(self._pursued[1]))
        t4 = time.perf_counter()
        v_here = float(value(here[None, :])[0])
        info.update(
            value_at_robot=v_here,
            t_rewards=t2 - t1,
            t_solve=t3 - t2,
            t_policy=t4 - t3,
            t_total=t4 - t0,
            obstacle_points=len(inp.obstacle_points),
            attractors=len(scene.rewards.attractors),
            viewpoints=len(scene.views),
        )
        if goal is not None and not scene.explore and self._goal_blocked_reached(path, goal, target):
            return Plan(None, None, True, "goal reached (as close as the obstacles allow)", path, info)
        if target is None:
            if (
                goal is not None
                and not scene.explore
                and scene.limits.polygon is not None
                and len(path) >= 2
                and math.hypot(goal[0] - here[0], goal[1] - here[1]) <= p.goal_blocked_reach
            ):
                # the polygon is all a camera-only robot knows to be free, and it allows no move
                # nearer: as close as the robot can be sure of (the sonar's and obstacles' cases above)
                return Plan(None, None, True, "goal reached (as close as the navigation polygon allows)", path, info)
            why, best_here, toward = "no admissible move", False, None
            att = scene.rewards.attractors
            if len(path) >= 2:
                why = "the polygon bounds the next move to nothing"
                if scene.explore and len(att):
                    near = _nearest(att, path[-1])
                    toward = (float(near[0]), float(near[1]))
            elif not scene.limits.blocked(here[None, :], use_polygon=False)[0]:
                why, best_here = "staying is best (value maximum)", True
            return Plan(None, None, False, why, path, info, best_here=best_here, blocked_toward=toward)
        heading = None
        if np.isfinite(scene.facing).any():
            # a viewpoint (a feature's, a frontier point's) the move ends at: face what it looks at
            att = scene.rewards.attractors
            d = np.hypot(att[:, 0] - target[0], att[:, 1] - target[1])
            d[~np.isfinite(scene.facing)] = np.inf
            k = int(np.argmin(d))
            if d[k] < p.viewpoints.reach:
                heading = float(scene.facing[k])
        reason = "exploring" if scene.explore else "toward the goal"
        if scene.explore and inp.mode == "auto":
            reason = "looking for the goal"
        info["step"] = float(np.hypot(*(target - here)))
        info["inside_polygon"] = inside
        return Plan((float(target[0]), float(target[1])), heading, False, reason, path, info)

    def _goal_blocked_reached(self, path: F64, goal: tuple[float, float], target: F64 | None) -> bool:
        """Near the goal, the greedy path from here never gets within goal_tolerance of it (its
        post is an obstacle), and the next move gets no closer."""
        p = self.params
        d_path = np.hypot(path[:, 0] - goal[0], path[:, 1] - goal[1])
        if d_path[0] > p.goal_blocked_reach or d_path.min() <= p.goal_tolerance:
            return False
        return target is None or math.hypot(goal[0] - target[0], goal[1] - target[1]) > d_path[0] - 0.02

    def _done(self, t0: float, info: dict[str, Any], reason: str) -> Plan:
        info["t_total"] = time.perf_counter() - t0
        return Plan(None, None, True, reason, np.zeros((0, 2)), info)


# --- construction from config -------------------------------------------------------------------

_SECTIONS: dict[str, type] = {
    "rewards": RewardParams,
    "grid": GridParams,
    "aln": ALNValueParams,
    "policy": PolicyParams,
    "viewpoints": ViewpointParams,
}


def params_from_dict(d: dict[str, Any]) -> PlannerParams:
    """PlannerParams from a nested dict (config `planning.params`); unknown keys raise ValueError."""
    top = {f.name for f in dataclasses.fields(PlannerParams)}
    kw: dict[str, Any] = {}
    for k, v in d.items():
        if k not in top:
            raise ValueError(f"planning.params.{k}: unknown key (known: {', '.join(sorted(top))})")
        if k in _SECTIONS:
            if not isinstance(v, dict):
                raise ValueError(f"planning.params.{k}: must be a mapping")
            cls = _SECTIONS[k]
            names = {f.name for f in dataclasses.fields(cls)}
            bad = sorted(set(v) - names)
            if bad:
                raise ValueError(f"planning.params.{k}.{bad[0]}: unknown key (known: {', '.join(sorted(names))})")
            kw[k] = cls(**{n: tuple(x) if isinstance(x, list) else x for n, x in v.items()})
        else:
            kw[k] = v
    return PlannerParams(**kw)


def make_planner(name: str, params: dict[str, Any] | None = None) -> Planner:
    """The planner for config `planning.planner: grid|aln` with `planning.params`."""
    if name not in ("grid", "aln"):
        raise ValueError(f"planning.planner: must be 'grid' or 'aln', got {name!r}")
    kind: Kind = "grid" if name == "grid" else "aln"
    return BoticelliPlanner(params_from_dict(params or {}), kind)


def _full_step(target: F64 | None, here: F64, max_step: float) -> bool:
    return target is not None and float(np.hypot(*(target - here))) >= max_step - 1e-6


def _better(value: ValueFn, a: F64, b: F64) -> bool:
    """The value is higher at `a` than at `b`."""
    v = value(np.array([a, b]))
    return bool(v[0] > v[1])


def _nearest(points: F64, xy: F64) -> F64:
    """The point (of (K, 2), K >= 1) nearest `xy`."""
    return points[int(np.argmin(np.hypot(points[:, 0] - xy[0], points[:, 1] - xy[1])))]
