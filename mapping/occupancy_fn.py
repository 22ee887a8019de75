"""Occupancy of one scan as an ALN function of (pan, height, range), and a voxel-grid baseline.

From armstrong-boticelli.txt, "Building a sensor model" and "Change of coordinates": each 3-D
point A registered at distance r with evidence m gives five training samples (fig. 3b): two with
evidence m either side of A (depth error), two with lower evidence nearer the camera along the ray
(occupancy decreasing towards the camera) and one at the centre of the robot with evidence 0.
Samples are expressed in the coordinates of fig. 3a, relative to the PTU centre: pan angle
[rad, robot frame, 0 = forward], height h and distance r. The ALN fit is forced monotonic
increasing in r, with bounded slopes in pan and height, so it can be inverted to r = F^-1(pan, h,
m) for map extraction.

Departures, all documented where they are used: units are metres, not decimetres (the slope
bounds are per metre); the "centre of the robot" sample is placed on the robot's vertical axis at
the height of A (so the free line at every height starts at the axis); the two evidence-m samples
sit at +-k sigma_r of the stereo depth uncertainty; samples near pan = +-pi are repeated across the
seam (pan is not periodic for the ALN); the postprocessing that zeroes occupancy behind surfaces
is omitted, as the paper allows when the model serves map extraction only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from mapping.aln import ALN, ALNTrainConfig, TrainReport

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SensorModel:
    """Where the five training samples of a registered point go, and their evidence."""

    k_sigma: float = 1.5  # evidence-m samples at r +- max(k sigma_r, min_halfwidth)
    min_halfwidth: float = 0.015  # [m]
    max_halfwidth: float = 0.25  # [m]
    ramp: float = 0.01  # first lower sample this much nearer than A - halfwidth [m]
    ramp_level: float = 0.5  # ... with evidence ramp_level * m
    free_gap: float = 0.05  # second lower sample this much nearer again [m]
    free_level: float = 0.0  # ... with evidence free_level * m
    extra_free: int = 2  # free samples added along each ray beyond the paper's five
    floor_z: float = 0.05  # points below this height [m] are floor: only their ray's free samples count


@dataclass(frozen=True, slots=True)
class OccupancyParams:
    sensor: SensorModel = field(default_factory=SensorModel)
    # weight bounds on (pan [1/rad], h [1/m], r [1/m]); r strictly positive = strongly monotonic
    slope_pan: float = 5.0
    slope_h: float = 10.0
    slope_r: tuple[float, float] = (0.02, 25.0)
    seam_pad: float = math.radians(20)  # samples this close to the seam are mirrored across it
    # pan [rad] at which the (non-periodic) ALN input wraps round; pi, behind the robot, is where the
    # scan is thinnest (only the outer halves of the end images see it)
    seam: float = math.pi
    free_weight: float = 1.0  # least-squares weight of the zero-evidence (free space) samples
    train: ALNTrainConfig = field(default_factory=lambda: ALNTrainConfig(rmse=0.08, max_epochs=20, max_leaves=240))
    # `OccupancyTrainer` with the scan's pair count (the default, see there): the paper's batch fit
    # (`train.max_epochs`) runs once the scan holds all but `prefit_last` pairs, during the LOOK, and
    # THINK trains `final_epochs` more over the whole scan. 0 = the batch fit in THINK only.
    prefit_last: int = 1
    final_epochs: int = 1
    # or: `pair_epochs` after each pair's samples on all the scan's samples so far, then
    # `final_epochs` at the end (measured with 3 + 1: THINK 45 ms but some scans fit clearly worse)
    pair_epochs: int = 0


@dataclass(frozen=True, slots=True)
class ScanFrame:
    """The PTU-centred frame of a scan: PTU centre in odometry coordinates and robot heading."""

    centre: F64  # (3,) [m]
    heading: float  # [rad]

    def to_phr(self, points: F64) -> F64:
        """Odometry points (N, 3) -> (pan [rad], h [m], r [m]) (N, 3)."""
        d = np.asarray(points, dtype=np.float64) - self.centre
        c, s = math.cos(self.heading), math.sin(self.heading)
        x = c * d[:, 0] + s * d[:, 1]
        y = -s * d[:, 0] + c * d[:, 1]
        return np.column_stack([np.arctan2(y, x), d[:, 2], np.linalg.norm(d, axis=1)])

    def from_phr(self, phr: F64) -> F64:
        """(pan, h, r) (N, 3) -> odometry points (N, 3); r < |h| is taken as on the axis."""
        pan, h, r = phr[:, 0], phr[:, 1], phr[:, 2]
        d = np.sqrt(np.maximum(r**2 - h**2, 0.0))
        a = pan + self.heading
        return self.centre + np.column_stack([d * np.cos(a), d * np.sin(a), h])


def training_samples(
    frame: ScanFrame,
    cameras: F64,
    points: F64,
    evidence: F64,
    sigma_r: F64,
    model: SensorModel,
) -> tuple[F64, F64]:
    """Five samples per point (fig. 3b): inputs (M, 3) in (pan, h, r) and targets (M,), M <= 5N."""
    cam = np.broadcast_to(np.asarray(cameras, dtype=np.float64), points.shape)
    ray = points - cam
    t_a = np.linalg.norm(ray, axis=1)
    u = ray / np.maximum(t_a, 1e-9)[:, None]
    hw = np.clip(model.k_sigma * sigma_r, model.min_halfwidth, model.max_halfwidth)
    t_near = np.maximum(t_a - hw, 0.6 * t_a)
    t_ramp = np.maximum(t_near - model.ramp, 0.4 * t_a)
    t_free = np.maximum(t_ramp - model.free_gap, 0.2 * t_a)
    cols = [t_a + hw, t_near, t_ramp, t_free]
    m = np.asarray(evidence, dtype=np.float64)
    lvs = [m, m, model.ramp_level * m, model.free_level * m]
    # Departure (optional): extra free samples spread evenly (golden-ratio sequence over the points)
    # along the free part of each ray, so the space the rays crossed is supported everywhere and not
    # only just before the surfaces
    for k in range(model.extra_free):
        g = ((np.arange(len(points)) + 0.5 + k * 0.381966) * 0.6180339887498949) % 1.0
        t_min = np.minimum(0.1 * t_a, t_free)
        cols.append(t_min + g * (t_free - t_min))
        lvs.append(np.zeros_like(m))
    ts = np.stack(cols, axis=1)  # (N, S)
    xyz = cam[:, None, :] + ts[:, :, None] * u[:, None, :]
    phr = frame.to_phr(xyz.reshape(-1, 3)).reshape(len(points), ts.shape[1], 3)
    lv = np.stack(lvs, axis=1)
    # the robot's own axis at A's height is free: (pan_A, h_A, r = |h_A|)
    a_phr = frame.to_phr(points)
    axis = np.column_stack([a_phr[:, 0], a_phr[:, 1], np.abs(a_phr[:, 1])])
    X = np.concatenate([phr, axis[:, None, :]], axis=1)
    y = np.concatenate([lv, np.zeros((len(points), 1))], axis=1)
    # Departure: the floor is traversable, so a floor point says only that its ray is free (the
    # paper's world model keeps it occupied, which would block every polygon height near the floor)
    floor = points[:, 2] < model.floor_z
    y[floor] = 0.0
    keep = np.ones(y.shape, dtype=bool)
    keep[floor, :2] = False
    return X[keep], y[keep]


def pad_seam(X: F64, y: F64, pad: float) -> tuple[F64, F64]:
    """Repeat samples within `pad` of pan = +-pi on the other side of the seam."""
    hi = X[:, 0] > math.pi - pad
    lo = X[:, 0] < -math.pi + pad
    Xh, Xl = X[hi].copy(), X[lo].copy()
    Xh[:, 0] -= 2 * math.pi
    Xl[:, 0] += 2 * math.pi
    return np.concatenate([X, Xh, Xl]), np.concatenate([y, y[hi], y[lo]])


@dataclass
class OccupancyFunction:
    """m_occ = F(pan, h, r) of one scan, its inverse r = F^-1(pan, h, m) and the fit report."""

    frame: ScanFrame
    aln: ALN  # of (pan_input(pan), h, r)
    inverse: ALN  # of (pan_input(pan), h, m)
    report: TrainReport
    n_samples: int
    seam: float = math.pi

    def pan_input(self, pan: F64) -> F64:
        return pan_input(pan, self.seam)

    def occupancy(self, phr: F64) -> F64:
        q = np.array(phr, dtype=np.float64)
        q[:, 0] = self.pan_input(q[:, 0])
        return np.clip(self.aln(q), 0.0, 1.0)

    def free_range(self, pan: F64, h: F64, level: float) -> F64:
        """Distance r [m] from the PTU centre at which occupancy reaches `level`."""
        pan = np.asarray(pan, dtype=np.float64)
        q = np.column_stack(
            [self.pan_input(pan.ravel()), np.broadcast_to(h, pan.shape).ravel(), np.full(pan.size, level)]
        )
        return self.inverse(q).reshape(pan.shape)


def pan_input(pan: F64, seam: float) -> F64:
    """The ALN's pan input: pan [rad] re-wrapped to [-pi, pi) so that it jumps at `seam`."""
    return (np.asarray(pan, dtype=np.float64) - seam) % (2 * math.pi) - math.pi


