"""The look-think-drive cycle.

LOOK: capture the frames the mapping methods ask for (moving the pan-tilt head if they need
several views), each with the odometry pose and head angles at capture. THINK: run the methods
and the planner in a worker thread, so the control loop never waits on vision. DRIVE: hand a
bounded move to the control loop, which executes it and may veto or shorten it from sonar, stall
and staleness. Each phase is timed; the timings go out on `state/cycle`.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import json
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.clock import Clock
from drivers.link import LinkState
from mapping.camera import CameraMount, CameraPose, Intrinsics
from mapping.goal_detect import GoalParams, GoalPrior, detect_goal
from mapping.navpoly import inside_polygon, seen_free, to_odometry
from mapping.sonar_grid import SonarGrid
from mapping.types import (
    Feature,
    HeadPose,
    Look,
    MappingMethod,
    MapUpdate,
    OccupancyGrid,
    Pose2D,
    PreparingMethod,
    View,
)
from planning.coverage import FloorCoverage, floor_band
from planning.progress import ExploreProgress
from planning.retreat import retreat_index
from planning.rewards import occupied_points, thin_points
from planning.types import Plan, PlanInput, Planner
from robotd import payloads
from robotd.bus import Bus, dumps
from robotd.config import Config
from robotd.control import CORRIDOR_MARGIN, ControlLoop, corridor_echoes
from robotd.motion import Move
from robotd.persist import StateError, StateStore

IDLE_POLL = 0.2  # [s] how often an idle cycle checks whether it has work
# [m] occupied sonar-grid cells this near the robot are obstacle points for the planner (farther,
# drift has moved them more than the grid's evidence has faded)
SONAR_OBSTACLE_RANGE = 2.0
SONAR_SPACING = 0.1  # [m] they are thinned to this (less than any clearance: no gaps)
FEATURE_OBSTACLE_CONFIDENCE = 0.5  # edge features (vertical edges = object corners) this sure are obstacles
BLOCK_SPACING = 0.05  # [m] between the points of the barrier a blocked move leaves behind
BLOCK_HALF_ANGLE = math.radians(20)  # robotd.motion.follow turns on the spot beyond this bearing
BARRIER_CYCLES = 10
CONTACT_GAP = 0.02  # [m] a contact barrier this far beyond the body's front
NO_WAY_EXPLORE = 2  # auto-mode cycles without a way to the goal before exploring for one
BOXED_GIVE_UP = 2  # explore plans in a row with no admissible move toward an attractor: it is given up
# [m] ... in explore mode with the attractors this near it: given up one by one, those behind the office's
# plain north wall held a B12 boxed in its north-west corner for 23 of 80 cycles (office explore, seeds 0-7:
# 5/8 reach 0.80 with it, 3/8 on the same command before)
BOXED_RADIUS = 1.0
# [m] ... and backs out this far along the path it drove (planning/retreat.py), its chord within
# RETREAT_TOLERANCE of that path: against a wall no move at all may be admissible
RETREAT_BACK = 0.5
RETREAT_TOLERANCE = 0.1
TRAIL_KEPT = 20  # LOOK positions the retreat may back along
WALL_CLEARANCE = 0.8  # of the radius: the ways round the sonar's walls keep this from them (cells, drift)
POLYGONS_KEPT = 200  # navigation polygons that mark where exploration points are old news
# a frontier point is given up once this many LOOKs saw it from within FRONTIER_NEAR and the floor
# beyond stayed unseen (it lies behind something the robot cannot pass or see past). Counting
# LOOKs taken within 0.6 m of it instead gave up the floor behind a forward camera's start: it
# stood beside that frontier, looking away (corridor, edges: explore ended at 0.60-0.68).
FRONTIER_GIVE_UP = 3
FRONTIER_NEAR = 2.0  # [m] of the camera (coverage max_range 3 m: the floor beyond is in range)
FRONTIER_REACH = 0.6  # [m] a plan that stays where the robot is gives up the frontier points this near
GOAL_POST_RADIUS = 0.5 * math.sqrt(2) * GoalParams().width  # [m] the goal post's footprint, a circle round its square
GOAL_SNAP = 1.0  # [m] a goal post sighted this near a commanded goal is that goal ...
# ... plus this share of the path driven since the command: the commanded point carries the odometry
# drift of that path (heading drift makes it grow faster than the path; a cluttered run's 15 m
# drifted 1.4 m)
GOAL_SNAP_PER_M = 0.1
SONAR_GOAL_SNAP = 0.3  # [m] an echo this near where the goal post's face should be is the post
LOOK_TIMEOUT = 60.0  # [s] a full 15-position PTU scan at real speeds stays well under this


def intrinsics_of(cfg: Config) -> Intrinsics:
    c = cfg.camera
    vfov = math.radians(c.vfov_deg) if c.vfov_deg else None
    return Intrinsics.from_fov(c.width, c.height, math.radians(c.hfov_deg), vfov)


def mount_of(cfg: Config) -> CameraMount:
    m = cfg.camera.mount
    return CameraMount(m.x, m.y, m.z, m.arm, math.radians(m.tilt0_deg), math.radians(m.pan0_deg))


@dataclass
class CycleRecord:
    """One completed cycle, for eval and diagnostics."""

    look: Look
    updates: dict[str, MapUpdate]
    plan: Plan | None
    truth: tuple[float, float, float] | None  # true robot pose after the cycle (simulation only)
    timings: dict[str, float] = field(default_factory=dict)
    # the true robot pose at each view's frame (simulation only; `truth` is after the DRIVE)
    view_truths: tuple[tuple[float, float, float] | None, ...] = ()


class Cycle:
    def __init__(
        self,
        cfg: Config,
        clock: Clock,
        devices: Any,
        control: ControlLoop,
        bus: Bus,
        methods: list[MappingMethod],
        planner: Planner | None,
        event: Callable[..., None],
    ) -> None:
        self.cfg = cfg
        self.clock = clock
        self.devices = devices
        self.control = control
        self.bus = bus
        self.methods = methods
        self.planner = planner
        self.event = event
        self.intrinsics = intrinsics_of(cfg)
        self.mount = mount_of(cfg)
        self.goal: tuple[float, float] | None = None
        self.goal_source = ""  # "command" (cmd/goal) or "detected" (the goal post seen in a frame)
        self.goal_sightings: list[tuple[float, float]] = []
        self.goal_commanded: tuple[float, float] | None = None  # as cmd/goal gave it (odometry frame)
        self.path_since_goal = 0.0  # [m] driven (LOOK to LOOK) since the goal was commanded
        self._last_look_xy: tuple[float, float] | None = None
        # (view, prior, sighting or None) of the goal search during the LOOK
        self._goal_early: list[tuple[View, GoalPrior | None, Any]] = []
        self.route: list[Pose2D] | None = None  # eval: visit these (odometry frame) in order
        self.route_done = asyncio.Event()
        self.on_record: Callable[[CycleRecord], None] | None = None
        self._view_truths: list[tuple[float, float, float] | None] = []  # of the LOOK's views so far
        self.obstacles = np.zeros((0, 2))
        self.exploration = np.zeros((0, 2))
        self.polygons: deque[np.ndarray] = deque(maxlen=POLYGONS_KEPT)  # navigation polygons so far (odometry)
        self.coverage = FloorCoverage()  # the floor the camera has seen: frontier = exploration points
        self.frontier = np.zeros((0, 2))
        self._gain_obstacles = np.zeros((0, 2))  # what stops a view in `coverage.view_gain` (last frontier update)
        self.progress = ExploreProgress()  # explore: dithering in place gives up what it pursues
        self._new_cells = 0  # floor cells the last LOOK saw first
        # where to look at each frontier point from and the heading that faces it (NaN: none)
        self.frontier_views, self.frontier_headings = np.zeros((0, 2)), np.zeros(0)
        self.barriers: list[tuple[int, np.ndarray]] = []  # (cycle, points) of blocked moves
        self.sonar_grid = SonarGrid()
        self.sonar_points = np.zeros((0, 2))  # obstacles of the sonar grid at the last THINK
        # (x, y, heading, ranges) of each status report since the last THINK (the loop appends)
        self._sonar_reports: deque[tuple[float, float, float, tuple[float | None, ...]]] = deque(maxlen=2000)
        base = getattr(devices, "base", None)
        if base is not None and hasattr(base, "subscribe"):
            base.subscribe(self._on_base_report)
        self._no_way = 0  # consecutive auto-mode plans with no move toward the goal
        self._boxed = 0  # consecutive explore plans with no admissible move toward the attractor they lead to
        self._trail: deque[tuple[float, float]] = deque(maxlen=TRAIL_KEPT)  # LOOK positions (odometry)
        self.latest: dict[str, MapUpdate] = {}
        self.latest_plan: Plan | None = None
        self.last_input: PlanInput | None = None  # what the planner was last given (acceptance tracks it)
        self.cycles = 0
        self._last_publish = -math.inf
        self._last_map_cycle = -math.inf
        self._warned_no_camera = False

    # --- LOOK -----------------------------------------------------------------------------------
    def head_requests(self) -> list[HeadPose]:
        if self.devices.ptu is None:
            return []
        reqs: list[HeadPose] = []
        for m in self.methods:
            reqs.extend(m.look_request())
        return reqs

    def odom_pose(self) -> Pose2D:
        st = self.devices.base.last_state
        return Pose2D(st.x, st.y, st.heading) if st is not None else Pose2D(0.0, 0.0, 0.0)

    async def capture(self) -> Any:
        cam = self.devices.camera
        capture = getattr(cam, "capture", None)
        if capture is not None:
            return await capture()
        return await cam.read(newer_than=self.clock.now())

    async def look(self) -> Look:
        pose = self.odom_pose()
        views: list[View] = []
        self._view_truths = []
        ptu = self.devices.ptu
        reqs = self.head_requests()
        # methods that integrate a scan's views while the head moves on (Boticelli: each pair's depth,
        # and optionally its ALN training); one call at a time in a worker thread, on all views so far
        early: list[PreparingMethod] = [m for m in self.methods if isinstance(m, PreparingMethod) and m.look_request()]
        goal_early = self.cfg.planning.detect_goal and len(reqs) > 2  # ... and the goal search of a scan
        self._goal_early = []
        pending: asyncio.Future[None] | None = None
        try:
            async with asyncio.timeout(LOOK_TIMEOUT * max(1.0, 1.0 / self.clock.scale)):
                if not reqs:
                    views.append(self._view(await self.capture(), *self._head_angles()))
                else:
                    for hp in reqs:
                        # stamp the frame with where the head is (the unit's step rounds the request:
                        # at stereo baselines of 2 cm a rounding of 0.05 deg is several % of depth)
                        pan, tilt = await ptu.move_to(hp.pan, hp.tilt, wait=True)
                        views.append(self._view(await self.capture(), pan, tilt))
                        if (early or goal_early) and (pending is None or pending.done()):
                            so_far = Look(views=tuple(views), pose=pose)
                            pending = asyncio.ensure_future(asyncio.to_thread(self._prepare, early, goal_early, so_far))
        finally:
            if pending is not None:  # never THINK (or LOOK again) while a method is still integrating
                await asyncio.wait([pending])
        return Look(views=tuple(views), pose=pose)

    def _prepare(self, methods: list[PreparingMethod], goal: bool, look: Look) -> None:
        """Worker thread, during a LOOK: the methods integrate the views so far (THINK redoes what
        fails), and the goal search runs on the new frames."""
        steps: list[tuple[str, Callable[[], None]]] = [(m.name, functools.partial(m.prepare, look)) for m in methods]
        if goal:
            steps.insert(0, ("goal", functools.partial(self._detect_goal_early, look)))
        for name, step in steps:
            try:
                step()
            except Exception as exc:  # a bad frame must not end the LOOK: THINK meets it again
                self.event("prepare_failed", {"method": name, "error": f"{type(exc).__name__}: {exc}"})

    def _head_angles(self) -> tuple[float, float]:
        ptu = self.devices.ptu
        if ptu is None:
            return 0.0, 0.0
        return float(ptu.state.pan), float(ptu.state.tilt)

    def _view(self, frame: Any, pan: float, tilt: float) -> View:
        self._view_truths.append(self._truth())
        intr = self.intrinsics
        h, w = frame.image.shape[:2]
        if (w, h) != (intr.width, intr.height):
            intr = intr.scaled(w, h)
        return View(frame.image, frame.t, self.odom_pose(), intr, self.mount, pan, tilt)

    # --- THINK ----------------------------------------------------------------------------------
    def think(self, look: Look, mode: str) -> tuple[dict[str, MapUpdate], Plan | None, dict[str, float]]:
        """Worker thread: methods, then accumulate points, then plan."""
        timings: dict[str, float] = {}
        updates: dict[str, MapUpdate] = {}
        for m in self.methods:
            t0 = time.perf_counter()
            views = look.views if m.look_request() else look.views[:1]
            updates[m.name] = m.think(Look(views=views, pose=look.pose))
            timings[f"think_{m.name}"] = time.perf_counter() - t0
        self._accumulate(updates)
        t0 = time.perf_counter()
        self.sonar_points = self._sonar_obstacles()
        timings["sonar"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        self._update_frontier(look, updates)
        timings["frontier"] = time.perf_counter() - t0
        if self.cfg.planning.detect_goal:
            t0 = time.perf_counter()
            self._look_for_goal(look)
            timings["goal_detect"] = time.perf_counter() - t0
        plan = None
        self._trail.append((look.pose.x, look.pose.y))
        if self.planner is not None and mode in ("auto", "explore"):
            t0 = time.perf_counter()
            planner = self.planner
            self.last_input = self._plan_input(look.pose, mode, updates)
            plan = planner.plan(self.last_input)
            if mode == "auto":
                plan = self._way_to_goal(
                    look.pose, plan, lambda: planner.plan(self._plan_input(look.pose, "explore", updates))
                )
            if mode == "explore" and plan.target is None and plan.best_here:
                # the value leads nowhere but here: the frontier points at the robot are no way on
                # (a forward camera standing on one never sees past it: corridor, edges, 100 cycles still)
                here = np.array([look.pose.x, look.pose.y])
                self.coverage.give_up(self.frontier[np.hypot(*(self.frontier - here).T) <= FRONTIER_REACH])
            if mode == "explore":
                if self._watch_boxed_in(look.pose, plan, BOXED_RADIUS):
                    plan = self._retreat(plan)
                self._watch_progress(look.pose, plan)
            timings["plan"] = time.perf_counter() - t0
        return updates, plan, timings

    def _way_to_goal(self, pose: Pose2D, plan: Plan, explore: Callable[[], Plan]) -> Plan:
        """An auto-mode plan, or, from the `NO_WAY_EXPLORE`th in a row with no move toward the goal,
        an `explore` plan that looks for a way (the goal stays)."""
        if self.goal is None or plan.reached:
            return plan
        if plan.target is not None:
            self._no_way = self._boxed = 0
            return plan
        self._no_way += 1
        if self._no_way < NO_WAY_EXPLORE:
            return plan
        alt = explore()
        # an attractor the exploring cannot move toward either is given up, as in explore mode
        # (cluttered, B12 by a partition its polygon remembered: 55 cycles still)
        self._watch_boxed_in(pose, alt)
        if alt.target is None:
            return plan
        return dataclasses.replace(alt, reason=f"no way to the goal ({plan.reason}): exploring")

    def _watch_boxed_in(self, pose: Pose2D, plan: Plan, radius: float = 0.0) -> bool:
        """The attractor the value leads to where no admissible move goes is given up at the
        `BOXED_GIVE_UP`th plan in a row that says so, with the attractors within `radius` [m] of it:
        standing still, the robot repeats the same scan and gets the same plan (office, B12 in the
        corridor by the room's wall: 34 cycles still, no attractor pursued for the progress watch to
        give up). True when it gave up."""
        if plan.blocked_toward is None:
            self._boxed = 0
            return False
        self._boxed += 1
        if self._boxed >= BOXED_GIVE_UP:
            self._boxed = 0
            q = np.array(plan.blocked_toward)
            att = np.vstack([self.exploration, self.frontier_views])
            near = att[np.hypot(*(att - q).T) <= radius] if len(att) else att
            self._give_up(np.vstack([q[None, :], near]))
            toward = [round(v, 3) for v in plan.blocked_toward]
            self.event("explore_boxed_in", {"x": round(pose.x, 3), "y": round(pose.y, 3), "toward": toward})
            return True
        return False

    def _retreat(self, plan: Plan) -> Plan:
        """A boxed-in explore plan turned into a move back along the path the robot drove, if it
        drove one (planning/retreat.py)."""
        trail = np.array(self._trail)
        k = retreat_index(trail, RETREAT_BACK, RETREAT_TOLERANCE)
        if k is None:
            return plan
        back = (float(trail[k, 0]), float(trail[k, 1]))
        # the way back is no way on: a second retreat from there goes on back, not in again (the
        # LOOK there puts the target back on the trail)
        for _ in range(len(trail) - k):
            self._trail.pop()
        self.event("explore_retreat", {"x": round(back[0], 3), "y": round(back[1], 3)})
        return dataclasses.replace(
            plan, target=back, heading=None, reason=f"{plan.reason}: backing out", blocked_toward=None
        )

    def _watch_progress(self, pose: Pose2D, plan: Plan) -> None:
        """A robot dithering in place and seeing nothing new gives up the attractors it pursued
        (planning/progress.py): a frontier point through its viewpoint, a Boticelli exploration point."""
        pursued = plan.info.get("pursued")
        stale = self.progress.add(pose.x, pose.y, self._new_cells, pursued)
        if not len(stale):
            return
        self._give_up(stale)
        self.event("explore_stalled", {"x": round(pose.x, 3), "y": round(pose.y, 3), "given_up": len(stale)})

    def _give_up(self, attractors: np.ndarray) -> None:
        """These attractors (K, 2) pull no more: a frontier point through its viewpoint, a Boticelli
        exploration point."""
        for q in attractors:
            if len(self.frontier_views):
                d = np.hypot(*(self.frontier_views - q).T)
                self.coverage.give_up(self.frontier[d < 1e-6])
            if len(self.exploration):
                self.exploration = self.exploration[np.hypot(*(self.exploration - q).T) >= 1e-6]
        self.coverage.waypoint = None

    def _update_frontier(self, look: Look, updates: dict[str, MapUpdate]) -> None:
        """Coverage of this LOOK's frames, then the frontier points still worth a visit."""
        obstacles = self.obstacles
        grid = _occupancy_grid(updates)
        if grid is not None:
            occ = occupied_points(grid.prob, grid.resolution, grid.origin, 0.65)
        else:
            # no occupancy from the method (the edge method maps corners, not the faces between
            # them): the sonar's echoes stand for the faces, which hide the floor behind them
            occ = self.sonar_grid.occupied_points(look.pose.x, look.pose.y, self.coverage.params.max_range, False)
        if len(occ):
            obstacles = np.vstack([obstacles, thin_points(occ, 0.1)])
        self._gain_obstacles = obstacles
        # what the sonar placed from near (narrow arcs, no bridged passages) is a wall until its beams pass there
        x, y = look.pose.x, look.pose.y
        self.coverage.add_walls(self.sonar_grid.occupied_points(x, y, SONAR_OBSTACLE_RANGE),
                                self.sonar_grid.free_points(x, y, SONAR_OBSTACLE_RANGE))  # fmt: skip
        frames = [(v.camera_pose(), v.intrinsics) for v in look.views]
        # the floor beyond where a method's evidence ended was not seen (a plain wall hides it)
        ends = [u.floor_ends for u in updates.values() if len(u.floor_ends)]
        ptu = to_odometry(look.pose, np.array([[self.mount.x, self.mount.y]]))[0]
        for e in ends:
            self.coverage.add_ends(ptu, e, self.cfg.robot.radius)
        bound = (ptu, np.vstack(ends)) if ends else None
        self._new_cells = self.coverage.add_look(frames, obstacles, FRONTIER_NEAR, bound)
        pts = self.coverage.frontier(obstacles, self.cfg.robot.radius)
        self.frontier = pts[self.coverage.tried(pts) < FRONTIER_GIVE_UP]
        self.frontier_views, self.frontier_headings = self.frontier, np.full(len(self.frontier), np.nan)
        standoff = _standoff(frames, self.coverage.params.max_range)
        if standoff > 0:
            self.frontier_views, self.frontier_headings = self.coverage.viewpoints(
                self.frontier, standoff, obstacles, WALL_CLEARANCE * self.cfg.robot.radius
            )

    def _on_base_report(self, st: Any) -> None:
        """Loop thread, every status report: keep the pose and ranges for the sonar grid (cheap)."""
        if st.sonar:
            # only the ranges measured for this report belong to its pose: the older ones, added
            # again at every report, smeared each echo along the robot's path (a real P2 brings 2-3
            # of its 16 discs a SIP: each range went in ~6 times, at 6 poses)
            fresh = st.sonar if st.sonar_new is None else tuple(
                r if i in st.sonar_new else None for i, r in enumerate(st.sonar))  # fmt: skip
            if any(r is not None for r in fresh):
                self._sonar_reports.append((st.x, st.y, st.heading, fresh))

    def _sonar_obstacles(self) -> np.ndarray:
        """Worker thread: the reports since the last THINK into the sonar grid, and its obstacles.

        The camera's near blind zone is the sonar's, and a plain wall (no vertical edges, no floor
        texture at its foot) may be seen by the sonar alone. The grid's wide-beam model puts an
        echo where it comes from, not on the disc's axis (which closed passages beside box corners).
        """
        base = getattr(self.devices, "base", None)
        if base is None or not base.sonar_poses:
            return np.zeros((0, 2))
        poses = base.sonar_poses
        # the goal post explains its own echoes (its arc would close the way to it, see sonar_grid)
        known = [(*self.goal, GOAL_POST_RADIUS)] if self.goal is not None else []
        self.sonar_grid.decay()
        while self._sonar_reports:
            x, y, h, ranges = self._sonar_reports.popleft()
            self.sonar_grid.add_reading(x, y, h, ranges, poses, self.cfg.robot.radius, known)
        st = base.last_state
        if st is None:
            return np.zeros((0, 2))
        return thin_points(self.sonar_grid.occupied_points(st.x, st.y, SONAR_OBSTACLE_RANGE), SONAR_SPACING)

    def _blocked_obstacles(self) -> None:
        """The sonar (or a contact) stopped the last move: what blocked it becomes a barrier for the
        next plans.

        One echo is a point the planner could aim just past (its clearance is the robot radius,
        less than the stop distance the veto keeps), so the barrier spans the bearings within
        BLOCK_HALF_ANGLE of the heading (beyond them the robot turns on the spot before it drives,
        and the veto looks again), at the nearest echo in the swept corridor. A 25 deg sonar beam
        places its echo only roughly, so a barrier lasts BARRIER_CYCLES cycles, not for good: the
        robot may try the same gap later from a better angle.
        """
        base = self.devices.base
        st = base.last_state
        if st is None or not self.control.state.move_blocked:
            return
        hits = corridor_echoes(st.sonar, base.sonar_poses, self.cfg.robot.radius + CORRIDOR_MARGIN)
        if hits:
            ahead = min(h.x for h in hits)
            half = ahead * math.tan(BLOCK_HALF_ANGLE)
        elif self.control.state.blocked_by == "stall":
            # the base ran into something (no sonar heard it: a B12, a low or thin obstacle): it
            # touches the body's front, anywhere across its width
            ahead = self.cfg.robot.radius + CONTACT_GAP
            half = self.cfg.robot.radius
        else:
            return
        n = int(2 * half / BLOCK_SPACING) + 1
        c, s = math.cos(st.heading), math.sin(st.heading)
        lat = np.linspace(-half, half, n)
        pts = np.column_stack([st.x + c * ahead - s * lat, st.y + s * ahead + c * lat])
        self.barriers.append((self.cycles, pts))
        self.event("blocked_barrier", {"ahead": round(ahead, 3), "points": n})
        self._goal_by_sonar(st.x, st.y, st.heading, ahead)

    def _goal_by_sonar(self, x: float, y: float, heading: float, ahead: float) -> None:
        """Blocked facing the goal, with the echo where the goal post's near face should be (within
        SONAR_GOAL_SNAP): the echo is the post, and its range puts the goal along the line of sight,
        which carries the odometry drift of the whole run (the lateral place is kept: a sonar places
        an echo only roughly across its beam). The planner then finds the goal reached as close as
        the sonar allows, where the drift would have kept it pushing (or stopped it short)."""
        if self.goal is None:
            return
        c, s = math.cos(heading), math.sin(heading)
        dx, dy = self.goal[0] - x, self.goal[1] - y
        fwd, lat = c * dx + s * dy, -s * dx + c * dy
        half = 0.5 * GoalParams().width
        if fwd <= 0 or abs(lat) > half + self.cfg.robot.radius or abs(fwd - half - ahead) > SONAR_GOAL_SNAP:
            return
        fwd = ahead + half
        self.goal = (x + c * fwd - s * lat, y + s * fwd + c * lat)
        self.event(
            "goal_by_sonar", {"x": round(self.goal[0], 3), "y": round(self.goal[1], 3), "range": round(ahead, 3)}
        )

    def _obstacles_now(self) -> np.ndarray:
        """Accumulated obstacle points plus the sonar grid's and the barriers of blocked moves.

        The last two are short-term memory (the grid's evidence fades, barriers expire): odometry
        drift shifts old ones, and two drifted copies of a doorway's sides close it."""
        self.barriers = [(k, p) for k, p in self.barriers if self.cycles - k < BARRIER_CYCLES]
        recent = [p for _, p in self.barriers] + ([self.sonar_points] if len(self.sonar_points) else [])
        return _dedup(np.vstack([self.obstacles, *recent]), 0.05) if recent else self.obstacles

    def set_goal(self, x: float, y: float) -> None:
        """A commanded goal (cmd/goal, odometry frame)."""
        self.goal = self.goal_commanded = (x, y)
        self.goal_source = "command"
        self.goal_sightings.clear()
        self.path_since_goal = 0.0

    def goal_snap(self) -> float:
        """[m] how far from the commanded goal a sighting of the goal post is still taken as it."""
        return GOAL_SNAP + GOAL_SNAP_PER_M * self.path_since_goal

    def _advance_path(self, pose: Pose2D) -> None:
        """Add the way from the last LOOK to this one (the same LOOK again adds nothing)."""
        xy = (pose.x, pose.y)
        if self._last_look_xy is not None:
            self.path_since_goal += math.dist(xy, self._last_look_xy)
        self._last_look_xy = xy

    def _goal_prior(self) -> GoalPrior | None:
        # a commanded goal is only sought where a sighting would count (within the snap radius):
        # a fraction of the columns and scales of the whole search
        if self.goal_source == "command" and self.goal_commanded is not None:
            return GoalPrior(*self.goal_commanded, self.goal_snap())
        return None

    @staticmethod
    def _goal_views(views: Sequence[View], scan: bool) -> Sequence[View]:
        return views[::2] if scan else views  # a PTU scan: one frame of each stereo pair

    @staticmethod
    def _search_goal(v: View, prior: GoalPrior | None) -> Any:
        return detect_goal(v.image, v.intrinsics, v.camera_pose(), prior=prior)

    def _detect_goal_early(self, look: Look) -> None:
        """Worker thread, during a PTU scan: the goal search of the frames captured so far (THINK uses it)."""
        self._advance_path(look.pose)
        prior = self._goal_prior()
        done = {id(v) for v, _, _ in self._goal_early}
        for v in self._goal_views(look.views, scan=True):
            if id(v) not in done:
                self._goal_early.append((v, prior, self._search_goal(v, prior)))

    def _look_for_goal(self, look: Look) -> None:
        """Template-match the goal post. A sighting sets the goal when none was commanded; near a
        commanded goal (within `goal_snap`) it refines it: the commanded point carries the odometry
        drift of the whole run, a sighting only the drift since it was taken."""
        self._advance_path(look.pose)
        prior = self._goal_prior()
        snap = self.goal_snap()
        # searched during the LOOK, unless a cmd/goal since then changed where to search
        early = {id(v): s for v, p, s in self._goal_early if p == prior}
        self._goal_early = []
        for v in self._goal_views(look.views, len(look.views) > 2):
            s = early[id(v)] if id(v) in early else self._search_goal(v, prior)
            if s is None:
                continue
            self.goal_sightings.append((s.x, s.y))
            if self.goal_source == "command" and self.goal_commanded is not None:
                cx, cy = self.goal_commanded
                near = [p for p in self.goal_sightings[-10:] if math.hypot(p[0] - cx, p[1] - cy) <= snap]
                if near:
                    pts = np.array(near[-5:])
                    self.goal = (float(np.median(pts[:, 0])), float(np.median(pts[:, 1])))
            elif self.goal_source != "command":
                pts = np.array(self.goal_sightings[-10:])
                first = self.goal is None
                self.goal = (float(np.median(pts[:, 0])), float(np.median(pts[:, 1])))
                self.goal_source = "detected"
                if first:
                    self.event("goal_seen", {"x": round(self.goal[0], 3), "y": round(self.goal[1], 3),
                                             "range": round(s.range, 3)})  # fmt: skip

    def _accumulate(self, updates: dict[str, MapUpdate]) -> None:
        # Obstacle and exploration points persist across cycles in odometry coordinates; an
        # exploration point that a newer polygon covers is no longer unexplored, nor is a new one
        # that an earlier polygon covers (a polygon's rim behind the robot lies where it has been:
        # taken as new, those points ringed the explored patch and held a Boticelli robot there,
        # office: 80 cycles within 1 m of the start).
        for u in updates.values():
            corners = [(f.x, f.y) for f in u.features if f.confidence >= FEATURE_OBSTACLE_CONFIDENCE]
            if corners:
                self.obstacles = _dedup(np.vstack([self.obstacles, np.array(corners)]), 0.05)
            nav = u.navpoly
            if nav is None:
                continue
            if len(self.obstacles):
                self.obstacles = self.obstacles[~seen_free(self.obstacles, nav, self.cfg.robot.radius)]
            if len(nav.obstacle_points):
                self.obstacles = _dedup(np.vstack([self.obstacles, nav.obstacle_points]), 0.05)
            if len(self.exploration):
                keep = ~inside_polygon(self.exploration, nav.polygon)
                self.exploration = self.exploration[keep]
            new = np.asarray(nav.exploration_points, np.float64).reshape(-1, 2)
            for poly in self.polygons:
                new = new[~inside_polygon(new, poly)] if len(new) else new
            if len(new):
                self.exploration = _dedup(np.vstack([self.exploration, new]), 0.1)
            self.polygons.append(np.asarray(nav.polygon, np.float64))

    def _plan_input(self, pose: Pose2D, mode: str, updates: dict[str, MapUpdate]) -> PlanInput:
        nav = next((u.navpoly for u in updates.values() if u.navpoly is not None), None)
        grid = _occupancy_grid(updates)
        feats = tuple(f for u in updates.values() for f in u.features)
        attract = np.vstack([self.exploration, self.frontier_views])
        headings = np.concatenate([np.full(len(self.exploration), np.nan), self.frontier_headings])
        if self.control.state.mode == "explore":  # not auto's search for a way to the goal
            # every point pulls by the unseen floor a look from there would show (a speck behind a
            # box, or a Boticelli exploration point amid floor the camera has seen: little)
            weights = self.coverage.view_gain(np.vstack([self.exploration, self.frontier]), self._gain_obstacles)
        else:
            # the search for a goal: a frontier point pulls by how much unseen floor lies round it.
            # The view gain here drew the focus robot into the office's doorway, 0.84-0.96 m from
            # the goal post at its 80-cycle budget, in two CI runs (session 23).
            weights = np.concatenate([np.ones(len(self.exploration)), self.coverage.gain(self.frontier)])
        region = np.array(self.cfg.planning.explore_region, dtype=np.float64).reshape(-1, 2)
        if len(region) and len(attract):
            inside = inside_polygon(attract, region)
            attract, weights, headings = attract[inside], weights[inside], headings[inside]
        # the walls the sonar found: a weaker pull through them, and a waypoint round them
        attract, weights = self.coverage.targets(attract, (pose.x, pose.y), WALL_CLEARANCE * self.cfg.robot.radius,
                                                 weights)  # fmt: skip
        headings = np.concatenate([headings, np.full(len(attract) - len(headings), np.nan)])
        return PlanInput(
            pose=pose,
            mode="auto" if mode == "auto" else "explore",
            goal=self.goal,
            obstacle_points=self._obstacles_now(),
            exploration_points=attract,
            exploration_weights=weights,
            exploration_headings=headings,
            navpoly=nav,
            grid=grid,
            features=feats,
            robot_radius=self.cfg.robot.radius,
            max_step=self.cfg.planning.step,
            blocked=self.control.state.move_blocked,
            region=region if len(region) else None,
        )

    # --- publish --------------------------------------------------------------------------------
    def publish(self, updates: dict[str, MapUpdate], plan: Plan | None, timings: dict[str, float]) -> None:
        self.bus.put_json(
            "state/cycle",
            {
                "schema": 1,
                "t": round(self.clock.now(), 4),
                "cycle": self.cycles,
                "timings_ms": {k: round(v * 1e3, 2) for k, v in timings.items()},
            },
        )
        now = self.clock.now()
        if now - self._last_publish >= self.cfg.mapping.publish_period:
            self._last_publish = now
            for name, u in updates.items():
                self._publish_update(name, u)
            if getattr(self.devices.base, "sonar_poses", None):  # a base with sonar keeps the grid
                snap = self.sonar_grid.snapshot()  # copies: the next THINK may update the grid meanwhile
                self.bus.put_heavy("map/sonar", lambda: payloads.grid_payload(self.sonar_grid.occupancy(snap)))
        if plan is not None:
            self.bus.put_json("plan", plan_payload(plan, self.goal), kept=True)

    def _publish_update(self, name: str, u: MapUpdate) -> None:
        if u.grid is not None:
            grid = u.grid

            def encode_grid() -> bytes:  # heavy-publisher thread: PNG encoding stays off the loop
                data = payloads.grid_payload(grid)
                self.bus.set_snapshot("map/grid", data)
                return data

            self.bus.put_heavy(f"map/grid/{name}", encode_grid)
        if u.features:
            self.bus.put_json(f"map/features/{name}", payloads.features(u.features), kept=True)
        if u.navpoly is not None:
            self.bus.put_json(f"map/navpoly/{name}", payloads.navpoly(u.navpoly), kept=True)
        if u.depth_points:
            pts = [[round(p.x, 3), round(p.y, 3), round(p.z, 3), round(p.evidence, 3)] for p in u.depth_points]
            body = {"schema": 1, "frame": "odom", "points": pts}
            self.bus.put_heavy(f"map/depth/{name}", functools.partial(dumps, body))

    # --- the cycle ------------------------------------------------------------------------------
    def _autonomous(self) -> bool:
        s = self.control.state
        return s.mode in ("auto", "explore") and not s.paused

    def _has_work(self) -> bool:
        if self.route is not None:
            return True
        if self.devices.camera is None or not self.methods:
            return self._autonomous()
        return self._autonomous() or self.clock.now() - self._last_map_cycle >= self.cfg.mapping.publish_period

    def _devices_ready(self) -> tuple[bool, str]:
        dev = self.devices
        if dev.base.link_state is not LinkState.READY or dev.base.last_state is None:
            return False, "base not ready"
        if dev.ptu is not None and self.head_requests() and not dev.ptu.state.initialised:
            return False, "pan-tilt unit not ready"
        cam = dev.camera
        if cam is not None and self.methods and getattr(cam.state, "value", "ok") != "ok":
            return False, "camera not ready"
        return True, ""

    async def run(self) -> None:
        failures = 0
        while True:
            ready, _ = self._devices_ready()
            if not self._has_work() or not ready:
                await self.clock.sleep(IDLE_POLL)
                continue
            try:
                await self.step()
                failures = 0
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # a failed LOOK/THINK must never take the daemon down
                failures += 1
                self.control.set_move(None)
                if failures == 1 or failures % 20 == 0:
                    self.event("cycle_error", {"error": f"{type(exc).__name__}: {exc}", "failures": failures},
                               "warning")  # fmt: skip
                await self.clock.sleep(min(10.0, 0.5 * failures))

    async def step(self) -> CycleRecord | None:
        """One LOOK-THINK-DRIVE (on a route: DRIVE to the next pose first, then LOOK there)."""
        timings: dict[str, float] = {}
        mode = "auto" if self.route is not None else self.control.state.mode
        if self.route is not None:
            if not self.route:
                self.route_done.set()
                await self.clock.sleep(IDLE_POLL)
                return None
            p = self.route.pop(0)
            t2 = time.perf_counter()
            here = self.odom_pose()
            # a leg the robot cannot finish (blocked, vetoed) goes stale instead of hanging the route
            leg = math.hypot(p.x - here.x, p.y - here.y) / 0.1 + 8.0
            await self.drive(Move(p.x, p.y, p.heading, deadline=self.clock.now() + leg,
                                  max_v=min(0.3, self.cfg.base.max_v)))  # fmt: skip
            timings["drive"] = time.perf_counter() - t2
        t0 = time.perf_counter()
        look = None
        self._blocked_obstacles()
        if self.devices.camera is not None and self.methods:
            look = await self.look()
        timings["look"] = time.perf_counter() - t0
        self._last_map_cycle = self.clock.now()
        updates: dict[str, MapUpdate] = {}
        plan: Plan | None = None
        if look is not None:
            t1 = time.perf_counter()
            updates, plan, think_t = await asyncio.to_thread(self.think, look, mode)
            timings.update(think_t)
            timings["think"] = time.perf_counter() - t1
            self.latest.update(updates)
        self.latest_plan = plan
        self.cycles += 1
        move = self._next_move(plan)
        if move is not None:
            t2 = time.perf_counter()
            await self.drive(move)
            timings["drive"] = time.perf_counter() - t2
        self.publish(updates, plan, timings)
        rec = None
        if look is not None:
            rec = CycleRecord(look, updates, plan, self._truth(), timings, tuple(self._view_truths))
            if self.on_record is not None:
                self.on_record(rec)
        if move is None and self.route is None:
            await self.clock.sleep(IDLE_POLL)  # nothing to drive: never spin
        return rec

    def _truth(self) -> tuple[float, float, float] | None:
        sim = getattr(self.devices, "sim", None)
        body = getattr(sim, "body", None)
        return (body.x, body.y, body.heading) if body is not None else None

    def _next_move(self, plan: Plan | None) -> Move | None:
        c = self.cfg
        if self.route is not None or not self._autonomous() or plan is None:
            return None
        if plan.reached:
            self.event("goal_reached" if self.control.state.mode == "auto" else "explored", {"reason": plan.reason})
            self.control.set_mode("idle", reason=plan.reason or "done")
            return None
        if plan.target is None:
            return None
        v = min(0.3, c.base.max_v)
        here = self.odom_pose()
        # stale after plan_timeout beyond the time the move should take (turn on the spot, then drive)
        bearing = math.atan2(plan.target[1] - here.y, plan.target[0] - here.x)
        expected = math.hypot(plan.target[0] - here.x, plan.target[1] - here.y) / v
        expected += abs(math.remainder(bearing - here.heading, math.tau)) / 0.5
        deadline = self.clock.now() + expected + c.control.plan_timeout
        return Move(plan.target[0], plan.target[1], plan.heading, deadline=deadline, max_v=v)

    async def drive(self, move: Move) -> None:
        if self.control.state.mode not in ("auto", "explore"):
            self.control.set_mode("auto", reason="route")
        self.control.set_move(move)
        while self.control.state.move is move:
            await self.clock.sleep(0.05)
        await self.clock.sleep(0.3)  # let the base settle before the next LOOK


