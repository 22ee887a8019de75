"""Occupancy function of a scan: fig. 3b training samples, the monotonic ALN fit and its inverse, grid baseline."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from mapping.navpoly import horizontal
from mapping.occupancy_fn import (
    GridParams,
    OccupancyFunction,
    OccupancyParams,
    OccupancyTrainer,
    ScanFrame,
    SensorModel,
    fit_occupancy,
    grid_free_range,
    grid_from_points,
    pad_seam,
    training_samples,
)

FRAME = ScanFrame(np.array([1.0, 2.0, 0.75]), 0.4)  # PTU centre in odometry, robot heading


def _room(n: int = 700, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points on a wall at horizontal distance D(pan) = 1.4 + 0.4 cos(pan) around the PTU, and their cameras."""
    rng = np.random.default_rng(seed)
    pan = rng.uniform(-math.pi, math.pi, n)
    d = 1.4 + 0.4 * np.cos(pan)
    z = rng.uniform(0.2, 0.7, n)
    a = pan + FRAME.heading
    pts = np.column_stack([FRAME.centre[0] + d * np.cos(a), FRAME.centre[1] + d * np.sin(a), z])
    cams = np.column_stack([FRAME.centre[0] + 0.19 * np.cos(a), FRAME.centre[1] + 0.19 * np.sin(a), np.full(n, 0.65)])
    return cams, pts, d


def test_frame_round_trip() -> None:
    phr = np.array([[0.3, -0.2, 1.5], [-2.0, 0.1, 0.7]])
    np.testing.assert_allclose(FRAME.to_phr(FRAME.from_phr(phr)), phr, atol=1e-12)


def test_five_samples_per_point_along_its_ray() -> None:
    cams, pts, _ = _room(3)
    model = SensorModel(extra_free=0)
    X, y = training_samples(FRAME, cams, pts, np.array([0.9, 0.5, 1.0]), np.full(3, 0.01), model)
    assert X.shape == (15, 3)
    y5 = y.reshape(3, 5)
    np.testing.assert_allclose(y5[:, 0], [0.9, 0.5, 1.0])  # beyond A: evidence m
    np.testing.assert_allclose(y5[:, 1], [0.9, 0.5, 1.0])  # before A: evidence m
    np.testing.assert_allclose(y5[:, 2], model.ramp_level * np.array([0.9, 0.5, 1.0]))
    assert np.all(y5[:, 3:] == 0.0)  # nearer the camera, and the robot's axis
    X5 = X.reshape(3, 5, 3)
    r_a = FRAME.to_phr(pts)[:, 2]
    assert np.all(X5[:, 0, 2] > r_a) and np.all(X5[:, 1, 2] < r_a)
    assert np.all(np.diff(X5[:, :4, 2], axis=1) < 0)  # ordered towards the camera
    np.testing.assert_allclose(X5[:, 4, 2], np.abs(X5[:, 4, 1]))  # on the robot's axis: r = |h|
    # the four ray samples lie on the ray from the camera through A
    back = FRAME.from_phr(X5[:, :4].reshape(-1, 3)).reshape(3, 4, 3)
    u = (pts - cams) / np.linalg.norm(pts - cams, axis=1, keepdims=True)
    off = back - cams[:, None, :]
    cross = np.linalg.norm(np.cross(off, u[:, None, :]), axis=2)
    assert cross.max() < 1e-9


def test_floor_points_only_free_their_ray_and_extra_free_samples() -> None:
    cams, pts, _ = _room(4)
    pts[:2, 2] = 0.0
    _, y = training_samples(FRAME, cams, pts, np.ones(4), np.full(4, 0.01), SensorModel(extra_free=2))
    # floor points: 5 + 2 - 2 samples, all free; wall points: 7 samples
    assert len(y) == 2 * 5 + 2 * 7
    assert np.all(y[:10] == 0.0)
    assert np.count_nonzero(y[10:] == 1.0) == 4


def test_pad_seam_mirrors_pan_near_pi() -> None:
    X = np.array([[3.1, 0.0, 1.0], [0.0, 0.0, 1.0], [-3.1, 0.0, 1.0]])
    Xp, _ = pad_seam(X, np.array([1.0, 2.0, 3.0]), 0.2)
    assert len(Xp) == 5
    assert {round(v, 3) for v in Xp[3:, 0]} == {round(3.1 - 2 * math.pi, 3), round(-3.1 + 2 * math.pi, 3)}


@pytest.fixture(scope="module")
def room_fit() -> tuple[object, np.ndarray]:
    cams, pts, _ = _room()
    X, y = training_samples(FRAME, cams, pts, np.ones(len(pts)), np.full(len(pts), 0.02), SensorModel())
    return fit_occupancy(FRAME, X, y, OccupancyParams()), X


def test_fit_is_monotonic_in_range_with_bounded_slopes(room_fit: tuple[object, np.ndarray]) -> None:
    occ, _ = room_fit
    p = OccupancyParams()
    w = occ.aln.weights  # type: ignore[attr-defined]
    assert np.all(w[:, 2] >= p.slope_r[0] - 1e-12) and np.all(w[:, 2] <= p.slope_r[1] + 1e-12)
    assert np.all(np.abs(w[:, 0]) <= p.slope_pan + 1e-12) and np.all(np.abs(w[:, 1]) <= p.slope_h + 1e-12)
    r = np.linspace(0.3, 3.0, 300)
    for pan in (-2.0, 0.0, 1.0):
        f = occ.aln(np.column_stack([np.full_like(r, pan), np.full_like(r, -0.3), r]))  # type: ignore[attr-defined]
        assert np.all(np.diff(f) > 0)
    assert occ.report.leaves > 3  # type: ignore[attr-defined]


