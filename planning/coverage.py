"""What floor the robot has looked at, and the frontier of it: exploration points for any method.

The Boticelli method gives exploration points from its navigation polygon; the focus and edge
methods give none. So the cycle keeps a coarse raster (odometry frame) of the floor its camera has
seen, by the camera model alone: a floor cell is seen when its centre projects into a frame, lies
within `max_range` of the camera and no known obstacle (obstacle points, occupied grid cells) lies
nearer on the same bearing. The frontier is the seen cells next to unseen ones; thinned, away from
obstacles, they are exploration points, and explore mode ends when no reachable one is left.

This is bookkeeping for exploration, not a map: "seen" does not mean "free" (a method's grid and
obstacle points say what is in the way), which is why a frontier point still has to pass the
planner's hard limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from mapping.camera import CameraPose, Intrinsics, project

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class CoverageParams:
    resolution: float = 0.1  # [m] cell size
    max_range: float = 3.0  # [m] floor further from the camera than this is not counted as seen
    bearing_bin: float = math.radians(2.0)  # occlusion by known obstacles, per bearing bin
    spacing: float = 0.4  # [m] frontier points are thinned to one per cell of this size
    min_frontier: int = 3  # frontier cells a thinning cell needs to give a point (ignores specks)

    def __post_init__(self) -> None:
        if not (self.resolution > 0 and self.max_range > 0 and self.bearing_bin > 0 and self.spacing > 0):
            raise ValueError("coverage: resolution, max_range, bearing_bin and spacing must be > 0")


class FloorCoverage:
    """A growing boolean raster of seen floor cells in the odometry frame."""

    def __init__(self, params: CoverageParams | None = None) -> None:
        self.params = params or CoverageParams()
        self.origin = np.zeros(2)  # world position of cell (0, 0)'s corner [m]
        self.seen = np.zeros((0, 0), bool)  # (rows = y, cols = x)

    def _ensure(self, lo: F64, hi: F64) -> None:
        """Grow the raster (with a margin) to cover [lo, hi]."""
        res = self.params.resolution
        rows, cols = self.seen.shape
        cur_lo, cur_hi = self.origin, self.origin + np.array([cols, rows]) * res
        if rows and np.all(lo >= cur_lo) and np.all(hi <= cur_hi):
            return
        margin = 2.0 * self.params.max_range
        new_lo = np.floor((np.minimum(lo, cur_lo if rows else lo) - margin) / res) * res
        new_hi = np.maximum(hi, cur_hi if rows else hi) + margin
        shape = np.ceil((new_hi - new_lo) / res).astype(int)
        grown = np.zeros((int(shape[1]), int(shape[0])), bool)
        if rows:
            c0, r0 = np.round((cur_lo - new_lo) / res).astype(int)
            grown[r0 : r0 + rows, c0 : c0 + cols] = self.seen
        self.origin, self.seen = new_lo, grown

    def add_view(self, pose: CameraPose, intrinsics: Intrinsics, obstacles: F64) -> int:
        """Mark the floor this frame sees; returns how many cells were new."""
        p, res = self.params, self.params.resolution
        cam = np.asarray(pose.position, np.float64)
        lo, hi = cam[:2] - p.max_range, cam[:2] + p.max_range
        self._ensure(lo, hi)
        c0, r0 = np.floor((lo - self.origin) / res).astype(int)
        n = math.ceil(2 * p.max_range / res) + 1
        cols, rows = np.arange(c0, c0 + n), np.arange(r0, r0 + n)
        gx, gy = np.meshgrid(self.origin[0] + (cols + 0.5) * res, self.origin[1] + (rows + 0.5) * res)
        pts = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
        d = np.hypot(pts[:, 0] - cam[0], pts[:, 1] - cam[1])
        uv, front = project(pts, pose, intrinsics)
        ok = front & (d <= p.max_range)
        u, v = uv[:, 0], uv[:, 1]
        ok &= (u >= 0) & (u <= intrinsics.width - 1) & (v >= 0) & (v <= intrinsics.height - 1)
        ok &= d < occluding_range(cam[:2], obstacles, np.arctan2(pts[:, 1] - cam[1], pts[:, 0] - cam[0]), p)
        rr, cc = np.meshgrid(rows, cols, indexing="ij")
        rr, cc = rr.ravel()[ok], cc.ravel()[ok]
        inside = (rr >= 0) & (rr < self.seen.shape[0]) & (cc >= 0) & (cc < self.seen.shape[1])
        rr, cc = rr[inside], cc[inside]
        new = int(np.count_nonzero(~self.seen[rr, cc]))
        self.seen[rr, cc] = True
        return new

    def frontier(self, obstacles: F64, clearance: float) -> F64:
        """Exploration points (K, 2) [m]: thinned frontier cells at least `clearance` from obstacles."""
        p, res = self.params, self.params.resolution
        if not self.seen.any():
            return np.zeros((0, 2))
        seen = self.seen.astype(np.uint8)
        unseen_near = cv2.dilate(1 - seen, np.ones((3, 3), np.uint8)).astype(bool)
        r, c = np.nonzero(self.seen & unseen_near)
        pts = np.column_stack([self.origin[0] + (c + 0.5) * res, self.origin[1] + (r + 0.5) * res])
        if len(obstacles) and len(pts):
            pts = pts[_min_distance(pts, obstacles) >= clearance]
        if not len(pts):
            return pts
        keys = np.floor(pts / p.spacing).astype(np.int64)
        uniq, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        inv = inv.ravel()
        sums = np.zeros((len(uniq), 2))
        np.add.at(sums, inv, pts)
        centres = sums / counts[:, None]
        return np.asarray(centres[counts >= p.min_frontier])

    def seen_area(self) -> float:
        """[m^2]"""
        return float(np.count_nonzero(self.seen)) * self.params.resolution**2


def occluding_range(cam: F64, obstacles: F64, bearings: F64, p: CoverageParams) -> F64:
    """Per query bearing, the distance to the nearest known obstacle in its bearing bin (inf if none)."""
    out = np.full(len(bearings), np.inf)
    if not len(obstacles):
        return out
    v = obstacles - cam
    d = np.hypot(v[:, 0], v[:, 1])
    nb = math.ceil(2 * math.pi / p.bearing_bin)
    ob = ((np.arctan2(v[:, 1], v[:, 0]) + math.pi) / p.bearing_bin).astype(int) % nb
    nearest = np.full(nb, np.inf)
    np.minimum.at(nearest, ob, d)
    qb = ((bearings + math.pi) / p.bearing_bin).astype(int) % nb
    return np.asarray(nearest[qb])


def _min_distance(pts: F64, others: F64, chunk: int = 2048) -> F64:
    out = np.empty(len(pts))
    for i in range(0, len(pts), chunk):
        d = pts[i : i + chunk, None, :] - others[None, :, :]
        out[i : i + chunk] = np.sqrt((d**2).sum(axis=2)).min(axis=1)
    return out