def save_state(cycle: Cycle, store: StateStore) -> None:
    """Persist what the robot has learnt: the latest map of each method, accumulated points, goal."""
    arrays: dict[str, np.ndarray] = {"obstacles": cycle.obstacles, "exploration": cycle.exploration}
    doc: dict[str, Any] = {"schema": 1, "goal": list(cycle.goal) if cycle.goal else None, "methods": {}}
    for name, u in cycle.latest.items():
        entry: dict[str, Any] = {"features": payloads.features(u.features)["features"]}
        if u.grid is not None:
            arrays[f"grid_{name}"] = u.grid.prob
            entry["grid"] = {"resolution": u.grid.resolution, "origin": list(u.grid.origin)}
        if u.navpoly is not None:
            entry["navpoly"] = payloads.navpoly(u.navpoly)
        doc["methods"][name] = entry
    # one file, so a kill between two writes can never pair a document with other arrays
    arrays["doc"] = np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8)
    store.save_arrays("map", **arrays)


def load_state(cycle: Cycle, store: StateStore) -> bool:
    """Restore a saved map (see save_state); False when there is none. Raises StateError if unreadable."""
    arrays = store.load_arrays("map")
    if arrays is None or "doc" not in arrays:
        return False
    try:
        doc = json.loads(arrays["doc"].tobytes())
    except ValueError as exc:
        raise StateError(f"{store.root / 'map.npz'}: unreadable map document: {exc}") from exc
    cycle.obstacles = np.asarray(arrays.get("obstacles", np.zeros((0, 2)))).reshape(-1, 2)
    cycle.exploration = np.asarray(arrays.get("exploration", np.zeros((0, 2)))).reshape(-1, 2)
    if doc.get("goal"):
        cycle.goal = (float(doc["goal"][0]), float(doc["goal"][1]))
    for name, entry in doc.get("methods", {}).items():
        feats = [Feature(f["x"], f["y"], ((f["cov"][0][0], f["cov"][0][1]), (f["cov"][1][0], f["cov"][1][1])),
                         f["confidence"] or 0.0, int(f["seen"])) for f in entry.get("features", [])]  # fmt: skip
        grid = None
        if "grid" in entry and f"grid_{name}" in arrays:
            g = entry["grid"]
            grid = OccupancyGrid(arrays[f"grid_{name}"].astype(np.float32), float(g["resolution"]),
                                 (float(g["origin"][0]), float(g["origin"][1])))  # fmt: skip
        cycle.latest[name] = MapUpdate(grid=grid, features=feats)
    return True