def test_inverse_finds_the_wall(room_fit: tuple[object, np.ndarray]) -> None:
    occ, _ = room_fit
    pans = np.linspace(-math.pi, math.pi, 72, endpoint=False)
    truth = 1.4 + 0.4 * np.cos(pans)
    for h_floor in (0.3, 0.45, 0.6):
        h = h_floor - 0.75
        r = occ.free_range(pans, np.full_like(pans, h), 0.2)  # type: ignore[attr-defined]
        d = horizontal(r, h)
        err = d - truth
        # the 0.2 level sits just before the surface, never far behind it
        assert np.median(err) < 0.0 and np.median(err) > -0.2
        assert np.percentile(np.abs(err), 90) < 0.25
        assert err.max() < 0.15
        # and the inverse agrees with the function
        back = occ.occupancy(np.column_stack([pans, np.full_like(pans, h), r]))  # type: ignore[attr-defined]
        np.testing.assert_allclose(back, 0.2, atol=1e-9)


def _sector_samples(n_sectors: int = 15) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """The room's samples one pan sector at a time, in scan order (what each stereo pair adds)."""
    cams, pts, _ = _room()
    pan = FRAME.to_phr(pts)[:, 0]
    edges = np.linspace(-math.pi, math.pi, n_sectors + 1)
    out = []
    for lo, hi in itertools.pairwise(edges):
        k = (pan >= lo) & (pan < hi)
        X, y = training_samples(
            FRAME, cams[k], pts[k], np.ones(int(k.sum())), np.full(int(k.sum()), 0.02), SensorModel()
        )
        out.append((X, y, int(k.sum())))
    return out


def test_trainer_without_pair_epochs_is_the_batch_fit() -> None:
    parts = _sector_samples()
    params = OccupancyParams()
    assert params.pair_epochs == 0  # the default
    tr = OccupancyTrainer(FRAME, params)
    for X, y, n in parts:
        tr.add(X, y, n)
    occ = tr.finish()
    batch = fit_occupancy(FRAME, np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]), params)
    assert occ is not None
    np.testing.assert_array_equal(occ.aln.weights, batch.aln.weights)


def test_trainer_pair_by_pair_finds_the_wall_like_the_batch_fit() -> None:
    """Epochs after each sector's samples and one refit at the end fit this room as well."""
    parts = _sector_samples()
    params = OccupancyParams(pair_epochs=3, final_epochs=1)
    tr = OccupancyTrainer(FRAME, params)
    assert tr.finish() is None  # nothing added: nothing is known
    for X, y, n in parts:
        tr.add(X, y, n)
    occ = tr.finish()
    assert occ is not None and occ.report.epochs == 1
    _fits_like_the_batch(occ, parts, params)


def test_trainer_with_the_pair_count_fits_before_the_last_pairs_and_refits_at_the_end() -> None:
    """`prefit_last`: the batch fit runs during the LOOK, `finish` only refits (THINK's share)."""
    parts = _sector_samples()
    params = OccupancyParams()  # the default: prefit_last 1, final_epochs 1
    tr = OccupancyTrainer(FRAME, params, pairs=len(parts))
    for X, y, n in parts[:-2]:
        tr.add(X, y, n)
    assert tr.report is None  # not yet
    tr.add(*parts[-2])
    assert tr.report is not None and tr.report.epochs > params.final_epochs  # the batch fit, on all but the last
    tr.add(*parts[-1])
    occ = tr.finish()
    assert occ is not None and occ.report.epochs <= params.final_epochs
    _fits_like_the_batch(occ, parts, params)


def _fits_like_the_batch(occ: OccupancyFunction, parts: list[tuple[np.ndarray, np.ndarray, int]],
                         params: OccupancyParams) -> None:  # fmt: skip
    batch = fit_occupancy(FRAME, np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                          params)  # fmt: skip
    pans = np.linspace(-math.pi, math.pi, 72, endpoint=False)
    truth = 1.4 + 0.4 * np.cos(pans)
    for h_floor in (0.3, 0.45, 0.6):
        h = np.full_like(pans, h_floor - 0.75)
        err = horizontal(occ.free_range(pans, h, 0.2), h) - truth
        err_batch = horizontal(batch.free_range(pans, h, 0.2), h) - truth
        assert np.median(err) < 0.0 and np.median(err) > -0.2 and err.max() < 0.15
        assert np.percentile(np.abs(err), 90) < max(0.25, 1.2 * np.percentile(np.abs(err_batch), 90))
    assert occ.report.rmse < 1.15 * batch.report.rmse


def test_grid_baseline_marks_walls_and_free_rays() -> None:
    cams, pts, _ = _room(6000, seed=2)  # dense: a voxel slice only blocks where points fell
    gp = GridParams()
    grid = grid_from_points(FRAME, cams, pts, np.ones(len(pts)), np.full(len(pts), 0.02), gp, SensorModel())
    assert grid.nbytes == grid.logodds.size * 4
    flat, ok = grid.index(pts)
    assert np.mean(grid.logodds.reshape(-1)[flat[ok]] > 0) > 0.95  # occupied where points were registered
    mid = 0.5 * (cams + pts)
    fm, okm = grid.index(mid)
    assert np.mean(grid.logodds.reshape(-1)[fm[okm]] < 0) > 0.9  # free half way along the rays
    pans = np.linspace(-math.pi, math.pi, 36, endpoint=False)
    fr = grid_free_range(grid, FRAME, pans, 0.45 - 0.75, gp, 6.0)
    truth = 1.4 + 0.4 * np.cos(pans)
    assert np.median(np.abs(fr - truth)) < 0.1