def _occupancy_aln(params: OccupancyParams) -> ALN:
    """An untrained ALN of (pan, h, r): bounded slopes, strictly increasing in r."""
    lo = np.array([-params.slope_pan, -params.slope_h, params.slope_r[0]])
    hi = np.array([params.slope_pan, params.slope_h, params.slope_r[1]])
    return ALN(3, lo, hi)


def _aln_samples(X: F64, y: F64, params: OccupancyParams) -> tuple[F64, F64, F64]:
    """(pan, h, r) samples as the ALN takes them: pan re-wrapped, padded across the seam, weighted."""
    Xq = np.array(X, dtype=np.float64)
    Xq[:, 0] = pan_input(Xq[:, 0], params.seam)
    Xp, yp = pad_seam(Xq, y, params.seam_pad)
    return Xp, yp, np.where(yp <= 1e-9, params.free_weight, 1.0)


def fit_occupancy(frame: ScanFrame, X: F64, y: F64, params: OccupancyParams) -> OccupancyFunction:
    """Train the monotonic ALN on (pan, h, r) samples in one batch and build its inverse in r."""
    Xp, yp, sw = _aln_samples(X, y, params)
    aln = _occupancy_aln(params)
    report = aln.train(Xp, yp, params.train, sample_weight=sw)
    return OccupancyFunction(frame, aln, aln.invert(2), report, len(yp), params.seam)


