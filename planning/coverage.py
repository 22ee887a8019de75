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

A plain wall hides the floor behind it, but a camera method that maps edges does not see it, and
until the sonar has it the floor beyond is counted as seen: the frontier of that floor lies
outside the room, and a robot drawn to it by the planner's cones (which know only the walls near
the robot) drove at the wall (office: a third of the frontier lay behind the plain walls, and
the robot circled the room instead of leaving by the door). So the raster also keeps the walls
the sonar has found (`add_walls`: occupied at 3 LOOKs in a row, kept beyond the sonar's reach,
cleared where its beams later pass; a union of every arc ever occupied smeared 1 m blobs round
the boxes, and walls across open floor hid it from the camera); they hide the floor
from later frames, and `targets` weakens the pull of the frontier points behind them and adds a
waypoint on the way round the walls to the nearest of those.

The Boticelli method says where its evidence of the floor ended on every bearing it looked along
(`MapUpdate.floor_ends`: a plain wall shows nothing but the end of the floor at its foot); those
ends bound the floor a LOOK counts as seen like obstacles do. A B12 has no sonar, and by the camera
model alone it counted the floor up to 3 m behind the office's plain walls as seen: its frontier
lay outside the room, and the robot rarely left by the door. A bearing whose evidence gave out on
open floor is counted only as far as it went: seen again from nearer, later. The ends bound it
from the PTU axis they were measured from (`add_look`), and where several LOOKs' ends agree from
ranges well apart they mark a wall's foot (`add_ends`), a wall like the sonar's for the frontier.

A camera sees the floor only in a band in front of it (`floor_band`: a level camera at 0.5 m
nothing nearer than 1.2 m), so a robot standing on a frontier point does not see past it: the
floor just beyond stays in its blind zone (corridor, edge camera: explore ended with the floor
behind the start unseen, at 0.60). `viewpoints` puts each frontier point's attractor back from
it on the seen side, a third of the way into that band, with the heading that faces it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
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
    wall_looks: int = 3  # LOOKs in a row the sonar must find a cell occupied before it is a wall
    behind_weight: float = 0.25  # cone weight of an exploration point behind a wall the sonar found
    gain_radius: float = 1.0  # [m] `gain`: the unseen share of the floor within this of a frontier point ...
    gain_ref: float = 0.5  # ... over this is its weight (the rim of an open unseen area has about half) ...
    gain_floor: float = 0.1  # ... but at least this
    view_bearings: int = 72  # `view_gain`: the unseen floor a look all round would see, along this many bearings, ...
    view_ref: float = 1.5  # [m^2] ... over the most of any point, or at least this (~half a 1 m disc)
    waypoint_reach: float = 0.5  # [m] `targets` keeps its waypoint until the robot is this near it
    normal_radius: float = 0.8  # [m] `viewpoints`: the seen side of a frontier point, over this disc
    foot_views: int = 3  # `add_ends`: LOOKs whose floor evidence ended in a cell before it is a wall's foot ...
    foot_range_gap: float = 0.3  # [m] ... seen from ranges this far apart (as the Boticelli polygon's wall_range_gap)
    foot_spread: float = 0.1  # [m] ... an end counting in cells this near (a wall foot's ends scatter 0.2 m at 2 m)
    foot_pass: float = 0.3  # [m] ... and a bearing whose evidence went this far past a cell clears it

    def __post_init__(self) -> None:
        if not (self.resolution > 0 and self.max_range > 0 and self.bearing_bin > 0 and self.spacing > 0):
            raise ValueError("coverage: resolution, max_range, bearing_bin and spacing must be > 0")
        if not (0.0 < self.behind_weight <= 1.0 and 0.0 < self.gain_floor <= 1.0):
            raise ValueError("coverage: behind_weight and gain_floor must be in (0, 1]")
        if self.wall_looks < 1 or self.foot_views < 1:
            raise ValueError("coverage: wall_looks and foot_views must be >= 1")
        if not (self.foot_range_gap >= 0 and self.foot_pass >= 0 and self.foot_spread >= 0):
            raise ValueError("coverage: foot_range_gap, foot_spread and foot_pass must be >= 0")
        if not (self.gain_radius > 0 and self.gain_ref > 0 and self.waypoint_reach > 0 and self.normal_radius > 0):
            raise ValueError("coverage: gain_radius, gain_ref, waypoint_reach and normal_radius must be > 0")


