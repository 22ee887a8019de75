"""Evidence of vertical edges from intersecting back-projection rays (Gartshore et al., sec. 5).

Each detected edge defines a ray in the horizontal plane from the camera centre. The rays of the
current frame are intersected with those of the frames kept in a bounded history; every
intersection votes into a grid over its 2.5-sigma area with the paper's Gaussian error model
(eq. 9-10): across each ray the position is Gaussian with a standard deviation that grows with
the range d along the ray,

    sigma(d)^2 = sigma_xy^2 + d^2 (sigma_theta^2 + sigma_bearing^2)

(robot position, robot heading and pixel position uncertainty), and the vote is the product of
the two rays' densities times a colour-consistency weight from the two edges' RGB gradients.

The grid lives in the odometry frame, 10 mm cells (paper), row 0 at the lowest y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mapping.edges import colour_weight, side_weight
from mapping.types import OccupancyGrid

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class VoteParams:
    """Error model and voting settings [m, rad, px]."""

    resolution: float = 0.01  # cell size (paper: 10 mm x 10 mm)
    extent_sigma: float = 2.5  # each intersection votes over its 2.5-sigma area (paper)
    sigma_px: float = 0.5  # edge position in the image [px]
    sigma_xy: float = 0.003  # robot position, per frame [m]
    sigma_theta: float = math.radians(0.1)  # robot heading, per frame [rad]
    # Relative pose uncertainty between the two frames of a pair grows with the distance driven
    # between them (the odometry model: fraction of distance, heading drift per metre).
    odo_frac: float = 0.01
    odo_heading_per_m: float = math.radians(0.5)
    # Colour consistency: the difference of the two RGB gradients, relative to a noise floor plus
    # a fraction of their size (scale-free across contrast), gives w = exp(-d^2 / 2).
    colour_floor: float = 4.0  # [grey levels per column]
    colour_rel: float = 0.25
    min_colour_weight: float = 0.1  # cheaper than any other matching criterion (paper, sec. 6)
    # Departure (addition): side colours. The paper weighs by the gradient only, which changes
    # whenever the background behind an object's silhouette changes as the robot moves (the edge
    # then stops voting with its earlier views). Edges also keep the colours either side; a pair
    # whose colours agree on one side (the object side) is weighted `side_factor` x that side's
    # consistency, if that beats the gradient's weight. With true poses this found more edges
    # (replayed robotd eval runs, office/cluttered/arena seeds 0-4, 131 placeable edges: 58 -> 63
    # found, 21 -> 22 false at side_factor 0.6), but through odometry and positioning the gain was
    # within the run-to-run noise (56 -> 61 found, 25 -> 27 false; office false 1 -> 4: pillar and
    # door-jamb corners placed 50-80 mm off), so it is off by default.
    side_colour: bool = False
    side_floor: float = 5.0  # [grey levels]
    side_rel: float = 0.06
    side_factor: float = 0.6
    # Departures (cost and conditioning; the paper votes every intersection): pairs of nearly
    # parallel rays localise nothing and would smear votes along the ray, so they are skipped
    # below `min_angle`, and a vote area is cut at `max_extent` half-length.
    min_angle: float = math.radians(1.5)
    max_extent: float = 0.3  # [m]
    min_range: float = 0.3  # [m] along both rays
    max_range: float = 8.0  # [m]
    sample_step: float = 1.0  # max vote-area sampling step [cells] (bilinear splats)
    history: int = 10  # past frames whose rays the current frame is intersected with
    # Departure (addition): multi-view support. Repetitive textures (stripes, checks) and groups
    # of alike edges make ghost intersections that colour cannot tell apart and that pile up like
    # real edges. Each intersection is checked against the other frames of the history that have
    # it in view from a new direction (see `support`): the support multiplies its vote, and below
    # `min_support` it does not vote at all (an unchecked vote has support 1/2).
    support: bool = True
    support_gate: float = 3.0  # [sigmas] of the bearing check
    support_floor: float = math.radians(0.1)  # [rad] added to the bearing std of the check
    min_support: float = 0.5
    # a check frame with an edge at the bearing but of another colour counts this much (the same
    # edge against a new background); above 0 it let ghosts near silhouettes through in trials
    support_other_colour: float = 0.0


@dataclass(frozen=True, slots=True)
class RayFrame:
    """One frame's back-projection rays in the odometry frame."""

    index: int
    origin: F64  # (2,) camera centre [m]
    direction: F64  # (N, 2) unit directions
    sigma_bearing: F64  # (N,) bearing std from pixel noise [rad]
    gradient: F64  # (N, 3) RGB gradients of the edges
    odometer: float  # distance driven when taken [m]
    yaw: float = 0.0  # optical axis direction [rad]
    hfov: float = 2 * math.pi  # horizontal field of view [rad] (default: sees all around)
    periodic: NDArray[np.bool_] | None = None  # (N,) edges inside a periodic pattern
    sides: F64 | None = None  # (N, 2, 3) colours left and right of the edges

    def __len__(self) -> int:
        return len(self.direction)

    def pattern_rays(self) -> RayFrame:
        """The frame with only its rays of edges inside a periodic pattern."""
        k = np.zeros(len(self), dtype=bool) if self.periodic is None else self.periodic
        return RayFrame(
            self.index, self.origin, self.direction[k], self.sigma_bearing[k], self.gradient[k],
            self.odometer, self.yaw, self.hfov, k[k], None if self.sides is None else self.sides[k],
        )  # fmt: skip

    def angles(self) -> F64:
        """World angle [rad] of every ray."""
        return np.arctan2(self.direction[:, 1], self.direction[:, 0])


