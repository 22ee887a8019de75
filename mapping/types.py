"""Values passed between the daemon, `robotd eval` and the mapping methods.

A method receives a `Look` (the frames of one LOOK phase with the odometry pose and head angles
of each) and returns a `MapUpdate`. Everything is in the odometry frame (metres, radians); eval
and the daemon map it into the world frame with the start pose. Methods never see ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from mapping.camera import CameraMount, CameraPose, Intrinsics, camera_pose


@dataclass(frozen=True, slots=True)
class Pose2D:
    """Robot pose [m, m, rad] (odometry frame unless said otherwise)."""

    x: float
    y: float
    heading: float


@dataclass(frozen=True, slots=True)
class View:
    """One camera frame with where it was taken from (by odometry) and the head angles."""

    image: NDArray[np.uint8]  # BGR, H x W x 3
    t: float  # capture time [s]
    pose: Pose2D  # robot odometry pose at capture
    intrinsics: Intrinsics  # for `image`'s size
    mount: CameraMount
    pan: float = 0.0  # [rad]
    tilt: float = 0.0  # [rad]

    def camera_pose(self) -> CameraPose:
        """Camera pose in the odometry frame."""
        return camera_pose(self.pose.x, self.pose.y, self.pose.heading, self.mount, self.pan, self.tilt)


@dataclass(frozen=True, slots=True)
class Look:
    """Everything one LOOK phase captured."""

    views: tuple[View, ...]
    pose: Pose2D  # robot odometry pose at the start of the look


@dataclass(frozen=True, slots=True)
class HeadPose:
    """A pan-tilt position [rad] a method asks for during its LOOK."""

    pan: float
    tilt: float


@dataclass(frozen=True, slots=True)
class OccupancyGrid:
    """Probability of occupancy per cell; 0.5 = unknown. Row 0 is the lowest y."""

    prob: NDArray[np.float32]  # (rows, cols)
    resolution: float  # cell size [m]
    origin: tuple[float, float]  # (x, y) of the lower-left corner of cell (0, 0) [m]

    def cell_centres(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """x and y [m] of every cell centre, each (rows, cols)."""
        rows, cols = self.prob.shape
        xs = self.origin[0] + (np.arange(cols) + 0.5) * self.resolution
        ys = self.origin[1] + (np.arange(rows) + 0.5) * self.resolution
        return np.meshgrid(xs, ys)


@dataclass(frozen=True, slots=True)
class Feature:
    """A world feature (vertical edge) as a Gaussian: mean [m], covariance [m^2]."""

    x: float
    y: float
    cov: tuple[tuple[float, float], tuple[float, float]]
    confidence: float  # 0..1
    seen: int  # times observed
    colour: tuple[float, ...] = ()


@dataclass(frozen=True, slots=True)
class NavPolygon:
    """Navigable area around a pose: polygon vertices, obstacle and exploration points [m].

    `polygon` is where the robot centre may go (in a straight line from `pose`): already shrunk
    by the robot radius. `obstacle_points` are the obstacles' true positions (not shrunk): a
    planner keeps its own clearance from them without counting the radius twice.
    `exploration_points` lie where the polygon reaches its cap, never where the space is unknown.
    Nearer than `unseen_within` to the pose the camera saw nothing (its blind zone): the polygon
    there is assumed free, not seen free.
    """

    pose: Pose2D
    polygon: NDArray[np.float64]  # (N, 2)
    obstacle_points: NDArray[np.float64]  # (K, 2)
    exploration_points: NDArray[np.float64]  # (M, 2)
    unseen_within: float = 0.0  # [m]


@dataclass(frozen=True, slots=True)
class DepthPoint:
    x: float
    y: float
    z: float
    evidence: float


@dataclass
class MapUpdate:
    """A method's output after one THINK. Unused parts stay empty."""

    grid: OccupancyGrid | None = None
    # False: the grid is evidence for display and eval (the edge method's votes, with ghost streaks
    # along the rays), not occupancy a planner may treat as obstacles.
    grid_is_occupancy: bool = True
    features: list[Feature] = field(default_factory=list)
    depth_points: list[DepthPoint] = field(default_factory=list)
    navpoly: NavPolygon | None = None
    # Where this scan's evidence ended on each bearing it looked along (odometry frame, (K, 2)): the
    # camera saw no floor beyond there, whatever the camera model says (a plain wall shows nothing
    # but the end of the floor at its foot). Bounds the floor the cycle counts as seen; empty = none.
    floor_ends: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    metrics: dict[str, Any] = field(default_factory=dict)  # the method's own diagnostics
    timings: dict[str, float] = field(default_factory=dict)  # [s] per stage


class MappingMethod(Protocol):
    """A mapping method as the daemon and `robotd eval` drive it."""

    name: str

    def look_request(self) -> list[HeadPose]:
        """Head poses to capture in the next LOOK, in order; [] = one frame where the head is."""
        ...

    def think(self, look: Look) -> MapUpdate:
        """Integrate one LOOK (runs in a worker thread: no I/O, no asyncio)."""
        ...


@runtime_checkable
class PreparingMethod(Protocol):
    """A method that can begin a LOOK's work while the head is still moving (optional)."""

    name: str

    def prepare(self, look: Look) -> None:
        """Integrate the views captured so far (worker thread, between captures). `think` on the
        whole LOOK must give the same result whether or not, and however often, this ran."""
        ...
