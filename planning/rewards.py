"""Boticelli reward function and the hard limits of the navigable area.

armstrong-boticelli.txt, "Reinforcement learning and navigation": the reward of an action is
the sum, at the arrival state s', of a negative cone at every obstacle point p,
``min(0, V_obs + S_obs |s' - p|)`` (V_obs < 0), a positive cone at every exploration point,
``max(0, V_exp - S_exp |s' - p|)``, and one at the goal, ``max(0, V_goal - S_goal |s' - g|)``.

Departures, each for a reason:
- The paper gives no numbers for the apex values, slopes or discount ("various cone radii were
  tried ... a gentle repulsion"); the defaults of `RewardParams` are our choice (see there).
- Rewards are rates per metre travelled: an action of length L earns ``L * R(s')`` (and is
  discounted by ``gamma ** L``, see value_grid.py). The paper's actions all have one length; ours
  differ (grid cells, diagonals, ALN steps), and this keeps the value function independent of
  the resolution.
- Exploration cones carry a weight (1 for exploration points; the viewpoint score for viewpoints).
- A hard penalty (`RewardParams.collision`, per metre) is added where the robot may not be: closer
  than the clearance (robot radius) to an obstacle point, or near an occupied grid cell.
  `HardLimits` is the exact test used on every planned step; its raster feeds the grid solver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from mapping.navpoly import inside_polygon, thin_cells

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]
BOOL = NDArray[np.bool_]
IDX = NDArray[np.intp]

_STAMP_CHUNK = 400_000  # (points x stamp cells) per vectorised block


@dataclass(frozen=True, slots=True)
class RewardParams:
    """Cone apex values V [1/m] and slopes S [1/m^2]; support radius of a cone = |V| / S.

    Our choices (the paper is silent). A reward is earned per metre travelled, and staying in a
    cone earns it too, so attracting cones must be narrow: a wide one pays the robot to wait
    anywhere inside it. Goal: 1 m (the goal post is an obstacle; the robot centre cannot get
    much closer than ~0.6 m). Exploration points: 0.5 m (they lie on the 1 m cap of the
    navigation polygon; the robot at its centre feels none and is pulled by discounting alone).
    Obstacle points: 0.5 m, a gentle repulsion just beyond the hard clearance of one radius.
    """

    v_obs: float = -0.5
    s_obs: float = 1.0
    v_exp: float = 0.5
    s_exp: float = 1.0
    v_goal: float = 1.0
    s_goal: float = 1.0
    collision: float = -200.0  # [1/m] inside the hard limits
    clearance_scale: float = 1.0  # hard clearance around obstacle points = scale * robot radius
    occupied_threshold: float = 0.65  # grid cells above this are obstacles; unknown (0.5) is not

    def __post_init__(self) -> None:
        if not (self.v_obs <= 0 and self.s_obs > 0 and self.v_exp >= 0 and self.s_exp > 0):
            raise ValueError("need v_obs <= 0 < s_obs and v_exp >= 0 < s_exp")
        if not (self.v_goal >= 0 and self.s_goal > 0 and self.collision < 0 and self.clearance_scale >= 0):
            raise ValueError("need v_goal >= 0 < s_goal, collision < 0, clearance_scale >= 0")

    @property
    def obs_radius(self) -> float:
        return -self.v_obs / self.s_obs

    @property
    def exp_radius(self) -> float:
        return self.v_exp / self.s_exp

    @property
    def goal_radius(self) -> float:
        return self.v_goal / self.s_goal


@dataclass(frozen=True, slots=True)
class GridSpec:
    """A raster over the plane: cell (row j, col i) has centre origin + ((i, j) + 0.5) * resolution."""

    origin: tuple[float, float]  # lower-left corner [m]
    resolution: float  # [m]
    shape: tuple[int, int]  # (rows, cols); row 0 is the lowest y

    def centres(self) -> tuple[F64, F64]:
        ny, nx = self.shape
        xs = self.origin[0] + (np.arange(nx) + 0.5) * self.resolution
        ys = self.origin[1] + (np.arange(ny) + 0.5) * self.resolution
        return np.meshgrid(xs, ys)

    def coarser(self, factor: int = 2) -> GridSpec:
        ny, nx = self.shape
        return GridSpec(self.origin, self.resolution * factor, (-(-ny // factor), -(-nx // factor)))

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) [m]."""
        ny, nx = self.shape
        x0, y0 = self.origin
        return x0, y0, x0 + nx * self.resolution, y0 + ny * self.resolution