@dataclass(frozen=True, slots=True)
class Intersections:
    """Pairwise ray intersections that vote: position, covariance, weight, which rays."""

    point: F64  # (M, 2)
    cov: F64  # (M, 2, 2) [m^2]
    weight: F64  # (M,) colour weight (peak vote)
    ray: NDArray[np.intp]  # (M,) index of the current frame's ray
    frame: NDArray[np.intp]  # (M,) index of the past frame

    def __len__(self) -> int:
        return len(self.weight)


def bearing_sigma(u: F64, u0: float, k: float, sigma_px: float) -> F64:
    """Std [rad] of the bearing atan((u - u0) / k) for a column std `sigma_px`."""
    du = np.asarray(u, dtype=np.float64) - u0
    return sigma_px * k / (k * k + du * du)


def pair_weight(ga: F64, gb: F64, sa: F64 | None, sb: F64 | None, p: VoteParams) -> F64:
    """Colour consistency of edge pairs: gradients (..., 3), side colours (..., 2, 3) or None."""
    w = colour_weight(ga, gb, p.colour_floor, p.colour_rel)
    if not p.side_colour or sa is None or sb is None:
        return w
    return np.maximum(w, p.side_factor * side_weight(sa, sb, p.side_floor, p.side_rel))


def _cross(a: F64, b: F64) -> F64:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def views(
    points: F64,
    gradient: F64,
    frames: list[RayFrame],
    p: VoteParams,
    extra: list[NDArray[np.bool_]] | None = None,
    other_colour: float | None = None,
    sides: F64 | None = None,
) -> tuple[F64, NDArray[np.intp]]:
    """For points (M, 2) of edges with RGB `gradient` (M, 3): in how many `frames` each is in view,
    and how many of those have a ray within `support_gate` sigmas of its bearing (1 for a ray of
    consistent colour, `support_other_colour` for one of another colour).

    `extra`, one mask per frame, further limits which points a frame may count; `other_colour`
    overrides `support_other_colour` (0: count only edges of consistent colour); `sides` (M, 2, 3)
    the points' side colours (see `pair_weight`).
    """
    other = p.support_other_colour if other_colour is None else other_colour
    m = len(points)
    hits = np.zeros(m)
    n_in = np.zeros(m, dtype=np.intp)
    for fi, g in enumerate(frames):
        d = points - g.origin
        ang = np.arctan2(d[:, 1], d[:, 0])
        rel = np.angle(np.exp(1j * (ang - g.yaw)))
        inview = np.abs(rel) < 0.5 * g.hfov - 0.01
        if extra is not None:
            inview &= extra[fi]
        n_in += inview
        if len(g) == 0 or not inview.any():
            continue
        ga = g.angles()
        order = np.argsort(ga)
        sa = ga[order]
        k = np.searchsorted(sa, ang)
        rng = np.hypot(d[:, 0], d[:, 1])
        best = np.zeros(m)
        for kk in (k - 1, k):  # the two rays either side in angle
            j = order[np.clip(kk, 0, len(sa) - 1)]
            diff = np.abs(np.angle(np.exp(1j * (ang - ga[j]))))
            sig = np.sqrt(g.sigma_bearing[j] ** 2 + p.support_floor**2 + (p.sigma_xy / np.maximum(rng, 0.1)) ** 2)
            near = diff / sig <= p.support_gate
            gs = None if g.sides is None else g.sides[j]
            alike = pair_weight(gradient, g.gradient[j], sides, gs, p) >= p.min_colour_weight
            best = np.maximum(best, np.where(near, np.where(alike, 1.0, other), 0.0))
        hits += np.where(inview, best, 0.0)
    return hits, n_in


