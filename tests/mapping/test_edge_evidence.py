"""Ray intersection voting with the Gaussian error model (Gartshore et al., sec. 5)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from mapping.edges import DetectorParams, colour_weight, detect_vertical_edges
from mapping.evidence import (
    EvidenceGrid,
    Patch,
    RayFrame,
    VoteParams,
    bearing_sigma,
    eig2,
    intersect,
    pair_weight,
    stamp,
)


def _frame(idx: int, origin: Any, points: Any, grads: Any, odometer: float = 0.0, sb: float = 1e-3) -> RayFrame:
    o = np.asarray(origin, float)
    d = np.asarray(points, float) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return RayFrame(idx, o, d, np.full(len(d), sb), np.asarray(grads, float), odometer)


def test_intersection_lies_on_the_point_with_the_error_model_covariance() -> None:
    p = VoteParams(support=False)
    pt = np.array([[2.0, 1.0]])
    g = np.array([[40.0, -10.0, 5.0]])
    a = _frame(1, (0.0, 0.0), pt, g, 0.5)
    b = _frame(0, (0.0, -0.5), pt, g, 0.0)
    inter = intersect(a, [b], p)
    assert len(inter) == 1
    np.testing.assert_allclose(inter.point[0], pt[0], atol=1e-9)
    assert inter.weight[0] == 1.0  # identical gradients
    # the covariance is the inverse of the two rays' across-ray informations (eq. 9-10)
    sa, sb = 1e-3, 1e-3
    da, db = np.linalg.norm(pt[0] - a.origin), np.linalg.norm(pt[0] - b.origin)
    v_xy = p.sigma_xy**2 + 0.5 * (p.odo_frac * 0.5) ** 2
    v_th = p.sigma_theta**2 + 0.5 * (p.odo_heading_per_m * 0.5) ** 2
    va, vb = v_xy + da**2 * (v_th + sa**2), v_xy + db**2 * (v_th + sb**2)
    na = np.array([-a.direction[0, 1], a.direction[0, 0]])
    nb = np.array([-b.direction[0, 1], b.direction[0, 0]])
    info = np.outer(na, na) / va + np.outer(nb, nb) / vb
    np.testing.assert_allclose(inter.cov[0], np.linalg.inv(info), rtol=1e-9)
    # elongated along the rays (small intersection angle), its major axis near the ray direction
    lam1, lam2, ang = eig2(inter.cov)
    assert lam1[0] > 4 * lam2[0]
    mean_dir = math.atan2(*(a.direction[0] + b.direction[0])[::-1])
    assert abs(math.remainder(ang[0] - mean_dir, math.pi)) < math.radians(10)


def test_rays_that_do_not_vote() -> None:
    p = VoteParams(support=False)
    g = np.array([[40.0, 0.0, 0.0]])
    a = _frame(1, (0.0, 0.0), [[3.0, 0.0]], g, 0.1)
    behind = _frame(0, (0.0, 1.0), [[-3.0, -1.0]], g)  # meets a's ray behind both cameras
    parallel = _frame(0, (0.0, 0.1), [[3.0, 0.1]], g)
    opposite_colour = _frame(0, (0.5, -1.0), [[3.0, 0.0]], -g)
    assert len(intersect(a, [behind], p)) == 0
    assert len(intersect(a, [parallel], p)) == 0
    assert len(intersect(a, [opposite_colour], p)) == 0
    assert len(intersect(a, [_frame(0, (0.5, -1.0), [[3.0, 0.0]], g)], p)) == 1


def test_colour_weight_is_scale_free_and_penalises_different_gradients() -> None:
    g = np.array([30.0, 10.0, -20.0])
    assert colour_weight(g, g, 4.0, 0.25) == 1.0
    assert colour_weight(g, 1.1 * g, 4.0, 0.25) > 0.8
    assert colour_weight(10 * g, 11 * g, 4.0, 0.25) > 0.8
    assert colour_weight(g, -g, 4.0, 0.25) < 1e-3
    assert colour_weight(g, np.array([30.0, -40.0, -20.0]), 4.0, 0.25) < 0.1


def test_bearing_sigma_grows_towards_the_centre() -> None:
    s = bearing_sigma(np.array([320.0, 600.0]), 320.0, 554.0, 0.5)
    assert s[0] == 0.5 / 554.0 and s[1] < s[0]


def test_stamp_peaks_at_intersections_with_unit_height_and_grid_accumulates() -> None:
    rng = np.random.default_rng(0)
    p = VoteParams()
    # points seen sideways from a camera moving along x: well-conditioned intersections
    pts = np.array([[0.8, 2.0], [1.6, 2.6], [0.2, 1.5]])
    grads = rng.normal(0, 40, (3, 3))
    frames = [_frame(i, (0.1 * i, 0.0), pts, grads, 0.1 * i) for i in range(8)]
    grid = EvidenceGrid(0.01, half_size=1.0)  # small on purpose: has to grow to hold the votes
    shape0 = grid.shape
    total = 0
    for i in range(1, 8):
        inter = intersect(frames[i], frames[:i], p)
        total += len(inter)
        patch = stamp(inter, grid.resolution, grid.origin, p)
        assert patch is not None
        grid.add(patch, grid.origin)
    assert grid.shape != shape0
    assert total == 3 * 28  # ghost pairs (different points) are dropped by colour
    # each true point is a peak about as high as the number of its pairs (7 * 8 / 2 = 28) times
    # their multi-view support (below 1 for the pairs that few frames could check)
    for x, y in pts:
        r, c = grid.cell_of(x, y)
        win = grid.data[r - 3 : r + 4, c - 3 : c + 4].astype(np.float64)
        assert 10 < win.max() <= 28.5
        # the evidence is centred on the point (weighted centroid of the cells above half the peak)
        w = np.where(win >= 0.5 * win.max(), win, 0.0)
        rr, cc = np.mgrid[r - 3 : r + 4, c - 3 : c + 4]
        cx, cy = grid.centre_of(float((w * rr).sum() / w.sum()), float((w * cc).sum() / w.sum()))
        assert math.hypot(cx - x, cy - y) <= 0.007  # under a cell


def test_ridge_of_one_pair_is_elongated_along_the_rays() -> None:
    p = VoteParams()
    g = np.array([[40.0, 0.0, 0.0]])
    pt = [[3.0, 1.0]]
    grid = EvidenceGrid(0.01, half_size=4.0)
    inter = intersect(_frame(1, (0.4, 0.0), pt, g, 0.4), [_frame(0, (0.0, 0.0), pt, g)], p)
    patch = stamp(inter, grid.resolution, grid.origin, p)
    assert patch is not None
    grid.add(patch, grid.origin)
    ys, xs = np.nonzero(grid.data > 0.01)
    w = grid.data[ys, xs].astype(np.float64)
    cov = np.cov(np.vstack([xs, ys]), aweights=w)
    lam, vec = np.linalg.eigh(cov)
    assert lam[1] > 25 * lam[0]  # along the rays much longer than across
    ray_dir = np.array([3.0, 1.0]) / math.hypot(3.0, 1.0)
    assert abs(vec[:, 1] @ ray_dir) > 0.99
    # the vote is cut at max_extent along its long axis (departure from the paper, documented)
    extent = np.ptp(np.vstack([xs, ys]).T @ vec[:, 1]) * grid.resolution
    assert extent <= 2 * p.max_extent + 0.03


def test_grid_output_is_probability_like_and_cropped() -> None:
    grid = EvidenceGrid(0.01, half_size=2.0)
    r, c = grid.cell_of(0.5, 0.25)
    grid.add(Patch(r, c, np.array([[10.0]], np.float32)), grid.origin)
    occ = grid.to_occupancy(scale=10.0, pad=3)
    assert occ.prob.shape == (7, 7)
    assert occ.prob.min() == 0.5
    assert abs(occ.prob.max() - (1 - 0.5 * math.exp(-1))) < 1e-6
    xs, ys = occ.cell_centres()
    i = np.unravel_index(np.argmax(occ.prob), occ.prob.shape)
    assert abs(xs[i] - 0.505) < 1e-9 and abs(ys[i] - 0.255) < 1e-9
    empty = EvidenceGrid(0.01, half_size=1.0).to_occupancy(10.0)
    assert empty.prob.shape == (1, 1) and empty.prob[0, 0] == 0.5


def test_multi_view_support_suppresses_ghosts_of_alike_edges() -> None:
    # a row of alike edges (same colour change), like stripes, seen while driving past: every ray
    # meets every other point's rays, and colour cannot tell them apart
    pts = np.column_stack([np.linspace(0.0, 1.2, 7), np.full(7, 2.5)])
    grads = np.tile([[60.0, -20.0, 10.0]], (7, 1))
    frames = [_frame(i, (0.12 * i - 0.6, 0.0), pts, grads, 0.12 * i, sb=8e-4) for i in range(10)]

    def evidence(p: VoteParams) -> tuple[float, float, int]:
        grid = EvidenceGrid(0.01, half_size=4.0)
        n = 0
        for i in range(1, 10):
            inter = intersect(frames[i], frames[max(0, i - p.history) : i], p)
            n += len(inter)
            patch = stamp(inter, grid.resolution, grid.origin, p)
            if patch is not None:
                grid.add(patch, grid.origin)
        near = np.zeros(grid.shape, dtype=bool)
        for x, y in pts:
            r, c = grid.cell_of(x, y)
            near[r - 6 : r + 7, c - 6 : c + 7] = True
        return float(grid.data[near].sum()), float(grid.data[~near].sum()), n

    on0, off0, n0 = evidence(VoteParams(support=False))
    on1, off1, n1 = evidence(VoteParams())
    assert off0 > 4 * on0  # without the check, most evidence is on ghosts
    assert off1 < 0.25 * off0 and n1 < 0.5 * n0  # the check drops most ghost votes
    assert on1 > 0.8 * on0  # and the true points keep nearly all of theirs


def test_side_colours_keep_an_edge_voting_when_its_background_changes() -> None:
    # an object (right side, RGB 60,64,78) first against a light wall, later against a dark box
    obj = np.array([60.0, 64.0, 78.0])
    s0 = np.array([[[120.0, 124.0, 114.0], obj]])
    s1 = np.array([[[20.0, 20.0, 20.0], obj]])
    g0, g1 = s0[:, 1] - s0[:, 0], s1[:, 1] - s1[:, 0]
    assert colour_weight(g0, g1, 4.0, 0.25)[0] < 0.01  # the gradient flips: no vote (paper)
    on = VoteParams(support=False, side_colour=True)
    assert pair_weight(g0, g1, s0, s1, on)[0] == pytest.approx(on.side_factor, abs=1e-9)
    assert pair_weight(g0, g1, s0, s1, VoteParams(side_colour=False))[0] < 0.01
    # nothing alike on either side: still no vote
    s2 = np.array([[[20.0, 20.0, 20.0], [200.0, 180.0, 40.0]]])
    assert pair_weight(g0, s2[:, 1] - s2[:, 0], s0, s2, on)[0] < 0.01
    a = _frame(1, (0.0, 0.0), [[3.0, 0.0]], g1, 0.1)
    b = _frame(0, (0.5, -1.0), [[3.0, 0.0]], g0)
    assert len(intersect(a, [b], on)) == 0  # frames without side colours: gradient only
    a = dataclasses.replace(a, sides=s1)
    b = dataclasses.replace(b, sides=s0)
    hit = intersect(a, [b], on)
    assert len(hit) == 1 and hit.weight[0] == pytest.approx(on.side_factor, abs=1e-6)
    assert len(intersect(a, [b], VoteParams(support=False))) == 0


def test_detector_reports_the_colours_either_side() -> None:
    img = np.zeros((60, 100, 3), np.uint8)
    img[:, :50] = (30, 60, 90)  # BGR
    img[:, 50:] = (200, 150, 100)
    e = detect_vertical_edges(img, DetectorParams(), 30.0)
    assert len(e) == 1 and e.sides is not None
    np.testing.assert_allclose(e.sides[0], [[90, 60, 30], [100, 150, 200]], atol=1e-6)  # RGB
    assert e.unambiguous().sides is not None