class OccupancyTrainer:
    """`fit_occupancy` one stereo pair at a time, so the training runs while the PTU scans.

    Departure (speed): the paper trains the scan's ALN once, on all its samples after the scan (0.6-1 s
    of CPU, most of a THINK). Given the scan's pair count, the same batch fit here runs as soon as
    all but `prefit_last` (1) pairs are in, in the LOOK's worker while the head takes the last
    pair, and `finish` (THINK) trains `final_epochs` (1) more over the whole scan, which fits the
    last pair's sector into the tree. Measured offline on 24 scans (6 arena route poses, 10
    cluttered and 8 office random poses, `evaluate`-style: render, prepare pair by pair, think,
    `polygon_truth`) against the batch fit: THINK's share of the training 24-39 ms median per
    world instead of 540-780 ms, reachable polygon coverage 0.601 against 0.605 mean (arena
    0.763 / 0.766, office 0.592 / 0.579, cluttered 0.511 / 0.528; single scans move by up to 0.2
    either way, as the batch fit itself does under small changes), no polygon holding an
    obstacle either way. 2 final epochs: 0.603 for twice the time; `prefit_last` 2 lost one scan
    (coverage 0.11).

    Without the pair count (or with `prefit_last` 0) it is the batch fit in `finish`; with
    `pair_epochs` > 0 the tree, kept from the pair before, trains that many epochs on all samples
    so far after each pair, then `final_epochs` in `finish` (3 + 1 against the batch: THINK 92 ms
    instead of ~0.9 s in the daemon, reachable coverage 0.723 / 0.713 against 0.736 / 0.724 on
    the arena route and 0.449 against 0.468 in cluttered; some scans fit clearly worse, RMSE
    0.25 against 0.18, coverage 0.41 against 0.66). Either way the result depends only on the
    pairs and their order, never on timing.
    """

    def __init__(self, frame: ScanFrame, params: OccupancyParams, min_points: int = 10, pairs: int = 0) -> None:
        self.frame = frame
        self.params = params
        self.min_points = min_points  # no ALN is trained on fewer points (nothing is known)
        self.pairs = pairs  # pairs the scan will hold (0: unknown, no early batch fit)
        self.aln = _occupancy_aln(params)
        self.report: TrainReport | None = None
        self.n_points = 0
        self._added = 0  # pairs added
        self._prefit = False  # the batch fit ran on the first pairs (`prefit_last`)
        self._X: list[F64] = []
        self._y: list[F64] = []

    def _samples(self) -> tuple[F64, F64, F64]:
        return _aln_samples(np.concatenate(self._X), np.concatenate(self._y), self.params)

    def add(self, X: F64, y: F64, n_points: int) -> None:
        """The samples (from `training_samples`) of one pair's `n_points` points."""
        self._added += 1
        if len(y):
            self._X.append(np.asarray(X, dtype=np.float64))
            self._y.append(np.asarray(y, dtype=np.float64))
            self.n_points += n_points
        if self.n_points < self.min_points:
            return
        p = self.params
        if p.pair_epochs > 0:
            if len(y):
                Xp, yp, sw = self._samples()
                self.report = self.aln.train(Xp, yp, replace(p.train, max_epochs=p.pair_epochs), sample_weight=sw)
        elif p.prefit_last > 0 and self.pairs and self._added == self.pairs - p.prefit_last:
            Xp, yp, sw = self._samples()
            self.report = self.aln.train(Xp, yp, p.train, sample_weight=sw)
            self._prefit = True

    def finish(self) -> OccupancyFunction | None:
        """The scan's occupancy function and its inverse; None with fewer than `min_points` points."""
        if self.n_points < self.min_points:
            return None
        Xp, yp, sw = self._samples()
        p = self.params
        epochs = p.final_epochs if p.pair_epochs > 0 or self._prefit else p.train.max_epochs
        self.report = self.aln.train(Xp, yp, replace(self.params.train, max_epochs=epochs), sample_weight=sw)
        return OccupancyFunction(self.frame, self.aln, self.aln.invert(2), self.report, len(yp), self.params.seam)


