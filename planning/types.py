"""What the look-think-drive cycle gives a planner and what it gets back (odometry frame, SI)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from mapping.types import Feature, NavPolygon, OccupancyGrid, Pose2D


@dataclass(frozen=True)
class PlanInput:
    pose: Pose2D  # robot pose now
    mode: Literal["auto", "explore"]
    goal: tuple[float, float] | None  # [m]
    obstacle_points: NDArray[np.float64]  # (K, 2) accumulated across cycles [m]
    exploration_points: NDArray[np.float64]  # (M, 2) accumulated, still unexplored [m]
    exploration_weights: NDArray[np.float64] | None = None  # (M,) their cones' weights (0..1], None = 1
    # (M,) the heading to face at each exploration point [rad] (a frontier viewpoint), NaN = any; None = all any
    exploration_headings: NDArray[np.float64] | None = None
    navpoly: NavPolygon | None = None  # the latest navigable area, if a method gives one
    grid: OccupancyGrid | None = None  # the latest (fused) occupancy grid, if any
    features: tuple[Feature, ...] = ()
    robot_radius: float = 0.26
    max_step: float = 0.3  # [m] longest move of one DRIVE
    blocked: bool = False  # the last move ended because the sonar held the robot still
    # explore: the robot centre stays inside this polygon (M, 2) [m] (planning.explore_region)
    region: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class Plan:
    target: tuple[float, float] | None  # where to go next [m]; None = stay
    heading: float | None = None  # face this at the end [rad], e.g. toward a viewpoint
    reached: bool = False  # the goal is reached (auto) or nothing is left to explore (explore)
    reason: str = ""
    path: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))  # greedy rollout [m]
    info: dict[str, Any] = field(default_factory=dict)  # planner diagnostics (timings, value range...)
    best_here: bool = False  # no move because the value is highest where the robot stands
    # explore, no move: the attractor the value leads to, which no admissible move goes toward [m]
    blocked_toward: tuple[float, float] | None = None


class Planner(Protocol):
    name: str

    def plan(self, inp: PlanInput) -> Plan:
        """Choose the next bounded move (runs in a worker thread: pure computation)."""
        ...