def support(
    points: F64,
    gradient: F64,
    frames: list[RayFrame],
    partner: NDArray[np.intp],
    cams: tuple[F64, F64],
    p: VoteParams,
    sides: F64 | None = None,
) -> tuple[F64, NDArray[np.intp]]:
    """Multi-view support of intersections (M, 2) whose edge has RGB `gradient` (M, 3).

    A frame checks a point when the point is in its view and the frame sees it at least
    `min_angle` away from both cameras of the pair that made it (`cams`: (2,) current camera and
    (M, 2) partner cameras); a frame near either camera would see any point of that camera's ray
    where the ray's own edge is, and so proves nothing. Returns the support
    (hits + 1/2) / (checks + 1) (1/2 when nothing could check) and the number of checks.
    """
    u_cur = cams[0] - points
    u_cur /= np.linalg.norm(u_cur, axis=1, keepdims=True)
    u_par = cams[1] - points
    u_par /= np.linalg.norm(u_par, axis=1, keepdims=True)
    cos_max = math.cos(p.min_angle)
    masks = []
    for g in frames:
        u_g = g.origin - points
        u_g /= np.maximum(np.linalg.norm(u_g, axis=1, keepdims=True), 1e-9)
        apart = (np.sum(u_g * u_cur, axis=1) < cos_max) & (np.sum(u_g * u_par, axis=1) < cos_max)
        masks.append(apart & (partner != g.index))
    hits, n_in = views(points, gradient, frames, p, masks, sides=sides)
    return (hits + 0.5) / (n_in + 1.0), n_in