# ---- grid baseline ---------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class GridParams:
    """A 3-D log-odds voxel grid centred on the PTU axis, the conventional way (for comparison)."""

    resolution: float = 0.05  # [m]
    half_extent: float = 4.0  # [m] in x and y
    z_max: float = 1.2  # [m] above the floor
    l_occ: float = 1.5  # log-odds added at a registered point (times its evidence)
    l_free: float = -0.4  # log-odds added along the ray before it
    block_p: float = 0.5  # a voxel above this probability blocks a free range


@dataclass
class VoxelGrid:
    logodds: NDArray[np.float32]  # (nz, ny, nx)
    origin: F64  # (3,) odometry coordinates of voxel (0, 0, 0)'s corner
    resolution: float

    @property
    def nbytes(self) -> int:
        return int(self.logodds.nbytes)

    def index(self, pts: F64) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        ijk = np.floor((pts - self.origin) / self.resolution).astype(np.int64)[:, ::-1]  # z, y, x
        ok = np.all((ijk >= 0) & (ijk < np.array(self.logodds.shape)), axis=1)
        flat = np.ravel_multi_index(tuple(np.clip(ijk, 0, np.array(self.logodds.shape) - 1).T), self.logodds.shape)
        return flat, ok


def grid_from_points(
    frame: ScanFrame,
    cameras: F64,
    points: F64,
    evidence: F64,
    sigma_r: F64,
    params: GridParams,
    model: SensorModel,
) -> VoxelGrid:
    """Log-odds update of every voxel along every ray (free), and of the registered voxel (occupied)."""
    n = round(2 * params.half_extent / params.resolution)
    nz = round(params.z_max / params.resolution)
    origin = np.array([frame.centre[0] - params.half_extent, frame.centre[1] - params.half_extent, 0.0])
    grid = VoxelGrid(np.zeros((nz, n, n), np.float32), origin, params.resolution)
    cam = np.broadcast_to(np.asarray(cameras, dtype=np.float64), points.shape)
    ray = points - cam
    t_a = np.linalg.norm(ray, axis=1)
    u = ray / np.maximum(t_a, 1e-9)[:, None]
    hw = np.clip(model.k_sigma * sigma_r, model.min_halfwidth, model.max_halfwidth)
    t_free = np.maximum(t_a - hw, 0.0)
    step = 0.5 * params.resolution
    ns = np.ceil(t_free / step).astype(np.int64)
    ray_id = np.repeat(np.arange(len(points)), ns)
    starts = np.cumsum(ns) - ns
    k = np.arange(ns.sum()) - np.repeat(starts, ns)
    pts = cam[ray_id] + (k * step)[:, None] * u[ray_id]
    flat, ok = grid.index(pts)
    # each voxel once per ray, as a conventional ray walk would
    key = np.unique(ray_id[ok] * grid.logodds.size + flat[ok])
    lo = grid.logodds.reshape(-1)
    np.add.at(lo, key % grid.logodds.size, np.float32(params.l_free))
    oflat, ook = grid.index(points)
    np.add.at(lo, oflat[ook], (params.l_occ * evidence[ook]).astype(np.float32))
    return grid


def grid_free_range(grid: VoxelGrid, frame: ScanFrame, pan: F64, h: float, params: GridParams, r_max: float) -> F64:
    """Horizontal distance from the PTU axis to the first blocking voxel at height h, per pan [m]."""
    block = np.float32(math.log(params.block_p / (1 - params.block_p)))
    step = 0.5 * grid.resolution
    d = np.arange(0.0, r_max, step)
    a = np.asarray(pan, dtype=np.float64)[:, None] + frame.heading
    pts = np.stack(
        [
            frame.centre[0] + d[None, :] * np.cos(a),
            frame.centre[1] + d[None, :] * np.sin(a),
            np.full((len(a), len(d)), frame.centre[2] + h),
        ],
        axis=2,
    ).reshape(-1, 3)
    flat, ok = grid.index(pts)
    hit = (grid.logodds.reshape(-1)[flat] > block) & ok
    hit = hit.reshape(len(a), len(d))
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), len(d))
    return np.minimum(first * step, r_max)