class FloorCoverage:
    """A growing boolean raster of seen floor cells in the odometry frame."""

    def __init__(self, params: CoverageParams | None = None) -> None:
        self.params = params or CoverageParams()
        self.origin = np.zeros(2)  # world position of cell (0, 0)'s corner [m]
        self.seen = np.zeros((0, 0), bool)  # (rows = y, cols = x)
        self.walls = np.zeros((0, 0), bool)  # what hides floor and bounds the way: sonar walls | wall feet
        self._sonar = np.zeros((0, 0), bool)  # cells the sonar found occupied, same raster
        self._wall_looks = np.zeros((0, 0), np.uint8)  # LOOKs in a row that found each cell occupied
        self.tries = np.zeros((0, 0), np.uint8)  # LOOKs that saw each cell from within `add_look`'s near
        self._feet = np.zeros((0, 0), bool)  # cells where several LOOKs' floor evidence ended (`add_ends`)
        self._end_looks = np.zeros((0, 0), np.uint8)  # LOOKs whose floor evidence ended in each cell ...
        self._end_near = np.zeros((0, 0), np.float32)  # ... the nearest [m] ...
        self._end_far = np.zeros((0, 0), np.float32)  # ... and the farthest range it ended at
        self.waypoint: F64 | None = None  # the last `targets` waypoint [m], kept while it is on the way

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
        c0, r0 = np.round((cur_lo - new_lo) / res).astype(int) if rows else (0, 0)
        names = ("seen", "walls", "_sonar", "_wall_looks", "tries", "_feet", "_end_looks", "_end_near", "_end_far")
        for name in names:
            old = getattr(self, name)
            new = np.zeros((int(shape[1]), int(shape[0])), old.dtype)
            new[r0 : r0 + rows, c0 : c0 + cols] = old
            setattr(self, name, new)
        self.origin = new_lo

    def _index(self, pts: F64) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.bool_]]:
        """(rows, cols) of points (N, 2) [m], and whether each lies inside the raster."""
        rc = np.floor((np.asarray(pts, np.float64).reshape(-1, 2) - self.origin) / self.params.resolution).astype(int)
        r, c = rc[:, 1], rc[:, 0]
        return r, c, np.asarray((r >= 0) & (r < self.seen.shape[0]) & (c >= 0) & (c < self.seen.shape[1]))

    def _cells(self, pts: F64) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """(rows, cols) of the points (N, 2) [m] inside the raster."""
        r, c, ok = self._index(pts)
        return r[ok], c[ok]

    def _centres(self, rows: NDArray[np.intp], cols: NDArray[np.intp]) -> F64:
        """Cell centres (N, 2) [m]."""
        res = self.params.resolution
        return np.column_stack([self.origin[0] + (cols + 0.5) * res, self.origin[1] + (rows + 0.5) * res])

    def add_walls(self, occupied: F64, free: F64) -> None:
        """What the sonar says at a LOOK [m, (N, 2) each]: a cell with an occupied point at
        `wall_looks` LOOKs in a row is a wall (a wide beam's arc is briefly occupied beside what
        it hit), one with a free point is not; cells it says nothing of keep their state (the
        sonar grid's evidence fades, and a wall out of its reach is still there)."""
        occupied = np.asarray(occupied, np.float64).reshape(-1, 2)
        free = np.asarray(free, np.float64).reshape(-1, 2)
        both = np.vstack([occupied, free])
        if not len(both):
            return
        self._ensure(both.min(axis=0), both.max(axis=0))
        fr, fc = self._cells(free)
        self._wall_looks[fr, fc] = 0
        self._sonar[fr, fc] = False
        orr, oc = self._cells(occupied)
        looks = np.minimum(self._wall_looks[orr, oc].astype(int) + 1, 255)
        self._wall_looks[orr, oc] = looks
        self._sonar[orr, oc] |= looks >= self.params.wall_looks
        self.walls = self._sonar | self._feet

    def add_ends(self, origin: F64, ends: F64, near: float) -> None:
        """Where a LOOK's floor evidence ended on each bearing (`MapUpdate.floor_ends`, (A, 2) [m],
        from `origin`; ends within `near` [m] of it, under the robot, say nothing). A cell where
        `foot_views` LOOKs saw it end, from ranges `foot_range_gap` apart, is a wall's foot and
        counts as a wall: a plain wall, which no camera method maps, shows nothing but that end,
        and the frontier at its foot pulled a B12 at the office's walls all run (~40 % of the
        cones' weight). The floor's texture gives out at much the same range from wherever it is
        seen, so its ends do not agree. A bearing whose evidence went `foot_pass` past a cell
        clears it."""
        p, res = self.params, self.params.resolution
        o = np.asarray(origin, np.float64).reshape(2)
        ends = np.asarray(ends, np.float64).reshape(-1, 2)
        if not len(ends):
            return
        r = np.hypot(ends[:, 0] - o[0], ends[:, 1] - o[1])
        self._ensure(np.minimum(ends.min(axis=0), o), np.maximum(ends.max(axis=0), o))
        # the floor this LOOK saw past: every bearing up to `foot_pass` before its end
        n = max(2, math.ceil(float(r.max(initial=0.0)) / (0.5 * res)) + 1)
        t = np.linspace(0.0, 1.0, n)
        along = o + t[None, :, None] * (ends - o)[:, None, :]  # (A, n, 2)
        passed = (t[None, :] * r[:, None]) < (r[:, None] - p.foot_pass)
        pr, pc = self._cells(along[passed])
        self._end_looks[pr, pc], self._end_near[pr, pc], self._end_far[pr, pc] = 0, 0.0, 0.0
        self._feet[pr, pc] = False
        # one count per cell and LOOK; ends beyond the counted range do not bound its floor
        counted = (r > near) & (r <= p.max_range)
        rows, cols, _ = self._index(ends[counted])
        k = round(p.foot_spread / res)
        dr, dc = (a.ravel() for a in np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1), indexing="ij"))
        rows, cols = (rows[:, None] + dr[None]).ravel(), (cols[:, None] + dc[None]).ravel()
        rng = np.repeat(r[counted], len(dr))
        inside = (rows >= 0) & (rows < self.seen.shape[0]) & (cols >= 0) & (cols < self.seen.shape[1])
        flat = np.ravel_multi_index((rows[inside], cols[inside]), self.seen.shape)
        rng = rng[inside]
        cells = np.unique(flat)
        lo, hi = np.full(len(cells), np.inf), np.zeros(len(cells))
        pos = np.searchsorted(cells, flat)
        np.minimum.at(lo, pos, rng)
        np.maximum.at(hi, pos, rng)
        looks, near_r, far_r = (a.reshape(-1) for a in (self._end_looks, self._end_near, self._end_far))
        fresh = looks[cells] == 0
        near_r[cells] = np.where(fresh, lo, np.minimum(near_r[cells], lo))
        far_r[cells] = np.where(fresh, hi, np.maximum(far_r[cells], hi))
        looks[cells] = np.minimum(looks[cells].astype(int) + 1, 255)
        feet = self._feet.reshape(-1)
        feet[cells] |= (looks[cells] >= p.foot_views) & (far_r[cells] - near_r[cells] >= p.foot_range_gap)
        self.walls = self._sonar | self._feet

    def wall_points(self, x: float, y: float, within: float) -> F64:
        """Centres [m] of the wall cells within `within` of (x, y)."""
        pts = self._centres(*np.nonzero(self.walls))
        return pts[np.hypot(pts[:, 0] - x, pts[:, 1] - y) <= within]

    def add_look(
        self,
        views: Sequence[tuple[CameraPose, Intrinsics]],
        obstacles: F64,
        near: float,
        ends: tuple[F64, F64] | None = None,
    ) -> int:
        """`add_view` for each frame of a LOOK; the cells any of them saw from within `near` [m]
        count one more try (`tried`). Returns how many cells were new.

        `ends` = (origin (2,), ends (A, 2)) [m]: where the LOOK's floor evidence ended on each
        bearing from `origin` (`MapUpdate.floor_ends`, from the PTU axis); no floor beyond is
        seen on that bearing from there. Measured from the origin, not from each camera: a
        camera on the Boticelli arm stands 0.21 m off the axis, and the ends of bearings with no
        evidence (0.1 m from the axis) hid nothing from it (office, first LOOK in the start
        corner: 716 of 1674 cells counted seen lay behind the plain walls)."""
        if not views:
            return 0
        return self._look(views, obstacles, near, None if ends is None else _end_limit(*ends, self.params))

    def tried(self, pts: F64) -> NDArray[np.intp]:
        """How many LOOKs saw the cell of each point (N, 2) from near and no further on that ray
        (0 outside the raster)."""
        rows, cols, inside = self._index(pts)
        out = np.zeros(len(rows), np.intp)
        out[inside] = self.tries[rows[inside], cols[inside]]
        return out

    def give_up(self, pts: F64) -> None:
        """The cells of these points (N, 2) count as tried to the end."""
        rows, cols, inside = self._index(pts)
        self.tries[rows[inside], cols[inside]] = 255

    def add_view(self, pose: CameraPose, intrinsics: Intrinsics, obstacles: F64) -> int:
        """Mark the floor this frame sees (hidden behind `obstacles` and the walls); returns how
        many cells were new."""
        return self._look([(pose, intrinsics)], obstacles, -1.0, None)

    def _look(
        self,
        views: Sequence[tuple[CameraPose, Intrinsics]],
        obstacles: F64,
        near: float,
        limit: Callable[[F64], NDArray[np.bool_]] | None,
    ) -> int:
        """`add_look`. The frames of a scan stand within the arm's reach of one another, so the
        cells they may see, the LOOK's floor-end bound and the walls are found once for all of
        them (Boticelli, office: 30 frames a LOOK; the cycle's frontier update 45 -> 18 ms)."""
        p, res = self.params, self.params.resolution
        cams = np.array([np.asarray(pose.position, np.float64)[:2] for pose, _ in views])
        lo, hi = cams.min(axis=0) - p.max_range, cams.max(axis=0) + p.max_range
        self._ensure(lo, hi)
        c0, r0 = np.maximum(np.floor((lo - self.origin) / res).astype(int), 0)
        c1, r1 = np.minimum(np.ceil((hi - self.origin) / res).astype(int), self.seen.shape[::-1])
        rows, cols = np.arange(r0, r1), np.arange(c0, c1)
        rr, cc = (a.ravel() for a in np.meshgrid(rows, cols, indexing="ij"))
        pts = self._centres(rr, cc)
        if limit is not None:
            keep = limit(pts)
            rr, cc, pts = rr[keep], cc[keep], pts[keep]
        mid = (lo + hi) / 2
        # walls beyond a camera's max_range only hide floor beyond it: a superset is harmless
        walls = self.wall_points(float(mid[0]), float(mid[1]), float(np.hypot(*(hi - mid))))
        obstacles = np.asarray(obstacles, np.float64).reshape(-1, 2)
        if len(walls):
            obstacles = np.vstack([obstacles, walls])
        seen = np.zeros(len(pts), bool)
        looked = []  # per frame: the cells it saw from within `near`
        pts3 = np.column_stack([pts, np.zeros(len(pts))])
        for (pose, intr), cam in zip(views, cams, strict=True):
            d = np.hypot(pts[:, 0] - cam[0], pts[:, 1] - cam[1])
            idx = np.flatnonzero(d <= p.max_range)
            ok = _in_frame(pts3[idx], pose, intr)
            q = pts[idx]
            ok &= d[idx] < occluding_range(cam, obstacles, np.arctan2(q[:, 1] - cam[1], q[:, 0] - cam[0]), p)
            seen[idx[ok]] = True
            looked.append((cam, idx[ok & (d[idx] <= near)]))
        new = int(np.count_nonzero(~self.seen[rr[seen], cc[seen]]))
        self.seen[rr[seen], cc[seen]] = True
        # a try at a cell is a view that went no further: the floor just beyond it on the same ray
        # still unseen. What hides the floor seen past a door's side was no try of it (office,
        # Boticelli explore: the corridor's frontier, seen from the room, was given up after three
        # LOOKs 1-2 m short of the doorway, and the robot declared the office explored at 0.71).
        tried = [self._beyond_unseen(cam, rr[i], cc[i]) for cam, i in looked]
        if tried:
            cells = np.unique(np.concatenate(tried))
            if len(views) == 1:
                cells = cells[self._beyond_in_view(cells, views[0], cams[0])]
            flat = self.tries.reshape(-1)
            flat[cells] = np.minimum(flat[cells].astype(int) + 1, 255)
        return new

    def _beyond(self, cam: F64, xy: F64) -> F64:
        """The next cell's centre past each point (N, 2) on the floor ray from `cam`."""
        v = xy - cam
        return xy + 1.5 * self.params.resolution * v / np.maximum(np.hypot(v[:, 0], v[:, 1]), 1e-9)[:, None]

    def _beyond_in_view(
        self, cells: NDArray[np.intp], view: tuple[CameraPose, Intrinsics], cam: F64
    ) -> NDArray[np.bool_]:
        """Which cells (flat indices) of a one-frame LOOK have the floor just past them in the
        frame's image and range: only there can a view that went no further be a try. Where the
        image ends the view stops for the camera's sake (the focus camera's floor ends 1.3 m
        ahead: every LOOK tried the frontier it faced, and a focus robot gave the office up as
        explored at 0.57).

        Not for a PTU scan (its frames look all round; the floor past one frame's edge is in the
        next): applied to scans (by any frame's image), office Boticelli explore gave 2/4 at 0.80
        within 80 cycles on seeds 0-3 and one collision, against 3/4 without; not shown to be the
        cause, nor to help there."""
        rr, cc = np.unravel_index(cells, self.tries.shape)
        b = self._beyond(cam, self._centres(rr, cc))
        ok = _in_frame(np.column_stack([b, np.zeros(len(b))]), *view)
        return np.asarray(ok & (np.hypot(b[:, 0] - cam[0], b[:, 1] - cam[1]) <= self.params.max_range))

    def _beyond_unseen(self, cam: F64, rr: NDArray[np.intp], cc: NDArray[np.intp]) -> NDArray[np.intp]:
        """Flat indices of the cells (rr, cc) whose next cell on the ray from `cam` is unseen."""
        beyond = self._beyond(cam, self._centres(rr, cc))
        br, bc, inside = self._index(beyond)
        unseen = ~inside
        unseen[inside] = ~self.seen[br[inside], bc[inside]]
        return np.ravel_multi_index((rr[unseen], cc[unseen]), self.tries.shape)

    def frontier(self, obstacles: F64, clearance: float) -> F64:
        """Exploration points (K, 2) [m]: thinned frontier cells at least `clearance` from
        obstacles and walls."""
        p = self.params
        if not self.seen.any():
            return np.zeros((0, 2))
        seen = self.seen.astype(np.uint8)
        unseen_near = cv2.dilate(1 - seen, np.ones((3, 3), np.uint8)).astype(bool)
        if self.walls.any():
            obstacles = np.vstack(
                [np.asarray(obstacles, np.float64).reshape(-1, 2), self._centres(*np.nonzero(self.walls))]
            )
        pts = self._centres(*np.nonzero(self.seen & unseen_near))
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

    def _free(self, clearance: float, walls: NDArray[np.bool_] | None = None) -> NDArray[np.bool_]:
        """Cells at least `clearance` from every cell of `walls` (default: every wall)."""
        k = 2 * round(clearance / self.params.resolution) + 1
        src = self.walls if walls is None else walls
        near = cv2.dilate(src.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
        return ~near.astype(bool)

    def _geodesic(self, start: tuple[float, float], free: NDArray[np.bool_]) -> F64:
        """[m] length of the shortest way over `free` cells from `start` to every cell
        (octagonal steps, within 8 % of straight), inf where there is none."""
        dist = np.full(self.seen.shape, np.inf)
        rr, cc = self._cells(np.array([start]))
        if not len(rr):
            return dist
        front = np.zeros(self.seen.shape, np.uint8)
        front[rr[0], cc[0]] = 1
        reached = front.astype(bool)
        square, cross = np.ones((3, 3), np.uint8), cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
        step = 0
        while front.any():
            dist[front.astype(bool)] = step * self.params.resolution
            step += 1
            nxt = cv2.dilate(front, square if step % 2 else cross).astype(bool) & free & ~reached
            reached |= nxt
            front = nxt.astype(np.uint8)
        return dist

    def _in_sight(self, free: NDArray[np.bool_], here: F64, xy: F64) -> NDArray[np.bool_]:
        """Whether the straight line from `here` to each point (N, 2) stays on `free` cells."""
        res = self.params.resolution
        n = max(2, int(np.ceil(float(np.max(np.hypot(*(xy - here).T), initial=0.0)) / (0.5 * res))) + 1)
        t = np.linspace(0.0, 1.0, n)
        line = here[None, None, :] + t[None, :, None] * (xy - here)[:, None, :]  # (N, n, 2)
        rc = np.floor((line - self.origin) / res).astype(int)
        r = np.clip(rc[..., 1], 0, free.shape[0] - 1)
        c = np.clip(rc[..., 0], 0, free.shape[1] - 1)
        return np.asarray(free[r, c].all(axis=1))

    def gain(self, pts: F64) -> F64:
        """Cone weights (K,) in [gain_floor, 1] of exploration points (K, 2): the share of the floor
        within `gain_radius` that is unseen and no wall, over `gain_ref` (the information a look
        from there may bring: a frontier speck behind a box against the edge of an unseen room)."""
        p, res = self.params, self.params.resolution
        pts = np.asarray(pts, np.float64).reshape(-1, 2)
        if not len(pts) or not self.seen.size:
            return np.ones(len(pts))
        k = 2 * round(p.gain_radius / res) + 1
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)).astype(np.float32)
        unseen = (~self.seen & ~self.walls).astype(np.float32)
        share = cv2.filter2D(unseen, -1, disc / disc.sum(), borderType=cv2.BORDER_CONSTANT)
        rows, cols, inside = self._index(pts)
        out = np.ones(len(pts))  # outside the raster: all unseen
        out[inside] = share[rows[inside], cols[inside]]
        return np.clip(out / p.gain_ref, p.gain_floor, 1.0)

    def view_gain(self, pts: F64, obstacles: F64) -> F64:
        """Cone weights (K,) in [gain_floor, 1] of exploration points (K, 2): the unseen floor
        [m^2] a look all round from each would see, over the most of any of them (at least
        `view_ref`). Along `view_bearings` bearings out to `max_range`, each ray stops at the first
        wall cell or cell with an obstacle point (N, 2) [m] in it; every unseen cell it passes
        counts its share of the ray's wedge. `gain` rates the frontier at a plain wall's foot (the
        unseen cells behind it) over the doorway a corridor shows through, and cannot rate a
        Boticelli exploration point amid floor already seen (office, Boticelli explore, seed 4: 40
        cycles on the room's exploration points after the whole room was seen, the corridor's
        point 1.0 among them)."""
        p, res = self.params, self.params.resolution
        pts = np.asarray(pts, np.float64).reshape(-1, 2)
        if not len(pts) or not self.seen.size:
            return np.ones(len(pts))
        self._ensure(pts.min(axis=0) - p.max_range, pts.max(axis=0) + p.max_range)
        # one raster: 0 unseen floor, 1 seen, 2 what stops a view
        cell = self.seen.astype(np.uint8)
        cell[self.walls] = 2
        r, c = self._cells(np.asarray(obstacles, np.float64).reshape(-1, 2))
        cell[r, c] = 2
        b = np.linspace(-math.pi, math.pi, p.view_bearings, endpoint=False)
        rng = (np.arange(math.ceil(p.max_range / res)) + 0.5) * res
        # the rays' cells relative to the point's cell (B, S)
        dr = np.round(np.sin(b)[:, None] * rng[None, :] / res).astype(np.intp)
        dc = np.round(np.cos(b)[:, None] * rng[None, :] / res).astype(np.intp)
        r0, c0, _ = self._index(pts)
        rows = np.clip(r0[:, None, None] + dr[None], 0, cell.shape[0] - 1)
        cols = np.clip(c0[:, None, None] + dc[None], 0, cell.shape[1] - 1)
        along = cell.ravel()[rows * cell.shape[1] + cols]  # (K, B, S)
        open_ = np.logical_and.accumulate(along < 2, axis=2)
        wedge = (rng * res * 2 * math.pi / p.view_bearings).astype(np.float32)
        area = (open_ & (along == 0)).reshape(len(pts), -1).astype(np.float32) @ np.tile(wedge, len(b))
        # relative to the best: each point's share of the most any of them would show (a door onto
        # a corridor over the room's last patches), and a speck weak even when only specks are left
        return np.clip(area.astype(np.float64) / max(float(area.max()), p.view_ref), p.gain_floor, 1.0)

    def targets(
        self, pts: F64, start: tuple[float, float], clearance: float, weights: F64 | None = None
    ) -> tuple[F64, F64]:
        """Exploration points `pts` (K, 2) with weights for their cones, and a waypoint: a point
        in sight past the walls (the straight line to it keeps `clearance` from every wall) keeps
        weight 1, the others `behind_weight`; for the nearest of those that a way round the walls
        reaches, the farthest point of that way in sight is added with weight 1 (the planner knows
        only the walls near the robot, and its cones pull straight through the others). Every
        point stays: the sonar's walls are not exact enough to rule one out.

        The waypoint stays the same until the robot is within `waypoint_reach` of it or loses
        sight of it: found afresh each cycle, a step toward it made another behind-wall point the
        nearest, whose way showed a waypoint back where the robot came from (office, edges: 14
        cycles to and fro between two poses 0.27 m apart)."""
        pts = np.asarray(pts, np.float64).reshape(-1, 2)
        weights = np.ones(len(pts)) if weights is None else np.array(weights, np.float64).reshape(-1)
        kept, self.waypoint = self.waypoint, None
        # the sonar's walls only: a wall's foot, seen where the floor ended, is as patchy as the
        # floor's evidence, and a way round such walls leaked through their gaps (office, B12: the
        # corridor through the door fell to a quarter's pull and the way led at the east wall)
        if not len(pts) or not self._sonar.any():
            return pts, weights
        free = self._free(clearance, self._sonar)
        here = np.asarray(start, np.float64)
        sight = self._in_sight(free, here, pts)
        weights[~sight] *= self.params.behind_weight
        if sight.all():
            return pts, weights
        near = kept is None or math.dist(kept, here) <= self.params.waypoint_reach
        keep = not near and bool(self._in_sight(free, here, np.asarray(kept).reshape(1, 2))[0])
        self.waypoint = kept if keep else self._waypoint(pts, sight, here, free)
        if self.waypoint is not None:
            pts, weights = np.vstack([pts, self.waypoint[None, :]]), np.append(weights, 1.0)
        return pts, weights

    def _waypoint(self, pts: F64, sight: NDArray[np.bool_], here: F64, free: NDArray[np.bool_]) -> F64 | None:
        """The farthest point in sight on the way round the walls to the nearest point out of sight."""
        geo = self._geodesic((float(here[0]), float(here[1])), free)
        rows, cols, inside = self._index(pts)
        g = np.full(len(pts), np.inf)
        g[inside] = geo[rows[inside], cols[inside]]
        others = np.flatnonzero(np.isfinite(g) & ~sight)
        if not len(others):
            return None
        k = others[int(np.argmin(g[others]))]
        way = self._descend(geo, int(rows[k]), int(cols[k]))
        xy = self._centres(way[:, 0], way[:, 1])
        ok = np.flatnonzero(self._in_sight(free, here, xy))
        # the way runs from the point to the robot: the first in sight is the farthest
        return xy[ok[0]].copy() if len(ok) else None

    @staticmethod
    def _descend(geo: F64, r: int, c: int) -> NDArray[np.intp]:
        """The cells (M, 2) of the steepest way down `geo` from (r, c) to its zero."""
        way = [(r, c)]
        while geo[r, c] > 0:
            r0, r1, c0, c1 = max(r - 1, 0), min(r + 2, geo.shape[0]), max(c - 1, 0), min(c + 2, geo.shape[1])
            win = geo[r0:r1, c0:c1]
            i, j = np.unravel_index(int(np.argmin(win)), win.shape)
            if win[i, j] >= geo[r, c]:
                break
            r, c = r0 + int(i), c0 + int(j)
            way.append((r, c))
        return np.array(way, np.intp)

    def viewpoints(self, pts: F64, standoff: float, obstacles: F64, clearance: float) -> tuple[F64, F64]:
        """Where to look at each frontier point (K, 2) from, and the heading that faces it [rad].

        The viewpoint lies `standoff` [m] back from the point on its seen side (the mean direction
        of the seen cells round it), or 3/4 or 1/2 of that when the farther one is not seen floor
        `clearance` from every obstacle and wall with a clear line to the point; failing all, the
        point itself, facing its unseen side. Heading NaN where no side is seen more than another."""
        p, res = self.params, self.params.resolution
        pts = np.asarray(pts, np.float64).reshape(-1, 2)
        out, heading = pts.copy(), np.full(len(pts), np.nan)
        if not len(pts) or not self.seen.size:
            return out, heading
        k = round(p.normal_radius / res)
        off = np.arange(-k, k + 1) * res
        ox, oy = np.meshgrid(off, off)  # (rows = y, cols = x)
        disc = (ox**2 + oy**2 <= (k * res) ** 2).astype(np.float64)
        seen = np.pad(self.seen, k).astype(np.float64)
        unseen = np.pad(~self.seen & ~self.walls, k).astype(np.float64)
        walls = self._centres(*np.nonzero(self.walls))
        block = np.vstack([np.asarray(obstacles, np.float64).reshape(-1, 2), walls])
        free = self._free(clearance)
        rows, cols, inside = self._index(pts)
        for i in np.flatnonzero(inside):
            r, c = int(rows[i]) + k, int(cols[i]) + k
            w = (seen[r - k : r + k + 1, c - k : c + k + 1] - unseen[r - k : r + k + 1, c - k : c + k + 1]) * disc
            n = np.array([(w * ox).sum(), (w * oy).sum()])
            norm = float(np.hypot(*n))
            if norm < 1e-9:
                continue
            n /= norm
            heading[i] = math.atan2(-n[1], -n[0])
            for d in (standoff, 0.75 * standoff, 0.5 * standoff):
                q = pts[i] + d * n
                qr, qc, qin = self._index(q[None, :])
                if not (qin[0] and self.seen[qr[0], qc[0]]):
                    continue
                if len(block) and _min_distance(q[None, :], block)[0] < clearance:
                    continue
                if self._in_sight(free, q, pts[i][None, :])[0]:
                    out[i] = q
                    break
        return out, heading

    def seen_area(self) -> float:
        """[m^2]"""
        return float(np.count_nonzero(self.seen)) * self.params.resolution**2