def intersect(cur: RayFrame, past: list[RayFrame], p: VoteParams) -> Intersections:
    """Intersections of the current frame's rays with every past frame's rays that vote."""
    pts, infos, ws, rays, frames = [], [], [], [], []
    sin_min = math.sin(p.min_angle)
    for f in past:
        if len(f) == 0 or len(cur) == 0:
            continue
        da = cur.direction[:, None, :]  # (N, 1, 2)
        db = f.direction[None, :, :]  # (1, M, 2)
        sin_a = _cross(da, db)  # (N, M)
        ok = np.abs(sin_a) >= sin_min
        sa = None if cur.sides is None else cur.sides[:, None]
        sb = None if f.sides is None else f.sides[None]
        w = pair_weight(cur.gradient[:, None, :], f.gradient[None, :, :], sa, sb, p)
        ok &= w >= p.min_colour_weight
        ia, ib = np.nonzero(ok)
        if len(ia) == 0:
            continue
        da2, db2, sn = cur.direction[ia], f.direction[ib], sin_a[ia, ib]
        dc = f.origin - cur.origin
        s = _cross(dc[None, :], db2) / sn  # range along the current ray
        t = _cross(dc[None, :], da2) / sn  # range along the past ray
        keep = (s >= p.min_range) & (t >= p.min_range) & (s <= p.max_range) & (t <= p.max_range)
        if not keep.any():
            continue
        ia, ib, s, t, da2, db2 = ia[keep], ib[keep], s[keep], t[keep], da2[keep], db2[keep]
        base = abs(cur.odometer - f.odometer)
        # Each frame's own pose error, plus half the relative drift between them on each ray.
        v_xy = p.sigma_xy**2 + 0.5 * (p.odo_frac * base) ** 2
        v_th = p.sigma_theta**2 + 0.5 * (p.odo_heading_per_m * base) ** 2
        va = v_xy + s * s * (v_th + cur.sigma_bearing[ia] ** 2)
        vb = v_xy + t * t * (v_th + f.sigma_bearing[ib] ** 2)
        na = np.stack([-da2[:, 1], da2[:, 0]], axis=1)
        nb = np.stack([-db2[:, 1], db2[:, 0]], axis=1)
        info = (na[:, :, None] * na[:, None, :]) / va[:, None, None] + (nb[:, :, None] * nb[:, None, :]) / vb[
            :, None, None
        ]
        pts.append(cur.origin + s[:, None] * da2)
        infos.append(info)
        ws.append(w[ia, ib])
        rays.append(ia)
        frames.append(np.full(len(ia), f.index, dtype=np.intp))
    if not pts:
        return Intersections(
            np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0), np.zeros(0, np.intp), np.zeros(0, np.intp)
        )
    pt, info, wt = np.concatenate(pts), np.concatenate(infos), np.concatenate(ws)
    ray, frame = np.concatenate(rays), np.concatenate(frames)
    if p.support:
        origins = {f.index: f.origin for f in past}
        par = np.array([origins[int(i)] for i in frame]) if len(frame) else np.zeros((0, 2))
        cs = None if cur.sides is None else cur.sides[ray]
        frac, _ = support(pt, cur.gradient[ray], past, frame, (cur.origin, par), p, cs)
        ok = frac >= p.min_support
        pt, info, wt, ray, frame = pt[ok], info[ok], (wt * frac)[ok], ray[ok], frame[ok]
    return Intersections(pt, _inv2(info), wt, ray, frame)


def _inv2(m: F64) -> F64:
    a, b, c, d = m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1]
    det = a * d - b * c
    out = np.empty_like(m)
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = d / det, -b / det, -c / det, a / det
    return out


def eig2(cov: F64) -> tuple[F64, F64, F64]:
    """Eigen-decomposition of symmetric 2x2 matrices (M, 2, 2): (major var, minor var, major angle)."""
    a, b, d = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    tr, diff = 0.5 * (a + d), 0.5 * (a - d)
    r = np.sqrt(diff * diff + b * b)
    return tr + r, np.maximum(tr - r, 0.0), 0.5 * np.arctan2(2 * b, a - d)


@dataclass(frozen=True, slots=True)
class Patch:
    """Votes of one frame on the cells [r0:r0+rows, c0:c0+cols] of a grid."""

    r0: int
    c0: int
    values: NDArray[np.float32]


_PATTERNS: dict[tuple[int, int, float], tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]] = {}
_SIZES = np.array([3, 5, 7, 9, 13, 17, 25, 33, 49, 65, 97, 129])


def _pattern(na: int, nb: int, ext: float) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    """Sample offsets (in sigmas) on an na x nb lattice inside the ext-sigma ellipse, and weights."""
    key = (na, nb, ext)
    if key not in _PATTERNS:
        ga, gb = np.meshgrid(np.linspace(-ext, ext, na), np.linspace(-ext, ext, nb), indexing="ij")
        za, zb = ga.ravel(), gb.ravel()
        q = za * za + zb * zb
        inside = q <= ext * ext + 1e-9
        _PATTERNS[key] = (
            za[inside].astype(np.float32),
            zb[inside].astype(np.float32),
            np.exp(-0.5 * q[inside]).astype(np.float32),
        )
    return _PATTERNS[key]


def _samples(sigma_cells: F64, ext: float, step: float) -> NDArray[np.intp]:
    """Lattice size per axis: spacing clip(0.8 sigma, 0.5, step) cells, rounded up to a size."""
    spacing = np.clip(0.8 * sigma_cells, 0.5, step)
    n = 2 * ext * sigma_cells / spacing + 1
    i = np.searchsorted(_SIZES, np.minimum(n, _SIZES[-1]))
    return _SIZES[np.minimum(i, len(_SIZES) - 1)]


