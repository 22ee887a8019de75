"""Navigation polygon, obstacle and exploration points from per-height free ranges.

armstrong-boticelli.txt, "Extracting Maps for Navigation": the inverse occupancy function at a
level (0.2) gives, per pan angle and height, the distance r within which it is safe to move; r is
turned into a horizontal distance sqrt(r^2 - h^2); the polygons of several heights are shrunk by
the size of the robot and intersected, so the whole body can go in a straight line to any point
inside; the result is capped at 1 m. Polygon points inside the cap are obstacle points and those
on it exploration points, both at evenly spaced angles.

Star-shaped polygons around one centre intersect by taking the smaller distance per angle. The
shrink is done exactly for straight-line motion from the robot centre: a direction is cut where
the robot disc, swept along it, first touches a boundary point of the intersected polygon.

Departures, for safety where the scene has little texture (the paper's occupancy is 0, i.e.
navigable, wherever there is no information, and its test area was walled with camouflage cloth):
- Evidence reach: a direction is known free only as far as some ray of the scan went (the
  farthest depth point within `reach_window` of it). Beyond, it is unknown: the polygon stops a
  robot radius (and `body_margin`) short of the reach and no exploration point is put there. A reach beyond
  `evidence_sweep_min` also bounds the swept disc like an obstacle would; a shorter one (a sector
  with no depth point at all, or only very near ones) bounds its own direction only, since one
  such direction would otherwise close half the polygon (the disc touches a point that near in
  every direction towards it). Between rays the reach follows the straight line joining their
  ends (`ray_reach`), so a plain wall at a slant bounds it where its base is.
- Remembered evidence ends: beside a plain wall the camera sees no floor (its blind zone) and the
  wall gives no depth, so the sector towards it has no evidence, bounds only its own directions,
  and a move at a slant to the wall swept the body's side into it (cluttered, along the south
  wall and into the corner of the L). Earlier scans, farther back, saw where the floor met that
  wall: the evidence ends of the last `remember` scans (odometry frame) bound the swept disc as
  well (with `remember_clearance`), where two scans' ends agree (`remember_agree`; a lone end is
  a sparse patch of floor more often than a wall), until a scan sees `remember_margin` past one.
  Ends that `wall_views` scans saw from ranges well apart (`wall_range_gap`) are a wall's foot and
  obstacle points too, so the value function has a cone where the wall is (the paper's walls were
  textured and gave depth); the cycle keeps them, with their hard clearance, until a polygon sees
  the floor.
- Doubted floor: a robot that came up beside a plain wall had seen its foot from one range per
  scan, so no two ends agreed, and a move at a slant swept the body 0.125 m into it (office
  explore, east wall). Within this scan's floor blind zone, floor that one of the last
  `doubt_scans` scans saw past its evidence and none saw in front of it (`doubted_floor`, less
  `body_margin`: a wall's foot is seen a few cm long) bounds the swept disc too. A direction with
  no evidence tells nothing (seams between images, plain floor), as in the paper, and the floor
  the robot stood on and drove over is free.
- Blind zone: at each height the camera cannot see nearer than a known distance (`blind`); the
  fit there is extrapolation, so a free range shorter than that is taken as that distance.
- Surface points: registered depth points at obstacle heights, where two or more agree, bound the
  swept disc directly as well: the fit, with its bounded pan slope, rounds off the corners of
  boxes and can leave a corner a few cm inside the polygon.
- Obstacle points are where the obstacles are, not on the shrunk polygon, so a planner keeping
  its own clearance from them does not count the radius twice. With the scan's surface points
  they are put at a surface point beside the direction (within the evidence-reach window, from
  `obstacle_before` in front of the fit's free range to `obstacle_beyond` past it) and a direction
  with none gets no point: the fit at level 0.2 crosses before the surface (its smoothing in r and
  its bounded pan slope), and so made rings of points in front of every textured object (around
  the goal post they closed the way to it). Without surface points, at the unshrunk free range.
- Body margin: from the evidence reach the polygon keeps the radius plus `body_margin` (5 cm). A
  plain wall is seen only where the floor ends, a few cm off; with the bare radius, a B12 drawn to a
  plain wall stopped with its disc on the wall's face. (Applied to every bound, the margin cut the
  arena polygons' share of the reachable floor from 0.68 to 0.53.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mapping.types import NavPolygon, Pose2D

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class NavPolyParams:
    level: float = 0.2  # occupancy allowed for navigation
    heights: tuple[float, ...] = (0.3, 0.4, 0.5, 0.6)  # above the floor [m], see BoticelliMethod
    n_angles: int = 360
    cap: float = 1.0  # [m]
    point_spacing: float = 0.2  # obstacle/exploration point spacing along the cap circle [m]
    on_cap_tol: float = 0.02  # a vertex this close to the cap lies on it [m]
    r_max: float = 6.0  # free ranges are limited to this [m]
    # half-width of the pan window [rad] in which a depth point gives a direction its evidence reach;
    # 0 turns the evidence reach off (the paper: no information = free)
    reach_window: float = math.radians(5.0)
    reach_lateral: float = 0.15  # ... and no farther than where it is this far [m] from the ray
    evidence_sweep_min: float = 0.5  # a reach at least this [m] bounds the swept disc (see above)
    surface_agree: float = 0.05  # surface points need another in their cube of this size [m]; 0 = off
    obstacle_tol: float = 0.05  # an obstacle point needs its obstacle within the reach plus this [m]
    obstacle_before: float = 0.1  # surface points that place an obstacle point: this far before the
    obstacle_beyond: float = 0.4  # ... to this far beyond the unshrunk free range [m] (see above)
    # evidence ends of this many earlier scans bound the swept disc (0 = off, see above); 4 were too
    # few for a robot turning by a wall: those scans stood too near to see its foot (office, contact).
    # 8 are too few for one edging to and fro by a wall for 10 scans (office explore, contact; the
    # strict xfail in tests/mapping/test_boticelli_safety.py), but 16 (or 8 by place) held a B12
    # seeking the goal boxed in by the cluttered world's partition far longer (1 of 4 in 80 cycles)
    remember: int = 8
    remember_range: float = 2.0  # ... those this near the scan's PTU axis [m]
    remember_margin: float = 0.05  # ... until a scan's evidence reaches this far past one [m]
    remember_clearance: float = 0.03  # ... kept this much farther from the body than a surface point [m]
    remember_agree: float = 0.06  # ... only where another scan's evidence ended this near [m]
    # Floor that one of the last `doubt_scans` scans saw past its evidence (to `remember_range`) and
    # none saw in front of it bounds the swept disc in the blind zone (`doubted_floor`; cells of
    # `doubt_cell` [m]; 0 = off): the remembered ends need two scans to agree, and a robot that came
    # up beside a plain wall had seen its foot from one range only (office explore, east wall contact)
    doubt_scans: int = 16
    doubt_cell: float = 0.02
    # Such ends that `wall_views` scans saw from ranges this much apart [m] are a wall's foot and
    # obstacle points too, one per cell of `wall_spacing` [m] (0 = none): the value function had no
    # cone at a plain wall or a vertically striped one (no depth from the vertical baseline) and led
    # into it, boxed in by the polygon (cluttered goal, by the partition). Without the range
    # condition, the ends a still robot saw again at every scan ringed it with obstacle points
    # (cluttered goal: 8.5 and 9.6 m short after 80 cycles).
    wall_range_gap: float = 0.3
    wall_views: int = 4  # ... by this many scans (3: 19 points > 0.2 m off anything in 15 scans, 4: 6)
    wall_spacing: float = 0.07
    # The polygon keeps the body this much farther [m] than the radius from where the evidence ends
    # (the reach): a plain wall is seen only as the end of the floor, a few cm off, and with the bare
    # radius a B12 drawn to one stopped with its disc on the wall's face (office explore, contacts 0.20 m off)
    body_margin: float = 0.05


def horizontal(r: F64, h: float) -> F64:
    """Horizontal distance from the PTU axis for distance r at height h (fig. 3): sqrt(r^2 - h^2)."""
    return np.sqrt(np.maximum(np.asarray(r) ** 2 - h**2, 0.0))


def swept_limit(angles: F64, boundary: F64, radius: float, cap: float) -> F64:
    """Longest straight move [m] per direction (robot frame) before a disc of `radius` hits a point.

    `boundary` (M, 2) are obstacle points relative to the robot centre. A point at along-track
    distance p and cross-track distance q (|q| < radius) stops the disc at p - sqrt(radius^2 - q^2).
    """
    c, s = np.cos(angles), np.sin(angles)
    p = boundary[None, :, 0] * c[:, None] + boundary[None, :, 1] * s[:, None]
    q = -boundary[None, :, 0] * s[:, None] + boundary[None, :, 1] * c[:, None]
    touch = (np.abs(q) < radius) & (p > 0)  # points behind never meet a disc moving forward
    stop = np.where(touch, p - np.sqrt(np.maximum(radius**2 - q**2, 0.0)), np.inf)
    return np.clip(stop.min(axis=1, initial=np.inf), 0.0, cap)


def _capped_sweep(angles: F64, points: F64, radius: float, cap: float) -> F64:
    """`swept_limit` of the points (M, 2) that can stop it: those beyond the cap plus the radius
    cannot stop a disc that goes no farther than the cap."""
    return swept_limit(angles, points[np.hypot(points[:, 0], points[:, 1]) < cap + radius], radius, cap)


@dataclass(frozen=True, slots=True)
class LocalPolygon:
    """The polygon in the robot frame: distance per direction from the robot centre."""

    angles: F64  # (A,) [rad] robot frame
    dist: F64  # (A,) capped, shrunk [m]
    free: F64  # (A,) intersected obstacle-free distance before shrinking, from the PTU axis [m]
    reach: F64 | None = None  # (A,) evidence reach from the PTU axis [m], None = not used
    ptu: tuple[float, float] = (0.0, 0.0)  # PTU axis in the robot frame [m]
    radius: float = 0.0  # robot radius it was shrunk by [m]
    seen: NDArray[np.bool_] | None = None  # (A,) `free` is an obstacle in view (not a blind-zone clamp)
    surface: F64 | None = None  # (M, 2) surface points from the PTU axis (robot frame axes) [m]


def angle_gap(angles: F64, pans: F64) -> F64:
    """|angles[i] - pans[j]| wrapped to [0, pi] (A, M) [rad]."""
    return np.abs((pans[None, :] - angles[:, None] + math.pi) % (2 * math.pi) - math.pi)


def ray_reach(
    angles: F64,
    pans: F64,
    dist: F64,
    window: float,
    lateral: float = math.inf,
    resolution: float = math.radians(1.0),
) -> F64:
    """Per direction (A,), how far the scan's rays went there [m] (horizontal, from the PTU axis).

    Ray ends are the farthest point (pans, dist (M,)) per `resolution`-wide bin of pan. Between the
    farthest end within `window` on either side of a direction, it is supported out to the straight
    line joining them: a plain wall at a slant, which gives depth only where the floor meets it,
    bounds every direction between its floor points where its base runs (the farthest ray within
    the window, taken alone, reached up to 0.25 m past it). With ray ends on one side only, the
    farthest of them. Never past where the direction is more than `lateral` [m] from the nearer
    ray's line: an obstacle that gave no depth point can hide between free rays only if it is
    narrower than the gap between them.
    """
    a = (np.asarray(angles, dtype=np.float64) + math.pi) % (2 * math.pi) - math.pi
    if not len(pans):
        return np.zeros(len(a))
    nb = round(2 * math.pi / resolution)
    p = (np.asarray(pans, dtype=np.float64) + math.pi) % (2 * math.pi) - math.pi
    d = np.asarray(dist, dtype=np.float64)
    k = np.floor((p + math.pi) / resolution).astype(np.int64) % nb
    order = np.lexsort((d, k))  # by bin, farthest last
    last = np.r_[k[order][1:] != k[order][:-1], True]
    end, pan = np.zeros(nb), np.zeros(nb)
    end[k[order][last]], pan[k[order][last]] = d[order][last], p[order][last]
    b = np.floor((a + math.pi) / resolution).astype(np.int64) % nb
    w = max(1, math.ceil(window / resolution))
    bins = (b[:, None] + np.arange(-w, w + 1)[None, :]) % nb
    rows = np.arange(len(a))

    def side(sign: int) -> tuple[F64, F64, F64]:
        """The farthest end within the window on one side: (dist (0 = none), pan, angular gap)."""
        gap = (sign * (pan[bins] - a[:, None])) % (2 * math.pi)
        dd = np.where((end[bins] > 0) & (gap <= window), end[bins], 0.0)
        j = np.argmax(dd, axis=1)
        g = gap[rows, j]
        with np.errstate(divide="ignore"):
            cap = np.where(g > 0, lateral / np.sin(np.minimum(g, math.pi / 2)), np.inf)
        return dd[rows, j], pan[bins[rows, j]], cap

    d0, p0, c0 = side(-1)
    d1, p1, c1 = side(1)
    # where the direction crosses the line between the two ends: s u = E0 + t (E1 - E0)
    e0 = d0[:, None] * np.column_stack([np.cos(p0), np.sin(p0)])
    e1 = d1[:, None] * np.column_stack([np.cos(p1), np.sin(p1)])
    de = e1 - e0
    den = np.cos(a) * de[:, 1] - np.sin(a) * de[:, 0]
    num = e0[:, 0] * de[:, 1] - e0[:, 1] * de[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        line = np.where(np.abs(den) > 1e-12, num / den, np.minimum(d0, d1))
    line = np.clip(line, 0.0, np.maximum(d0, d1))  # on the segment: no farther than its ends
    both = (d0 > 0) & (d1 > 0)
    one = np.maximum(np.minimum(d0, c0), np.minimum(d1, c1))
    return np.asarray(np.where(both, np.minimum(line, np.maximum(c0, c1)), one))


def local_polygon(
    pans: F64,
    free_h: F64,
    ptu_xy: tuple[float, float],
    robot_radius: float,
    params: NavPolyParams,
    reach: F64 | None = None,
    blind: F64 | None = None,
    surface: F64 | None = None,
    remembered: F64 | None = None,
    doubted: F64 | None = None,
) -> LocalPolygon:
    """Intersect per-height free distances (H, A) (horizontal, from the PTU axis), shrink, cap.

    `reach` (A,) is the evidence reach (see `ray_reach` and the module notes); `blind` (H,) the
    nearest distance the camera sees at each height; `surface` (M, 2) registered surface points
    (robot frame) that bound the disc too, as do `remembered` (M, 2) evidence ends of earlier scans
    (robot frame, see `kept_ends`), and `doubted` (M, 2) cells of floor no scan saw (`doubted_floor`,
    their clearance already in). The robot stands where it is, so its own
    disc is free: free distances are at least the radius (an occupancy fit that reaches the
    robot's body is extrapolating into the camera's blind zone).
    """
    fh = np.asarray(free_h, dtype=np.float64)
    clamped = np.zeros(fh.shape, dtype=bool)
    if blind is not None:
        b = np.asarray(blind, dtype=np.float64)[:, None]
        clamped = fh < b
        fh = np.maximum(fh, b)
    k = np.argmin(fh, axis=0)
    # a range set by a blind-zone clamp is not an obstacle seen there
    seen = ~clamped[k, np.arange(fh.shape[1])]
    free = np.clip(fh[k, np.arange(fh.shape[1])], robot_radius, params.r_max)
    u = np.column_stack([np.cos(pans), np.sin(pans)])
    ptu = np.array(ptu_xy, dtype=np.float64)
    boundary = ptu + free[:, None] * u
    radial = np.full(len(pans), np.inf)
    ends = np.zeros((0, 2))
    if reach is not None:
        reach = np.minimum(np.asarray(reach, dtype=np.float64), params.r_max)
        sweeps = (reach >= params.evidence_sweep_min) & (reach < free)
        ends = ptu + reach[sweeps, None] * u[sweeps]
        # the centre never goes past the reach less the radius and margin (head-on), also where it does not sweep
        radial = np.maximum(reach - robot_radius - params.body_margin, 0.0)
    if surface is not None and len(surface):
        boundary = np.vstack([boundary, np.asarray(surface, dtype=np.float64).reshape(-1, 2)])
    dist = np.minimum(_capped_sweep(pans, boundary, robot_radius, params.cap), radial)
    dist = np.minimum(dist, _capped_sweep(pans, ends, robot_radius + params.body_margin, params.cap))
    if remembered is not None and len(remembered):
        # with a clearance: where a floor point met a wall, seen from farther, moved by the odometry since
        rr = robot_radius + params.remember_clearance
        dist = np.minimum(
            dist, _capped_sweep(pans, np.asarray(remembered, dtype=np.float64).reshape(-1, 2), rr, params.cap)
        )
    if doubted is not None and len(doubted):
        dist = np.minimum(dist, _capped_sweep(pans, np.asarray(doubted, dtype=np.float64), robot_radius, params.cap))
    surf = None if surface is None else np.asarray(surface, dtype=np.float64).reshape(-1, 2) - ptu
    return LocalPolygon(pans, dist, free, reach, (float(ptu[0]), float(ptu[1])), robot_radius, seen, surf)


def evidence_ends(angles: F64, reach: F64, ptu: tuple[float, float], radius: float, params: NavPolyParams) -> F64:
    """Where this scan's evidence ends (robot frame, (M, 2)): the reach per direction, outside the
    body and within `remember_range`."""
    r = np.asarray(reach, dtype=np.float64)
    sel = (r > radius) & (r < params.remember_range)
    return np.asarray(ptu) + r[sel, None] * np.column_stack([np.cos(angles[sel]), np.sin(angles[sel])])


def floor_ends(angles: F64, reach: F64, ptu: tuple[float, float], near: float = 0.1) -> F64:
    """Where this scan's evidence ends in every direction (robot frame, (A, 2)), at least `near` [m]
    from the PTU axis (a direction with no evidence at all: nothing beyond the camera is seen)."""
    r = np.maximum(np.asarray(reach, dtype=np.float64), near)
    return np.asarray(ptu) + r[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])


def agreed_ends(
    groups: list[F64],
    current: F64,
    near: float,
    agree: float,
    origins: F64 | None = None,
    range_gap: float = 0.0,
    views: int = 2,
) -> F64:
    """The ends of earlier scans (`groups`, robot frame (M_k, 2) each) within `near` [m] of the robot
    that an end of another scan (another group or this scan's `current`) lies within `agree` [m]
    of: where several views saw the evidence end (a wall's base), not a sparse patch of floor.

    With `origins` (K + 1, 2: where each group's scan and then this one was taken, robot frame), the
    other view must have seen its end from a range differing by `range_gap` [m] or more: a wall's
    foot ends the evidence whatever the range, the floor's texture gives out at much the same range
    from wherever it is seen (a robot standing still sees its own ends again at every scan). `views`:
    how many scans (this one's end among them) must agree."""
    pts, tag, rng = [], [], []
    for k, g in enumerate([*groups, current]):
        g = np.asarray(g, dtype=np.float64).reshape(-1, 2)
        g = g[np.hypot(g[:, 0], g[:, 1]) < near + agree]
        pts.append(g)
        tag.append(np.full(len(g), k))
        o = np.zeros(2) if origins is None else np.asarray(origins[k], dtype=np.float64)
        rng.append(np.hypot(g[:, 0] - o[0], g[:, 1] - o[1]))
    p, t, r = np.concatenate(pts), np.concatenate(tag), np.concatenate(rng)
    mine = (t < len(groups)) & (np.hypot(p[:, 0], p[:, 1]) < near)
    if not mine.any():
        return np.zeros((0, 2))
    gap = range_gap if origins is not None else 0.0
    agreeing = _agreeing_scans(p, t, r, len(groups) + 1, agree, gap)[mine]
    return p[mine][agreeing.sum(axis=1) >= max(1, views - 1)]


def _agreeing_scans(p: F64, t: NDArray[np.int_], r: F64, n: int, agree: float, gap: float) -> NDArray[np.bool_]:
    """(N, n): whether an end of scan k lies within `agree` of point i (of another scan), seen from a
    range differing by `gap` or more. Sorted by x and compared with the j-th next point for growing j
    while any pair is within `agree` in x: a few ms for 3000 ends, where the all-pairs distances took 0.3 s."""
    out = np.zeros((len(p), n), dtype=bool)
    order = np.argsort(p[:, 0], kind="stable")
    q, tq, rq = p[order], t[order], r[order]
    for j in range(1, len(q)):
        dx = q[j:, 0] - q[:-j, 0]
        if not (dx <= agree).any():
            break
        d2 = dx**2 + (q[j:, 1] - q[:-j, 1]) ** 2
        ok = (d2 <= agree**2) & (tq[j:] != tq[:-j]) & (np.abs(rq[j:] - rq[:-j]) >= gap)
        a = np.flatnonzero(ok)
        b = a + j
        out[order[a], tq[b]] = True
        out[order[b], tq[a]] = True
    return out


def doubted_floor(
    cells: F64, scans: list[tuple[F64, float, F64]], angles: F64, far: float, clearance: float
) -> NDArray[np.bool_]:
    """Which `cells` (N, 2) some scan saw past its evidence, and none saw in front of it.

    `scans`: (origin (2,), heading [rad], reach (A,) per direction of `angles` from there), one per
    scan, in the frame of `cells`. In a direction where a scan's evidence ends at its reach, what
    lies behind (to `far` [m]) was a wall, an occluder or floor it could not resolve: a plain wall
    gives no depth, only the end of the floor before it. What lies in front (less `clearance`:
    the odometry's drift since, and a wall's foot is seen a few cm long) was floor its rays passed
    over, in its blind zone too (nothing tall stood there: the camera saw the floor beyond). A
    direction with no evidence at all tells nothing (the paper: no information is free), nor does
    a cell no scan looked at."""
    c = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
    behind = np.zeros(len(c), dtype=bool)
    passed = np.zeros(len(c), dtype=bool)
    n = len(angles)
    step = 2 * math.pi / n
    for origin, heading, reach in scans:
        q = c - np.asarray(origin, dtype=np.float64)
        d = np.hypot(q[:, 0], q[:, 1])
        i = np.round((np.arctan2(q[:, 1], q[:, 0]) - heading - float(angles[0])) / step).astype(np.int64) % n
        r = np.asarray(reach, dtype=np.float64)[i]
        front = (r > 0) & (d <= r - clearance)
        passed |= front
        behind |= (r > 0) & ~front & (d <= far)
    return np.asarray(behind & ~passed)


def kept_ends(
    ends: F64, angles: F64, reach: F64, ptu: tuple[float, float], radius: float, params: NavPolyParams
) -> F64:
    """Earlier scans' evidence ends (robot frame (M, 2)) this scan does not see past.

    An end is dropped where this scan's reach in its direction goes `remember_margin` beyond it, or
    where it lies within the body (the robot stands there: drift or a wrong end).
    """
    e = np.asarray(ends, dtype=np.float64).reshape(-1, 2)
    if not len(e):
        return e
    q = e - np.asarray(ptu)
    d = np.hypot(q[:, 0], q[:, 1])
    order = np.argsort(angles)
    i = np.searchsorted(angles[order], np.arctan2(q[:, 1], q[:, 0])) % len(angles)
    # the smaller reach of the two bracketing directions: the end is passed only if both pass it
    r = np.minimum(np.asarray(reach)[order][i], np.asarray(reach)[order][(i - 1) % len(angles)])
    keep = (r < d + params.remember_margin) & (np.hypot(e[:, 0], e[:, 1]) > radius)
    return e[keep]


def _interp(local: LocalPolygon, values: F64, a: F64) -> F64:
    """Periodic linear interpolation of per-direction `values` at angles `a`."""
    order = np.argsort(local.angles)
    return np.interp(a, local.angles[order], np.asarray(values)[order], period=2 * math.pi)


def sample_points(local: LocalPolygon, params: NavPolyParams) -> tuple[F64, F64]:
    """Obstacle points and exploration points (robot frame) at evenly spaced angles.

    Exploration points lie on the polygon where it reaches the cap. Obstacle points are put where
    the polygon is inside the cap and an obstacle is within reach of the robot's body there (the
    unshrunk free range within cap + radius, and no farther than the evidence reach): at the
    obstacle itself, not on the shrunk polygon (with surface points: at the surface point that
    evidences it, see the module notes). A direction cut short only by missing evidence (unknown)
    gets neither.
    """
    n = max(4, math.ceil(2 * math.pi * params.cap / params.point_spacing))
    a = np.linspace(-math.pi, math.pi, n, endpoint=False)
    d = _interp(local, local.dist, a)
    u = np.column_stack([np.cos(a), np.sin(a)])
    on_cap = d >= params.cap - params.on_cap_tol
    expl = d[on_cap, None] * u[on_cap]
    # the unshrunk range at the sample angle: the smallest of the bracketing vertices (an
    # interpolated range could fall beyond a narrow obstacle)
    order = np.argsort(local.angles)
    ang, free = local.angles[order], local.free[order]
    i1 = np.searchsorted(ang, a) % len(ang)
    f = np.minimum(free[i1], free[(i1 - 1) % len(ang)])
    obst_dir = ~on_cap & (f <= params.cap + local.radius + 1e-9)
    if local.seen is not None:
        seen = local.seen[order]
        obst_dir &= seen[i1] | seen[(i1 - 1) % len(ang)]
    if local.reach is not None:
        reach = local.reach[order]
        r = np.maximum(reach[i1], reach[(i1 - 1) % len(ang)])
        obst_dir &= f <= r + params.obstacle_tol
    ptu = np.array(local.ptu)
    if local.surface is not None and params.reach_window > 0:
        f = surface_range(a, f, local.surface, params)
        obst_dir &= np.isfinite(f)
    obst = ptu + f[obst_dir, None] * u[obst_dir]
    return obst, expl


def surface_range(a: F64, free: F64, surface: F64, params: NavPolyParams) -> F64:
    """Per direction a (from the PTU axis), the range [m] of the nearest surface point (M, 2) beside
    it (within the reach window and `reach_lateral` of its line) between `obstacle_before` in front
    of its free range and `obstacle_beyond` past it; inf where there is none."""
    out = np.full(len(a), np.inf)
    if not len(surface) or not len(a):
        return out
    d = np.hypot(surface[:, 0], surface[:, 1])
    dd = angle_gap(a, np.arctan2(surface[:, 1], surface[:, 0]))
    near = (dd <= params.reach_window) & (d[None, :] * np.sin(np.minimum(dd, math.pi / 2)) <= params.reach_lateral)
    near &= (d[None, :] >= free[:, None] - params.obstacle_before) & (
        d[None, :] <= free[:, None] + params.obstacle_beyond
    )
    return np.asarray(np.where(near, d[None, :], np.inf).min(axis=1, initial=np.inf))


def to_odometry(pose: Pose2D, pts: F64) -> F64:
    """Robot-frame points (N, 2) -> odometry frame."""
    c, s = math.cos(pose.heading), math.sin(pose.heading)
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    return np.column_stack([pose.x + c * pts[:, 0] - s * pts[:, 1], pose.y + s * pts[:, 0] + c * pts[:, 1]])


def nav_polygon(
    pose: Pose2D, local: LocalPolygon, params: NavPolyParams, unseen_within: float = 0.0, walls: F64 | None = None
) -> NavPolygon:
    """The `NavPolygon` in the odometry frame (obstacle points at the obstacles, unshrunk);
    `unseen_within` [m]: the camera's blind zone around the robot; `walls` (M, 2, robot frame): the
    feet of walls seen only where the floor ended, obstacle points too (`wall_spacing` apart)."""
    verts = np.column_stack([local.dist * np.cos(local.angles), local.dist * np.sin(local.angles)])
    obst, expl = sample_points(local, params)
    if walls is not None and len(walls) and params.wall_spacing > 0:
        obst = np.vstack([obst, thin_cells(np.asarray(walls, dtype=np.float64).reshape(-1, 2), params.wall_spacing)])
    return NavPolygon(pose, to_odometry(pose, verts), to_odometry(pose, obst), to_odometry(pose, expl), unseen_within)


def thin_cells(p: F64, spacing: float) -> F64:
    """One point (the first) per `spacing`-sized square cell."""
    if len(p) < 2:
        return p
    _, idx = np.unique(np.floor(p / spacing).astype(np.int64), axis=0, return_index=True)
    return p[np.sort(idx)]


def points_in_star(local: LocalPolygon, pts: F64) -> NDArray[np.bool_]:
    """Whether robot-frame points (N, 2) lie inside the star polygon (vertices joined by straight edges)."""
    order = np.argsort(local.angles)
    ang, dist = local.angles[order], local.dist[order]
    a = np.arctan2(pts[:, 1], pts[:, 0])
    rad = np.hypot(pts[:, 0], pts[:, 1])
    # edge between the two vertices that bracket the point's angle
    i1 = np.searchsorted(ang, a) % len(ang)
    i0 = (i1 - 1) % len(ang)
    p0 = np.column_stack([dist[i0] * np.cos(ang[i0]), dist[i0] * np.sin(ang[i0])])
    p1 = np.column_stack([dist[i1] * np.cos(ang[i1]), dist[i1] * np.sin(ang[i1])])
    # radial distance to the edge along the point's direction
    e = p1 - p0
    u = np.column_stack([np.cos(a), np.sin(a)])
    den = u[:, 0] * e[:, 1] - u[:, 1] * e[:, 0]
    num = p0[:, 0] * e[:, 1] - p0[:, 1] * e[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(np.abs(den) > 1e-12, num / den, np.minimum(dist[i0], dist[i1]))
    return rad < t


def inside_polygon(points: F64, polygon: F64) -> NDArray[np.bool_]:
    """Even-odd test of points (N, 2) against a polygon (M, 2)."""
    if len(polygon) < 3 or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    x, y = points[:, 0:1], points[:, 1:2]
    x1, y1 = polygon[:, 0], polygon[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    crosses = ((y1 > y) != (y2 > y)) & (x < (x2 - x1) * (y - y1) / np.where(y2 == y1, 1e-12, y2 - y1) + x1)
    return np.asarray(np.count_nonzero(crosses, axis=1) % 2 == 1)


def distance_to_boundary(points: F64, polygon: F64) -> F64:
    """Distance [m] of points (N, 2) to the nearest edge of a closed polygon (M, 2)."""
    if len(polygon) < 2 or len(points) == 0:
        return np.full(len(points), math.inf)
    a, b = polygon, np.roll(polygon, -1, axis=0)
    ab = b - a
    t = ((points[:, None, :] - a[None]) * ab[None]).sum(-1) / np.maximum((ab**2).sum(-1), 1e-12)[None]
    q = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.asarray(np.hypot(points[:, None, 0] - q[..., 0], points[:, None, 1] - q[..., 1]).min(axis=1))


def seen_free(points: F64, nav: NavPolygon, radius: float, margin: float = 0.05) -> NDArray[np.bool_]:
    """Which earlier obstacle points (N, 2) a newer navigation polygon shows to be free floor.

    The polygon is where the robot centre may go, already shrunk by `radius`, so the scan saw free
    floor inside it and up to `radius` beyond its edge; a point there by more than `margin` is
    contradicted (a depth outlier of an earlier scan, or drift). Not within the camera's blind
    zone (`nav.unseen_within`): the polygon is assumed free there, and a goal post the robot
    stands next to was seen by earlier scans only. Departure from the paper, where obstacle
    points only accumulate: never forgotten, a few false ones around the robot close a pocket it
    can no longer plan out of.
    """
    poly = nav.polygon
    if len(poly) < 3 or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    seen = np.hypot(points[:, 0] - nav.pose.x, points[:, 1] - nav.pose.y) >= nav.unseen_within
    return seen & (inside_polygon(points, poly) | (distance_to_boundary(points, poly) < radius - margin))
