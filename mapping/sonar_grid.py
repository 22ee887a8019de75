"""Sonar occupancy grid: the wide-beam inverse model of Moravec and Elfes, in log-odds.

A Polaroid ranger reports the nearest echo anywhere in its ~25 deg beam, so one reading says
"free floor closer than r over the whole cone" and "something at r, somewhere on the arc", not
"an obstacle on the axis". Readings from several places narrow the arc down to where the
obstacle is: the arc cells in front of a wall are free in the beams of later readings, the wall's
own cells stay on every arc. Placing the echo on the axis instead closed passages beside box
corners (an oblique beam's echo comes from the corner, off its axis).

An echo that a known object explains (the goal post, at a known place: its near side in the beam
at the echo's range) puts no occupied arc: approaching the goal, the post sits at the edge of a
side disc's beam, and cells between the post and a wall beside it stay at its range on every
reading, so the arc would close the way to the goal. The free cone is kept.

An arc is as wide as the beam at its range (0.44 m per metre): two objects at about the same
range in one beam (a box corner and a cabinet beside a passage) put a false arc across the gap
between them. So a cell is an obstacle only once an arc placed it from within `trusted_range`,
where arcs are narrow; a cell only ever hit from farther is kept as evidence, not an obstacle.
The test is on where a cell was seen from, not on where the robot is now: with a cut at a
distance from the robot instead, such a cell came and went as the robot stepped back and forth
across the cut, and the planner with it (an explore run in the office swung between two
positions for 30 cycles).

The grid is a window of fixed size in the odometry frame that moves with the robot. Evidence
decays by `decay` per cycle: odometry drift shifts old evidence, and two drifted copies of a
doorway's sides would close it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mapping.types import OccupancyGrid

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SonarGridParams:
    resolution: float = 0.05  # [m]
    size: float = 12.0  # [m] side of the window around the robot
    half_beam: float = math.radians(12.5)  # Polaroid 6500 main lobe
    max_range: float = 3.0  # [m] echoes farther than this only clear the cone up to it
    # [m] depth of the occupied arc behind the echo range; it starts half a cell before it, where
    # the free cone ends (an arc centred on the range put the walls' cells ~4 cm toward the robot,
    # and narrowed gaps by twice that)
    thickness: float = 0.05
    l_free: float = -0.4  # log-odds per reading, a cell closer than the echo
    l_occ: float = 0.6  # log-odds per reading, a cell on an arc 2 * arc_ref wide (wider arcs get less)
    arc_ref: float = 0.1  # [m]
    l_min: float = -2.0
    l_max: float = 3.0
    occupied: float = 1.0  # log-odds above which a cell is an obstacle (p ~ 0.73)
    decay: float = 0.9  # evidence kept per cycle
    trusted_range: float = 1.5  # [m] a cell is an obstacle once an arc this near placed it (see above)
    explained: float = 0.15  # [m] an echo this near a known object's range is that object's
    min_move: float = 0.05  # [m] a reading is used again only after the robot moved this much ...
    min_turn: float = math.radians(5.0)  # ... or turned this much (a standing robot repeats itself)

    def __post_init__(self) -> None:
        if self.resolution <= 0 or self.size < 4 * self.max_range:
            # the robot stays in the window's middle half: a beam must fit in the last quarter
            raise ValueError("sonar grid: need resolution > 0 and size >= 4 * max_range")
        if not (self.l_free < 0 < self.l_occ and self.l_min < 0 < self.occupied < self.l_max):
            raise ValueError("sonar grid: need l_free < 0 < l_occ and l_min < 0 < occupied < l_max")
        if not 0.0 < self.decay <= 1.0:
            raise ValueError("sonar grid: decay must be in (0, 1]")


class SonarGrid:
    def __init__(self, params: SonarGridParams | None = None) -> None:
        self.p = params or SonarGridParams()
        n = round(self.p.size / self.p.resolution)
        self.logodds = np.zeros((n, n), np.float32)
        self.placed_from = np.full((n, n), np.inf, np.float32)  # nearest range an arc put the cell at [m]
        self.origin = np.array([-self.p.size / 2, -self.p.size / 2])
        self._last: dict[int, tuple[float, float, float]] = {}  # per disc: the pose of its last used range

    # --- the window -----------------------------------------------------------------------------
    def _follow(self, x: float, y: float) -> None:
        """Re-centre the window on the robot once it is within a quarter of the side of its edge."""
        res, n = self.p.resolution, self.logodds.shape[0]
        lo, hi = self.origin + self.p.size / 4, self.origin + 3 * self.p.size / 4
        if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]:
            return
        shift = np.round((np.array([x, y]) - self.p.size / 2 - self.origin) / res).astype(int)  # (dx, dy) cells
        dx, dy = int(shift[0]), int(shift[1])

        def moved(a: NDArray[np.float32], fill: float) -> NDArray[np.float32]:
            out = np.full_like(a, fill)
            src = a[max(0, dy) : n + min(0, dy), max(0, dx) : n + min(0, dx)]
            out[max(0, -dy) : max(0, -dy) + src.shape[0], max(0, -dx) : max(0, -dx) + src.shape[1]] = src
            return out

        self.logodds = moved(self.logodds, 0.0)
        self.placed_from = moved(self.placed_from, np.inf)
        self.origin = self.origin + shift * res

    # --- evidence -------------------------------------------------------------------------------
    def add_reading(self, x: float, y: float, heading: float, sonar: Sequence[float | None],
                    poses: Sequence[tuple[float, float, float]], robot_radius: float,
                    known: Sequence[tuple[float, float, float]] = ()) -> bool:  # fmt: skip
        """One status report: the robot pose (odometry) and the ranges [m] of discs at robot-frame
        `poses` (None: no new range); `known` objects are circles (x, y, radius) whose echoes put
        no occupied arc. A disc's range is used only when the robot moved or turned enough since
        that disc's last used one. Returns whether any range was used."""
        self._follow(x, y)
        c, s = math.cos(heading), math.sin(heading)
        used = False
        for i, (r, (sx, sy, sa)) in enumerate(zip(sonar, poses, strict=False)):
            if r is None or r <= 0.0:
                continue
            last = self._last.get(i)
            if last is not None:
                turn = abs(math.remainder(heading - last[2], math.tau))
                if math.hypot(x - last[0], y - last[1]) < self.p.min_move and turn < self.p.min_turn:
                    continue
            self._last[i] = (x, y, heading)
            used = True
            bx, by, ba = x + c * sx - s * sy, y + s * sx + c * sy, heading + sa
            self._beam(bx, by, ba, r, occupied=not any(self._explains(k, bx, by, ba, r) for k in known))
        if used:
            self._clear_body(x, y, robot_radius)
        return used

    def _explains(self, obj: tuple[float, float, float], bx: float, by: float, angle: float, r: float) -> bool:
        """The known circle `obj` is in the beam with its near side at the echo's range."""
        ox, oy, rad = obj
        d = math.hypot(ox - bx, oy - by)
        if d <= rad or abs(d - rad - r) > self.p.explained:
            return False
        off = abs(math.remainder(math.atan2(oy - by, ox - bx) - angle, math.tau))
        return off <= self.p.half_beam + math.asin(rad / d)

    def _beam(self, bx: float, by: float, angle: float, r: float, occupied: bool = True) -> None:
        p = self.p
        res, n = p.resolution, self.logodds.shape[0]
        echo = r <= p.max_range and occupied
        reach = min(r, p.max_range) + p.thickness
        # the cells of the cone's bounding box
        ends = [(bx, by)] + [(bx + reach * math.cos(angle + a), by + reach * math.sin(angle + a))
                             for a in (-p.half_beam, 0.0, p.half_beam)]  # fmt: skip
        xs, ys = [e[0] for e in ends], [e[1] for e in ends]
        i0 = max(0, int((min(xs) - self.origin[0]) / res))
        i1 = min(n, int((max(xs) - self.origin[0]) / res) + 1)
        j0 = max(0, int((min(ys) - self.origin[1]) / res))
        j1 = min(n, int((max(ys) - self.origin[1]) / res) + 1)
        if i0 >= i1 or j0 >= j1:
            return
        cx = self.origin[0] + (np.arange(i0, i1) + 0.5) * res
        cy = self.origin[1] + (np.arange(j0, j1) + 0.5) * res
        dx, dy = cx[None, :] - bx, cy[:, None] - by
        d = np.hypot(dx, dy)
        off = np.abs(np.remainder(np.arctan2(dy, dx) - angle + math.pi, math.tau) - math.pi)
        cone = off <= p.half_beam
        block = self.logodds[j0:j1, i0:i1]
        near = min(r, p.max_range) - 0.5 * res
        free = cone & (d < near)
        block[free] += p.l_free
        if echo:
            arc = cone & (d >= near) & (d <= r + p.thickness)
            width = 2.0 * r * math.tan(p.half_beam)
            block[arc] += p.l_occ * min(1.0, 2.0 * p.arc_ref / max(width, 1e-6))
            placed = self.placed_from[j0:j1, i0:i1]
            placed[arc] = np.minimum(placed[arc], r)
        np.clip(block, p.l_min, p.l_max, out=block)
        # a cell the evidence now calls free is forgotten as placed
        self.placed_from[j0:j1, i0:i1][free & (block <= 0.0)] = np.inf

    def _clear_body(self, x: float, y: float, radius: float) -> None:
        """The robot stands here: its footprint is free."""
        res = self.p.resolution
        i, j = (x - self.origin[0]) / res, (y - self.origin[1]) / res
        k = int(radius / res) + 1
        n = self.logodds.shape[0]
        j0, j1, i0, i1 = max(0, int(j) - k), min(n, int(j) + k + 1), max(0, int(i) - k), min(n, int(i) + k + 1)
        if j0 >= j1 or i0 >= i1:
            return
        cy = (np.arange(j0, j1) + 0.5)[:, None] - j
        cx = (np.arange(i0, i1) + 0.5)[None, :] - i
        body = np.hypot(cx, cy) * res <= radius
        block = self.logodds[j0:j1, i0:i1]
        block[body] = np.minimum(block[body], 0.0)

    def decay(self) -> None:
        """One cycle passed: old evidence counts less."""
        self.logodds *= self.p.decay

    def snapshot(self) -> tuple[NDArray[np.float32], NDArray[np.float32], tuple[float, float]]:
        """Copies of the evidence, where each cell was placed from, and the origin: for `occupancy`
        off the thread that updates the grid."""
        return self.logodds.copy(), self.placed_from.copy(), (float(self.origin[0]), float(self.origin[1]))

    def occupancy(self, snap: tuple[NDArray[np.float32], NDArray[np.float32], tuple[float, float]] | None = None
                  ) -> OccupancyGrid:  # fmt: skip
        """The grid as probabilities (0.5 unknown); a cell not yet placed from near enough to be an
        obstacle is capped at 0.6, below a map's usual occupied threshold (evidence, not an obstacle)."""
        logodds, placed, origin = snap or self.snapshot()
        prob = 1.0 / (1.0 + np.exp(-logodds))
        cap = 0.6
        untrusted = placed > self.p.trusted_range
        prob[untrusted] = np.minimum(prob[untrusted], cap)
        return OccupancyGrid(prob.astype(np.float32), self.p.resolution, origin)

    def free_points(self, x: float, y: float, within: float) -> F64:
        """Centres [m] of the cells within `within` of (x, y) that the beams have found free
        (log-odds below minus the occupied level)."""
        return self._points(self.logodds < -self.p.occupied, x, y, within)

    def occupied_points(self, x: float, y: float, within: float, trusted: bool = True) -> F64:
        """Centres [m] of the occupied cells within `within` of (x, y), placed from within
        `trusted_range` (or from anywhere, `trusted=False`: what may hide the floor, not what the
        robot must keep clear of)."""
        occ = self.logodds > self.p.occupied
        return self._points(occ & (self.placed_from <= self.p.trusted_range) if trusted else occ, x, y, within)

    def _points(self, mask: NDArray[np.bool_], x: float, y: float, within: float) -> F64:
        """Centres [m] of the cells of `mask` within `within` of (x, y)."""
        jj, ii = np.nonzero(mask)
        if len(jj) == 0:
            return np.zeros((0, 2))
        pts = self.origin + (np.column_stack([ii, jj]) + 0.5) * self.p.resolution
        return pts[np.hypot(pts[:, 0] - x, pts[:, 1] - y) <= within]