def stamp(inter: Intersections, resolution: float, origin: tuple[float, float], p: VoteParams) -> Patch | None:
    """Rasterise every intersection's vote (colour weight x Gaussian, unit peak) over its area.

    The area of each vote is sampled on a lattice in its own principal axes, at most
    `sample_step` cells apart (and finer than its sigmas), and each sample adds weight x density x
    (its lattice area in cells) to the cells around it (bilinear), so a cell gets about the vote
    density at its centre. Cell (r, c) has its centre at origin + ((c + 0.5) res, (r + 0.5) res).
    """
    if len(inter) == 0:
        return None
    ext = p.extent_sigma
    lam1, lam2, ang = eig2(inter.cov)
    s1 = np.minimum(np.sqrt(lam1), p.max_extent / ext) / resolution  # [cells]
    s2 = np.minimum(np.sqrt(lam2), p.max_extent / ext) / resolution
    na = _samples(s1, ext, p.sample_step)
    nb = _samples(s2, ext, p.sample_step)
    ca, sa = np.cos(ang), np.sin(ang)
    px = (inter.point[:, 0] - origin[0]) / resolution - 0.5  # continuous cell coordinates
    py = (inter.point[:, 1] - origin[1]) / resolution - 0.5
    fxs, fys, vals = [], [], []
    keys = na * 1000 + nb
    for key in np.unique(keys):
        sel = np.flatnonzero(keys == key)
        a_n, b_n = int(na[sel[0]]), int(nb[sel[0]])
        za, zb, g = _pattern(a_n, b_n, ext)
        # lattice spacing in cells, hence each sample's area in cells^2
        da = 2 * ext / (a_n - 1) * s1[sel]
        db = 2 * ext / (b_n - 1) * s2[sel]
        ax = (s1[sel] * ca[sel]).astype(np.float32)[:, None]
        ay = (s1[sel] * sa[sel]).astype(np.float32)[:, None]
        bx = (s2[sel] * -sa[sel]).astype(np.float32)[:, None]
        by = (s2[sel] * ca[sel]).astype(np.float32)[:, None]
        fxs.append((px[sel].astype(np.float32)[:, None] + za * ax + zb * bx).ravel())
        fys.append((py[sel].astype(np.float32)[:, None] + za * ay + zb * by).ravel())
        # Departure: unit peak instead of eq. 10's 1/(2 pi sigma_a sigma_b): a vote's height then
        # depends on colour consistency only, so one peak threshold holds at every range.
        vals.append(((inter.weight[sel] * da * db).astype(np.float32)[:, None] * g).ravel())
    fx, fy, v = np.concatenate(fxs), np.concatenate(fys), np.concatenate(vals)
    # Departure: bilinear splatting (each sample shared by its 4 nearest cell centres); nearest-cell
    # sampling aliases along the thin vote ridges and makes false sub-peaks.
    c0, r0 = np.floor(fx), np.floor(fy)
    wx, wy = fx - c0, fy - r0
    ci, ri = c0.astype(np.intp), r0.astype(np.intp)
    rmin, cmin = int(ri.min()), int(ci.min())
    rows, cols = int(ri.max()) - rmin + 2, int(ci.max()) - cmin + 2
    flat = (ri - rmin) * cols + (ci - cmin)
    n = rows * cols
    acc = np.bincount(flat, v * (1 - wx) * (1 - wy), n)
    acc += np.bincount(flat + 1, v * wx * (1 - wy), n)
    acc += np.bincount(flat + cols, v * (1 - wx) * wy, n)
    acc += np.bincount(flat + cols + 1, v * wx * wy, n)
    return Patch(rmin, cmin, acc.astype(np.float32).reshape(rows, cols))