def _as_points(p: object) -> F64:
    a = np.asarray(p, dtype=np.float64)
    return a.reshape(-1, 2) if a.size else np.zeros((0, 2))


# --- exact evaluation of many positions against many points -------------------------------------


def near_pairs(q: F64, p: F64, radius: float) -> tuple[IDX, IDX]:
    """All (query, point) index pairs with the point in the query's 3 x 3 block of cells of size
    `radius` (so every pair closer than `radius` is included). Vectorised bucket search."""
    if len(q) == 0 or len(p) == 0 or radius <= 0:
        e = np.zeros(0, np.intp)
        return e, e
    big = np.int64(1 << 31)
    pc = np.floor(p / radius).astype(np.int64)
    pk = pc[:, 0] * big + pc[:, 1]
    order = np.argsort(pk, kind="stable")
    sk = pk[order]
    qc = np.floor(q / radius).astype(np.int64)
    off = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)], np.int64)
    nk = (qc[:, None, 0] + off[None, :, 0]) * big + (qc[:, None, 1] + off[None, :, 1])  # (N, 9)
    lo = np.searchsorted(sk, nk.ravel(), "left")
    cnt = np.searchsorted(sk, nk.ravel(), "right") - lo
    total = int(cnt.sum())
    if total == 0:
        e = np.zeros(0, np.intp)
        return e, e
    qi = np.repeat(np.repeat(np.arange(len(q)), 9), cnt)
    first = np.repeat(np.cumsum(cnt) - cnt, cnt)
    pi = order[np.repeat(lo, cnt) + (np.arange(total) - first)]
    return qi.astype(np.intp), pi.astype(np.intp)


def cone_sum(q: F64, p: F64, apex: float, slope: float, weight: F64 | None = None) -> F64:
    """Sum over points of ``w * sign * max(0, |apex| - slope * d)`` at every query (N,)."""
    out = np.zeros(len(q))
    radius = abs(apex) / slope
    qi, pi = near_pairs(q, p, radius)
    if len(qi) == 0:
        return out
    d = np.hypot(q[qi, 0] - p[pi, 0], q[qi, 1] - p[pi, 1])
    v = np.maximum(0.0, abs(apex) - slope * d) * math.copysign(1.0, apex)
    if weight is not None:
        v *= weight[pi]
    return np.asarray(np.bincount(qi, weights=v, minlength=len(q)), np.float64)


def nearest_distance(q: F64, p: F64, radius: float) -> F64:
    """Distance from each query to its nearest point, or inf when none is within `radius`."""
    out = np.full(len(q), np.inf)
    qi, pi = near_pairs(q, p, radius)
    if len(qi):
        d = np.hypot(q[qi, 0] - p[pi, 0], q[qi, 1] - p[pi, 1])
        np.minimum.at(out, qi, d)
    return out


# --- rasters (cell centres), point-centric: cost ~ points x stamp, independent of the grid ------