def floor_band(pose: CameraPose, intrinsics: Intrinsics, max_range: float) -> tuple[float, float]:
    """[m] the nearest and farthest floor (z = 0) the frame's centre column sees, measured on
    the floor from below the camera; the far end is at most `max_range` (also for a ray at or
    above the horizon). (0, 0) if the column sees no floor."""
    v = np.linspace(0.0, intrinsics.height - 1, 49)
    rays = np.column_stack([np.zeros_like(v), (v - intrinsics.cy) / intrinsics.fy, np.ones_like(v)])
    world = rays @ np.asarray(pose.rotation, np.float64).T
    z = float(pose.position[2])
    down = world[:, 2] < -1e-9
    if z <= 0 or not down.any():
        return 0.0, 0.0
    t = -z / world[down, 2]
    d = t * np.hypot(world[down, 0], world[down, 1])
    far = max_range if not down.all() else min(float(d.max()), max_range)
    return min(float(d.min()), far), far


def _end_limit(origin: F64, ends: F64, p: CoverageParams) -> Callable[[F64], NDArray[np.bool_]]:
    """Whether points (N, 2) [m] lie nearer `origin` than the floor end on their bearing bin."""
    o = np.asarray(origin, np.float64).reshape(2)
    ends = np.asarray(ends, np.float64).reshape(-1, 2)

    def inside(pts: F64) -> NDArray[np.bool_]:
        v = pts - o
        return np.asarray(np.hypot(v[:, 0], v[:, 1]) < occluding_range(o, ends, np.arctan2(v[:, 1], v[:, 0]), p))

    return inside


def _in_frame(pts: F64, pose: CameraPose, intr: Intrinsics) -> NDArray[np.bool_]:
    """Which points (N, 3) project in front of the camera and inside its image."""
    uv, front = project(pts, pose, intr)
    u, v = uv[:, 0], uv[:, 1]
    return np.asarray(front & (u >= 0) & (u <= intr.width - 1) & (v >= 0) & (v <= intr.height - 1))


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