class EvidenceGrid:
    """Accumulated votes in the odometry frame; grows to hold new votes (up to `max_size`)."""

    def __init__(self, resolution: float = 0.01, half_size: float = 4.0, max_size: float = 40.0) -> None:
        n = round(2 * half_size / resolution)
        self.resolution = resolution
        self.origin = (-n / 2 * resolution, -n / 2 * resolution)
        self.data = np.zeros((n, n), dtype=np.float32)
        self.max_cells = round(max_size / resolution)
        self._box: tuple[int, int, int, int] | None = None  # rows [r0, r1) x cols [c0, c1) with votes

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.data.shape[0]), int(self.data.shape[1]))

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """Row and column of the cell holding (x, y)."""
        return (
            math.floor((y - self.origin[1]) / self.resolution),
            math.floor((x - self.origin[0]) / self.resolution),
        )

    def centre_of(self, r: float, c: float) -> tuple[float, float]:
        return (self.origin[0] + (c + 0.5) * self.resolution, self.origin[1] + (r + 0.5) * self.resolution)

    def _grow(self, r0: int, c0: int, r1: int, c1: int) -> tuple[int, int]:
        """Make cells [r0, r1) x [c0, c1) (current indices) exist; returns the index shift."""
        rows, cols = self.shape
        margin = round(1.0 / self.resolution)
        pad_lo_r = max(0, -r0 + margin) if r0 < 0 else 0
        pad_lo_c = max(0, -c0 + margin) if c0 < 0 else 0
        pad_hi_r = max(0, r1 - rows + margin) if r1 > rows else 0
        pad_hi_c = max(0, c1 - cols + margin) if c1 > cols else 0
        if not (pad_lo_r or pad_lo_c or pad_hi_r or pad_hi_c):
            return 0, 0
        if rows + pad_lo_r + pad_hi_r > self.max_cells or cols + pad_lo_c + pad_hi_c > self.max_cells:
            return 0, 0  # at the size limit: votes outside are dropped
        self.data = np.pad(self.data, ((pad_lo_r, pad_hi_r), (pad_lo_c, pad_hi_c)))
        if self._box is not None:
            r0, r1, c0, c1 = self._box
            self._box = (r0 + pad_lo_r, r1 + pad_lo_r, c0 + pad_lo_c, c1 + pad_lo_c)
        self.origin = (
            self.origin[0] - pad_lo_c * self.resolution,
            self.origin[1] - pad_lo_r * self.resolution,
        )
        return pad_lo_r, pad_lo_c

    def add(self, patch: Patch, grid_origin: tuple[float, float]) -> Patch:
        """Add a patch stamped against `grid_origin`; returns it in the grid's current indices."""
        dr = round((grid_origin[1] - self.origin[1]) / self.resolution)
        dc = round((grid_origin[0] - self.origin[0]) / self.resolution)
        r0, c0 = patch.r0 + dr, patch.c0 + dc
        h, w = patch.values.shape
        sr, sc = self._grow(r0, c0, r0 + h, c0 + w)
        r0, c0 = r0 + sr, c0 + sc
        rows, cols = self.shape
        a0, b0 = max(r0, 0), max(c0, 0)
        a1, b1 = min(r0 + h, rows), min(c0 + w, cols)
        if a1 > a0 and b1 > b0:
            self.data[a0:a1, b0:b1] += patch.values[a0 - r0 : a1 - r0, b0 - c0 : b1 - c0]
            bx = self._box
            self._box = (
                (a0, a1, b0, b1) if bx is None else (min(bx[0], a0), max(bx[1], a1), min(bx[2], b0), max(bx[3], b1))
            )
        return Patch(r0, c0, patch.values)

    def to_occupancy(self, scale: float, pad: int = 5) -> OccupancyGrid:
        """The evidence as a probability-like grid, cropped to the cells with evidence.

        p = 0.5 + 0.5 (1 - exp(-E / scale)): 0.5 where there is no evidence (unknown), towards
        1 where votes pile up. This grid holds evidence of vertical edges only, not of free space,
        so no cell falls below 0.5; `scale` is the evidence at which p = 0.82.
        """
        if self._box is None:
            return OccupancyGrid(np.full((1, 1), 0.5, np.float32), self.resolution, self.origin)
        r0, r1 = max(0, self._box[0] - pad), min(self.shape[0], self._box[1] + pad)
        c0, c1 = max(0, self._box[2] - pad), min(self.shape[1], self._box[3] + pad)
        prob = self.data[r0:r1, c0:c1] * np.float32(-1.0 / scale)
        np.exp(prob, out=prob)
        prob *= np.float32(-0.5)
        prob += np.float32(1.0)
        org = (self.origin[0] + c0 * self.resolution, self.origin[1] + r0 * self.resolution)
        return OccupancyGrid(prob, self.resolution, org)