def _stamp(spec: GridSpec, p: F64, radius: float, weight: F64 | None, cone: tuple[float, float] | None) -> F64:
    """Sum over points of a radial function at every cell centre within `radius`: the cone
    ``max(0, a - s d)`` for cone = (a, s), else 1 inside the disc. Points are stamped into a raster
    padded by the stamp size (no bounds checks), in blocks."""
    res = spec.resolution
    ny, nx = spec.shape
    r = math.ceil(radius / res) + 1
    x0, y0, x1, y1 = spec.extent
    w = np.ones(len(p)) if weight is None else weight
    near = (p[:, 0] > x0 - radius) & (p[:, 0] < x1 + radius) & (p[:, 1] > y0 - radius) & (p[:, 1] < y1 + radius)
    p, w = p[near], w[near]
    pad = 2 * r  # a point up to r cells outside, stamped r cells further
    pw = nx + 2 * pad
    out = np.zeros((ny + 2 * pad) * pw)
    if len(p) == 0:
        return out.reshape(ny + 2 * pad, pw)[pad:-pad, pad:-pad]
    oy, ox = np.mgrid[-r : r + 1, -r : r + 1]
    keep = np.hypot(np.maximum(np.abs(ox) - 1, 0), np.maximum(np.abs(oy) - 1, 0)) * res <= radius
    ox, oy = ox[keep].astype(np.float64), oy[keep].astype(np.float64)
    flat = (oy * pw + ox).astype(np.intp)
    per = max(1, _STAMP_CHUNK // len(ox))
    for s in range(0, len(p), per):
        b, wb = p[s : s + per], w[s : s + per]
        ci = np.floor((b[:, 0] - x0) / res)
        cj = np.floor((b[:, 1] - y0) / res)
        fx = x0 + (ci + 0.5) * res - b[:, 0]
        fy = y0 + (cj + 0.5) * res - b[:, 1]
        d = np.hypot(ox[None, :] * res + fx[:, None], oy[None, :] * res + fy[:, None])
        shape = (d < radius) if cone is None else np.maximum(0.0, cone[0] - cone[1] * d)
        v = shape * wb[:, None]
        base = ((cj + pad) * pw + (ci + pad)).astype(np.intp)
        out += np.bincount((base[:, None] + flat[None, :]).ravel(), weights=v.ravel(), minlength=len(out))
    return out.reshape(ny + 2 * pad, pw)[pad:-pad, pad:-pad]


def cone_raster(spec: GridSpec, p: F64, apex: float, slope: float, weight: F64 | None = None) -> F64:
    """`cone_sum` at every cell centre, (rows, cols)."""
    if len(p) == 0:
        return np.zeros(spec.shape)
    v = _stamp(spec, _as_points(p), abs(apex) / slope, weight, (abs(apex), slope))
    return v * math.copysign(1.0, apex)


def disc_raster(spec: GridSpec, p: F64, radius: float) -> BOOL:
    """Cells whose centre is within `radius` of any point."""
    if len(p) == 0 or radius <= 0:
        return np.zeros(spec.shape, dtype=bool)
    return _stamp(spec, _as_points(p), radius, None, None) > 0


# --- the reward function ------------------------------------------------------------------------


@dataclass(frozen=True)
class RewardField:
    """The sum of cones; `evaluate` is exact at any positions, `raster` at cell centres."""

    params: RewardParams
    obstacles: F64 = field(default_factory=lambda: np.zeros((0, 2)))
    attractors: F64 = field(default_factory=lambda: np.zeros((0, 2)))  # exploration points, viewpoints
    attractor_weight: F64 | None = None  # (M,), default 1
    goal: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "obstacles", _as_points(self.obstacles))
        object.__setattr__(self, "attractors", _as_points(self.attractors))
        w = self.attractor_weight
        w = np.ones(len(self.attractors)) if w is None else np.asarray(w, np.float64).reshape(-1)
        if w.shape != (len(self.attractors),):
            raise ValueError("attractor_weight must have one weight per attractor")
        object.__setattr__(self, "attractor_weight", w)

    def evaluate(self, xy: F64) -> F64:
        """Reward rate R [1/m] at positions (N, 2), without the hard penalty."""
        q = _as_points(xy)
        p = self.params
        r = cone_sum(q, self.obstacles, p.v_obs, p.s_obs)
        r += cone_sum(q, self.attractors, p.v_exp, p.s_exp, self.attractor_weight)
        if self.goal is not None:
            d = np.hypot(q[:, 0] - self.goal[0], q[:, 1] - self.goal[1])
            r += np.maximum(0.0, p.v_goal - p.s_goal * d)
        return r

    def raster(self, spec: GridSpec) -> F64:
        """`evaluate` at every cell centre, (rows, cols)."""
        p = self.params
        r = cone_raster(spec, self.obstacles, p.v_obs, p.s_obs)
        r += cone_raster(spec, self.attractors, p.v_exp, p.s_exp, self.attractor_weight)
        if self.goal is not None:
            x, y = spec.centres()
            r += np.maximum(0.0, p.v_goal - p.s_goal * np.hypot(x - self.goal[0], y - self.goal[1]))
        return r


