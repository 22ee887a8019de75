"""Peaks of the evidence grid as Gaussian world features (Gartshore et al., sec. 5.2).

Peaks are searched only where the current frame voted. Each peak becomes a measurement: a
Gaussian whose covariance comes from the newly added votes around it. Measurements are matched
to map features by the Bhattacharyya bound (eq. 11); a match is fused by multiplying the two
densities, otherwise the measurement starts a new feature. A feature's confidence is how often it
was voted for over how often its area was in view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from mapping.edges import colour_weight
from mapping.evidence import EvidenceGrid, Patch
from mapping.types import Feature

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class FeatureParams:
    """Peak detection, matching and confidence settings [m]."""

    peak_min_evidence: float = 3.0  # cumulative evidence (sum of unit-peak votes) for a peak
    peak_min_new: float = 0.5  # votes this frame added around a peak for it to be measured
    nms_radius: float = 0.06  # peaks closer than this are one peak
    window: float = 0.08  # half-size of the window the covariance is measured in
    # [cells] smoothing before peak search (sampling noise of votes). A vote across a ray is often
    # under a cell wide (3 mm robot + pixel error at 1-3 m) and a 1-cell blur halved such thin
    # ridges, so edges seen from few frames (near ones that soon leave the view) never reached
    # `peak_min_evidence`. Measured (edges found / false): robotd eval on office, cluttered and
    # arena (office seeds 0-4, the others 0-2; 101 placeable edges) 1.0: 39/19, 0.5: 44/17, 0:
    # 46/19; the offline office
    # drive (camera 0.55 m, seeds 0-4, 45) 1.0: 25/0, 0.5: 23/2, 0: 21/4. 0.5 is best over both.
    smooth_sigma: float = 0.5
    match_bound: float = 0.05  # Bhattacharyya error bound above which two Gaussians match
    min_sigma: float = 0.003  # floor on a fused feature's std along any axis
    merge_distance: float = 0.03  # features closer than this are merged after an update
    # Reporting: features below these are kept (they may still grow) but not reported.
    report_min_votes: int = 3
    report_min_confidence: float = 0.3
    view_max_range: float = 6.0  # [m] a feature farther than this is not "in view"
    view_min_range: float = 0.4  # [m]
    # Departure (addition): a feature whose votes come mostly from edges inside a periodic pattern
    # (edges.periodic) is texture on a face, not an object boundary: kept, not reported.
    report_max_pattern: float = 0.5  # fraction of its votes
    # Departure (addition): a feature is reported once peaks of the grid were fused into it from at
    # least this many frames (the paper reports a peak as soon as it is voted enough). A peak
    # measured once, from one pair of frames' votes, is the usual ghost of dense texture: the
    # frames' many edges give it votes everywhere, but it does not come back as a peak.
    report_min_fused: int = 2


@dataclass(frozen=True, slots=True)
class Measurement:
    """One peak seen this frame: mean [m], covariance [m^2], new evidence, colour gradient."""

    mean: F64
    cov: F64
    evidence: float
    colour: F64


@dataclass
class Track:
    """A map feature: Gaussian position, votes, times its area was seen, colour, sight lines."""

    id: int
    mean: F64
    cov: F64
    votes: int = 0  # frames with an edge of its colour at its bearing
    seen: int = 0  # frames that had it in view
    pattern_votes: int = 0  # of the votes, those by an edge inside a periodic pattern
    colour: F64 = field(default_factory=lambda: np.zeros(3))
    evidence: float = 0.0
    first: int = 0
    last: int = 0
    views: list[tuple[float, float]] = field(default_factory=list)  # camera xy it was voted from
    areas: list[tuple[int, float]] = field(default_factory=list)  # (frame, 2.5-sigma area [m^2])

    fused: int = 1  # measurements fused into it

    @property
    def confidence(self) -> float:
        return min(1.0, self.votes / max(1, self.seen))

    def to_feature(self) -> Feature:
        c = self.cov
        return Feature(
            x=float(self.mean[0]),
            y=float(self.mean[1]),
            cov=((float(c[0, 0]), float(c[0, 1])), (float(c[1, 0]), float(c[1, 1]))),
            confidence=self.confidence,
            seen=self.votes,
            colour=tuple(float(v) for v in self.colour),
        )


def find_peaks(grid: EvidenceGrid, patch: Patch, p: FeatureParams) -> list[tuple[float, float]]:
    """Sub-cell (row, col) of the evidence peaks inside the area `patch` voted on."""
    res = grid.resolution
    r_nms = max(1, round(p.nms_radius / res))
    rows, cols = grid.shape
    h, w = patch.values.shape
    # search the voted area plus a rim, so a peak at the patch border is compared with its neighbours
    a0, b0 = max(0, patch.r0 - r_nms), max(0, patch.c0 - r_nms)
    a1, b1 = min(rows, patch.r0 + h + r_nms), min(cols, patch.c0 + w + r_nms)
    if a1 <= a0 or b1 <= b0:
        return []
    sub = grid.data[a0:a1, b0:b1]
    sm = np.asarray(cv2.GaussianBlur(sub, (0, 0), p.smooth_sigma) if p.smooth_sigma > 0 else sub, np.float32)
    # a square max filter is separable (fast); the radius is then enforced exactly below
    mx = cv2.dilate(sm, np.ones((2 * r_nms + 1, 2 * r_nms + 1), np.uint8))
    cand = (sm >= mx) & (sm >= p.peak_min_evidence)
    # only peaks inside the voted area
    cand[: max(0, patch.r0 - a0), :] = False
    cand[:, : max(0, patch.c0 - b0)] = False
    cand[patch.r0 + h - a0 :, :] = False
    cand[:, patch.c0 + w - b0 :] = False
    rr, cc = np.nonzero(cand)
    if len(rr) == 0:
        return []
    # plateaus: keep one cell per connected flat top (strongest first, then NMS by distance)
    order = np.argsort(-sm[rr, cc], kind="stable")
    cells: list[tuple[int, int]] = []
    out: list[tuple[float, float]] = []
    for o in order:
        r, c = int(rr[o]), int(cc[o])
        if all((r - q[0]) ** 2 + (c - q[1]) ** 2 > r_nms * r_nms for q in cells):
            cells.append((r, c))
            fr, fc = _subcell(sm, r, c)
            out.append((fr + a0, fc + b0))
    return out


def measure_peaks(
    grid: EvidenceGrid, patch: Patch, peaks: list[tuple[float, float]], colours: list[F64], p: FeatureParams
) -> list[Measurement]:
    """A Gaussian per peak from the votes `patch` added in a window around it."""
    res = grid.resolution
    hw = max(1, round(p.window / res))
    h, w = patch.values.shape
    out: list[Measurement] = []
    floor = (res * res) / 12.0
    for (pr, pc), col in zip(peaks, colours, strict=True):
        r, c = round(pr), round(pc)
        a0, a1 = max(r - hw, patch.r0), min(r + hw + 1, patch.r0 + h)
        b0, b1 = max(c - hw, patch.c0), min(c + hw + 1, patch.c0 + w)
        if a1 <= a0 or b1 <= b0:
            continue
        v = patch.values[a0 - patch.r0 : a1 - patch.r0, b0 - patch.c0 : b1 - patch.c0].astype(np.float64)
        mass = float(v.sum())
        if mass < p.peak_min_new:
            continue
        ys = grid.origin[1] + (np.arange(a0, a1) + 0.5) * res
        xs = grid.origin[0] + (np.arange(b0, b1) + 0.5) * res
        wx, wy = v.sum(axis=0), v.sum(axis=1)
        mx, my = float(wx @ xs) / mass, float(wy @ ys) / mass
        dx, dy = xs - mx, ys - my
        cxx = float(wx @ (dx * dx)) / mass + floor
        cyy = float(wy @ (dy * dy)) / mass + floor
        cxy = float(dy @ v @ dx) / mass
        # Departure: the mean is the peak of the accumulated evidence (sub-cell), not of this
        # frame's votes alone, which scatter more; the covariance is from this frame's votes (paper).
        mean = np.array(grid.centre_of(pr, pc))
        out.append(Measurement(mean, np.array([[cxx, cxy], [cxy, cyy]]), mass, col))
    return out


def _subcell(data: NDArray[np.float32], r: int, c: int) -> tuple[float, float]:
    """Sub-cell peak position: a Gaussian (parabola in log) through the peak and its neighbours."""
    rows, cols = data.shape
    if not (0 < r < rows - 1 and 0 < c < cols - 1):
        return float(r), float(c)

    def off(a: float, b: float, c_: float) -> float:
        if min(a, b, c_) > 0:
            a, b, c_ = math.log(a), math.log(b), math.log(c_)
        den = a - 2 * b + c_
        return 0.0 if den >= 0 else max(-0.5, min(0.5, 0.5 * (a - c_) / den))

    d = data.astype(np.float64)
    return (
        r + off(float(d[r - 1, c]), float(d[r, c]), float(d[r + 1, c])),
        c + off(float(d[r, c - 1]), float(d[r, c]), float(d[r, c + 1])),
    )


def bhattacharyya_bound(m1: F64, c1: F64, m2: F64, c2: F64, p1: float = 0.5, p2: float = 0.5) -> float:
    """Bhattacharyya bound on the error of telling two Gaussians apart (Fukunaga; paper eq. 11)."""
    cm = 0.5 * (c1 + c2)
    d = m2 - m1
    mu = 0.125 * float(d @ np.linalg.solve(cm, d)) + 0.5 * math.log(
        np.linalg.det(cm) / math.sqrt(np.linalg.det(c1) * np.linalg.det(c2))
    )
    return math.sqrt(p1 * p2) * math.exp(-mu)


def fuse(m1: F64, c1: F64, m2: F64, c2: F64) -> tuple[F64, F64]:
    """Product of two Gaussian densities (renormalised): information-weighted mean and covariance."""
    i1, i2 = np.linalg.inv(c1), np.linalg.inv(c2)
    c = np.linalg.inv(i1 + i2)
    return c @ (i1 @ m1 + i2 @ m2), 0.5 * (c + c.T)


def ellipse_area(cov: F64, k: float = 2.5) -> float:
    """Area [m^2] of the k-sigma ellipse of a covariance (paper fig. 7: 2.5 sigma)."""
    return math.pi * k * k * math.sqrt(max(0.0, float(np.linalg.det(cov))))


def _floor_cov(c: F64, min_sigma: float) -> F64:
    w, v = np.linalg.eigh(c)
    w = np.maximum(w, min_sigma * min_sigma)
    return (v * w) @ v.T


class FeatureMap:
    """The feature tracks of one map."""

    def __init__(self, params: FeatureParams) -> None:
        self.params = params
        self.tracks: list[Track] = []
        self._next = 0

    def __len__(self) -> int:
        return len(self.tracks)

    def means(self) -> F64:
        return np.array([t.mean for t in self.tracks]).reshape(-1, 2)

    def update(self, meas: list[Measurement], frame: int, camera_xy: F64) -> list[int]:
        """Match measurements to tracks, fuse or add; returns the track id per measurement."""
        p = self.params
        ids: list[int] = []
        used: set[int] = set()
        # most evidence first, so a strong measurement claims its track before a weak neighbour
        for m in sorted(meas, key=lambda q: -q.evidence):
            best, best_b = -1, p.match_bound
            for j, t in enumerate(self.tracks):
                if j in used or np.sum((t.mean - m.mean) ** 2) > 0.09:
                    continue
                b = bhattacharyya_bound(m.mean, m.cov, t.mean, t.cov)
                if b > best_b:
                    best, best_b = j, b
            if best >= 0:
                t = self.tracks[best]
                t.mean, t.cov = fuse(t.mean, t.cov, m.mean, m.cov)
                t.cov = _floor_cov(t.cov, p.min_sigma)
                t.colour = (t.fused * t.colour + m.colour) / (t.fused + 1)
                t.fused += 1
                t.evidence += m.evidence
                t.last = frame
                t.views.append((float(camera_xy[0]), float(camera_xy[1])))
                t.areas.append((frame, ellipse_area(t.cov)))
                used.add(best)
                ids.append(t.id)
            else:
                t = Track(
                    id=self._next,
                    mean=m.mean.copy(),
                    cov=_floor_cov(m.cov, p.min_sigma),
                    colour=m.colour.copy(),
                    evidence=m.evidence,
                    first=frame,
                    last=frame,
                    views=[(float(camera_xy[0]), float(camera_xy[1]))],
                )
                t.areas.append((frame, ellipse_area(t.cov)))
                self._next += 1
                self.tracks.append(t)
                used.add(len(self.tracks) - 1)
                ids.append(t.id)
        self._merge()
        return ids

    def _merge(self) -> None:
        """Fuse tracks that have converged onto one another."""
        p = self.params
        i = 0
        while i < len(self.tracks):
            a = self.tracks[i]
            j = i + 1
            while j < len(self.tracks):
                b = self.tracks[j]
                if np.sum((a.mean - b.mean) ** 2) < p.merge_distance**2:
                    a.mean, a.cov = fuse(a.mean, a.cov, b.mean, b.cov)
                    a.cov = _floor_cov(a.cov, p.min_sigma)
                    a.colour = (a.fused * a.colour + b.fused * b.colour) / (a.fused + b.fused)
                    a.fused += b.fused
                    # both counted the same frames: keep the better-supported count
                    if b.votes * max(1, a.seen) > a.votes * max(1, b.seen):
                        a.votes, a.seen, a.pattern_votes = b.votes, b.seen, b.pattern_votes
                    a.evidence += b.evidence
                    a.first, a.last = min(a.first, b.first), max(a.last, b.last)
                    a.views.extend(b.views)
                    del self.tracks[j]
                else:
                    j += 1
            i += 1

    def count(
        self, voted: NDArray[np.intp] | F64, inview: NDArray[np.intp], pattern: NDArray[np.intp] | F64 | None = None
    ) -> None:
        """Add frames that voted for each track (an edge of its colour at its bearing) and frames
        that had its area in view, aligned with `tracks`; `pattern`: of the votes, those by an edge
        inside a periodic pattern."""
        pat = np.zeros(len(self.tracks)) if pattern is None else pattern
        for t, v, n, q in zip(self.tracks, voted, inview, pat, strict=True):
            t.votes += round(float(v))
            t.seen += int(n)
            t.pattern_votes += min(round(float(q)), round(float(v)))

    def report(self) -> list[Feature]:
        """Features confirmed enough to be in the map."""
        p = self.params
        return [
            t.to_feature()
            for t in self.tracks
            if t.votes >= p.report_min_votes and t.confidence >= p.report_min_confidence
        ]


def peak_colours(
    grid: EvidenceGrid, peaks: list[tuple[float, float]], origin: F64, directions: F64, gradients: F64, res: float
) -> list[F64]:
    """The gradient of the current frame's edge whose ray passes nearest each peak."""
    out: list[F64] = []
    for r, c in peaks:
        x, y = grid.centre_of(r, c)
        d = np.array([x, y]) - origin
        if len(directions) == 0:
            out.append(np.zeros(3))
            continue
        perp = np.abs(directions[:, 0] * d[1] - directions[:, 1] * d[0])
        perp[(directions @ d) <= 0] = np.inf
        out.append(gradients[int(np.argmin(perp))].copy())
    return out


def colour_match(a: F64, b: F64, floor: float = 4.0, rel: float = 0.25) -> float:
    """Colour-consistency weight of two gradients (see evidence.colour_weight)."""
    return float(colour_weight(a, b, floor, rel))