def plan_payload(plan: Plan, goal: tuple[float, float] | None) -> dict[str, Any]:
    return {
        "schema": 1,
        "frame": "odom",
        "target": list(plan.target) if plan.target else None,
        "heading": plan.heading,
        "reached": plan.reached,
        "reason": plan.reason,
        "goal": list(goal) if goal else None,
        "path": np.round(plan.path, 3).tolist(),
        "info": {k: v for k, v in plan.info.items() if isinstance(v, int | float | str | bool)},
    }


def _standoff(frames: Sequence[tuple[CameraPose, Intrinsics]], max_range: float) -> float:
    """[m] how far back from a frontier point a camera that looks one way stands to see past it: a
    third into the floor band its frame sees (level edge camera 1.8 m, the focus camera 0.6 m);
    0 for a LOOK whose frames look round (a PTU scan sees round the robot wherever it stands)."""
    if not frames:
        return 0.0
    axes = np.array([pose.rotation[:, 2] for pose, _ in frames])
    yaw = np.arctan2(axes[:, 1], axes[:, 0])
    spread = np.abs(np.angle(np.exp(1j * (yaw - yaw[0]))))
    if spread.max() > math.radians(10):
        return 0.0
    near, far = floor_band(frames[0][0], frames[0][1], max_range)
    return near + (far - near) / 3


def _occupancy_grid(updates: dict[str, MapUpdate]) -> OccupancyGrid | None:
    """The first grid of this THINK that is occupancy (not the edge method's evidence)."""
    return next((u.grid for u in updates.values() if u.grid is not None and u.grid_is_occupancy), None)


def _dedup(points: np.ndarray, radius: float) -> np.ndarray:
    """Merge points closer than `radius` [m] (grid hashing keeps it O(n))."""
    if len(points) < 2:
        return points
    keys = np.floor(points / radius).astype(np.int64)
    _, idx = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(idx)]