# --- hard limits --------------------------------------------------------------------------------


def points_in_polygon(xy: F64, polygon: F64) -> BOOL:
    """Even-odd test of points (N, 2) against a polygon (M, 2)."""
    return inside_polygon(_as_points(xy), _as_points(polygon))


@dataclass(frozen=True)
class ObstacleSet:
    """Points the robot centre must stay `clearance` [m] away from."""

    points: F64
    clearance: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "points", _as_points(self.points))

    def margin(self, xy: F64) -> F64:
        """Distance to the nearest point minus the clearance (negative = violated; inf = far)."""
        q = _as_points(xy)
        reach = max(self.clearance * 2.0, 0.5)
        return nearest_distance(q, self.points, reach) - self.clearance


@dataclass(frozen=True)
class HardLimits:
    """Where the robot centre may not be: near obstacle sets, and (for steps) outside the polygon."""

    obstacles: tuple[ObstacleSet, ...] = ()
    polygon: F64 | None = None  # navigable polygon (already shrunk by the robot radius)
    fence: F64 | None = None  # the centre stays inside this polygon (steps and the value function)

    def margin(self, xy: F64) -> F64:
        """Smallest clearance margin over the obstacle sets [m] (negative = too close)."""
        q = _as_points(xy)
        m = np.full(len(q), np.inf)
        for s in self.obstacles:
            if len(s.points):
                m = np.minimum(m, s.margin(q))
        return m

    def blocked(self, xy: F64, use_polygon: bool = True) -> BOOL:
        """Positions that violate a clearance or (with `use_polygon`) lie outside the polygon."""
        q = _as_points(xy)
        bad = self.margin(q) < 0
        if use_polygon and self.polygon is not None:
            bad |= ~points_in_polygon(q, self.polygon)
        if self.fence is not None:
            bad |= ~points_in_polygon(q, self.fence)
        return bad

    def raster(self, spec: GridSpec) -> BOOL:
        """Cells (centres) within clearance + half a cell of an obstacle set (the value-function
        penalty; the polygon is not rastered, see planner.py)."""
        ny, nx = spec.shape
        out = np.zeros((ny, nx), dtype=bool)
        for s in self.obstacles:
            out |= disc_raster(spec, s.points, s.clearance + 0.5 * spec.resolution)
        if self.fence is not None:
            x, y = spec.centres()
            out |= ~points_in_polygon(np.column_stack([x.ravel(), y.ravel()]), self.fence).reshape(out.shape)
        return out


def occupied_points(prob: F32 | F64, resolution: float, origin: tuple[float, float], threshold: float) -> F64:
    """Centres (N, 2) of grid cells with occupancy above `threshold` (row 0 = lowest y)."""
    jj, ii = np.nonzero(np.asarray(prob, np.float64) > threshold)
    return np.column_stack([origin[0] + (ii + 0.5) * resolution, origin[1] + (jj + 0.5) * resolution])


def thin_points(p: F64, spacing: float) -> F64:
    """Keep one point per `spacing`-sized cell (first seen); all of them for a spacing <= 0."""
    p = _as_points(p)
    return thin_cells(p, spacing) if spacing > 0 else p
