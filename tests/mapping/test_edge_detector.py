"""Vertical edge detector on the five central scan lines."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mapping.edges import DetectorParams, detect_vertical_edges, edge_bottoms


def _columns_image(
    edges_u: list[float],
    colours: list[tuple[int, int, int]],
    h: int = 480,
    w: int = 640,
    noise: float = 2.0,
    seed: int = 0,
) -> np.ndarray:
    """BGR image of vertical bands (RGB `colours`) with boundaries at sub-pixel columns `edges_u`.

    A boundary at u means pixel centres < u are left of it; a pixel straddling it gets the
    area-weighted mix (box-filtered anti-aliasing, like the sim renderer).
    """
    x = np.arange(w, dtype=np.float64)
    img = np.zeros((w, 3))
    bounds = [-np.inf, *edges_u, np.inf]
    for (a, b), c in zip(itertools.pairwise(bounds), colours, strict=True):
        cover = np.clip(np.minimum(x + 0.5, b) - np.maximum(x - 0.5, a), 0.0, 1.0)
        img += cover[:, None] * np.array(c, float)[None, :]
    out = np.repeat(img[None, :, ::-1], h, axis=0)
    out = out + np.random.default_rng(seed).normal(0.0, noise, out.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


def test_edges_found_at_sub_pixel_positions_with_their_rgb_gradient() -> None:
    us = [100.3, 250.75, 400.5, 520.1]
    cols = [(200, 200, 200), (150, 40, 40), (40, 60, 150), (205, 200, 190), (60, 140, 60)]
    img = _columns_image(us, cols)
    e = detect_vertical_edges(img, DetectorParams(), 239.5)
    assert len(e) == 4
    np.testing.assert_allclose(e.u, us, atol=0.2)
    # the kept gradient is RGB (right minus left), not BGR
    for g, (a, b) in zip(e.gradient, itertools.pairwise(cols), strict=True):
        step = np.array(b, float) - np.array(a, float)
        assert g @ step / (np.linalg.norm(g) * np.linalg.norm(step)) > 0.98
    assert e.v == 240.0


def test_noise_alone_gives_no_edges() -> None:
    img = _columns_image([], [(128, 128, 128)], noise=3.0, seed=1)
    assert len(detect_vertical_edges(img, DetectorParams(), 240)) == 0


def test_only_the_central_lines_are_used() -> None:
    img = _columns_image([320.0], [(50, 50, 50), (200, 200, 200)])
    img[250:, :] = 128  # a change below the central five lines does not matter
    img[:230, :] = 128
    e = detect_vertical_edges(img, DetectorParams(), 240)
    assert len(e) == 1 and abs(e.u[0] - 320.0) < 0.2
    flat = img.copy()
    flat[238:243, :] = 128  # nothing on the central lines: nothing found
    assert len(detect_vertical_edges(flat, DetectorParams(), 240)) == 0


def test_slanted_line_is_rejected_but_vertical_kept() -> None:
    h, w = 480, 640
    img = np.full((h, w, 3), 120, np.uint8)
    rows = np.arange(h)
    for r in rows:
        img[r, 300 + (r - 240) * 3 :] = 220  # a line slanted by 3 px per row
    img[:, 500:] = 30  # and a vertical one
    e = detect_vertical_edges(img, DetectorParams(), 240)
    assert len(e) == 1 and abs(e.u[0] - 500.0) < 0.6
    loose = detect_vertical_edges(img, DetectorParams(line_consistency=0.0), 240)
    assert len(loose) == 2


def test_close_edges_keep_the_stronger() -> None:
    img = _columns_image([300.0, 302.5], [(100, 100, 100), (140, 140, 140), (250, 250, 250)], noise=0.0)
    e = detect_vertical_edges(img, DetectorParams(min_separation=4), 240)
    assert len(e) == 1 and abs(e.u[0] - 302.5) < 1.0


@pytest.mark.parametrize("lines", [1, 3, 5])
def test_line_count_is_a_parameter(lines: int) -> None:
    img = _columns_image([320.4], [(10, 10, 10), (240, 240, 240)])
    e = detect_vertical_edges(img, DetectorParams(lines=lines), 240)
    assert len(e) == 1 and abs(e.u[0] - 320.4) < 0.25


def test_edge_bottom_is_where_the_edge_meets_the_floor() -> None:
    img = _columns_image([200.4, 420.0], [(205, 200, 190), (40, 60, 150), (205, 200, 190)], noise=2.0)
    img[331:, :] = (100, 118, 128)  # floor from row 331 down (BGR)
    img[400:, 400:] = img[400:, 380:400].mean(axis=1, keepdims=True).astype(np.uint8)  # and under the right one
    rows = edge_bottoms(img, np.array([200.4, 420.0, 600.0]), 240)
    assert abs(rows[0] - 330.5) <= 1.0 and abs(rows[1] - 330.5) <= 1.0
    assert np.isnan(rows[2])  # no edge there: nothing to follow
    full = _columns_image([300.0], [(30, 30, 30), (220, 220, 220)])
    assert np.isnan(edge_bottoms(full, np.array([300.0]), 240)[0])  # reaches the image border


def test_edges_inside_a_periodic_pattern_are_flagged_and_its_ends_are_not() -> None:
    # a plain wall, then a striped box (red/white, 10 px stripes, slowly shrinking with perspective)
    # from its corner at 300 to its far corner after ten stripes; a door jamb's edges 17 + 9 px apart
    stripes = [300.0 + sum(10.0 - 0.2 * k for k in range(i)) for i in range(11)]
    us = [80.0, 97.0, 106.0, *stripes]
    wall, red, white, brown, blue = (205, 200, 190), (150, 40, 40), (230, 230, 230), (95, 60, 35), (40, 70, 140)
    cols = [wall, brown, wall, blue, *[(red if i % 2 else white) for i in range(10)], wall]
    e = detect_vertical_edges(_columns_image(us, cols), DetectorParams(), 240)
    np.testing.assert_allclose(e.u, us, atol=0.3)
    per = e.in_pattern()
    inside = (e.u > stripes[0] + 1) & (e.u < stripes[-1] - 1)
    assert per[inside].all() and not per[~inside].any()
    # the flag survives dropping the ambiguous edges
    un = e.unambiguous()
    assert np.array_equal(un.in_pattern(), per[~e.ambiguous])


def test_a_pattern_cut_by_the_image_border_is_flagged_up_to_the_border() -> None:
    us = [40.0, 400.0, 430.0, 460.0, 490.0, 520.0, 550.0, 580.0, 610.0]
    a, b = (180, 185, 200), (110, 115, 140)
    cols = [(205, 200, 190), (60, 45, 40), *[(a if i % 2 else b) for i in range(8)]]
    e = detect_vertical_edges(_columns_image(us, cols), DetectorParams(), 240)
    np.testing.assert_allclose(e.u, us, atol=0.3)
    assert e.in_pattern()[e.u > 420].all()  # 610: the next stripe boundary would be past the border
    assert not e.in_pattern()[e.u < 420].any()  # 400: the pattern's end, 40: a lone edge


def test_an_edge_that_changes_colour_at_the_centre_line_is_found_with_split_lines() -> None:
    """A checkered post's silhouette with a row boundary on the centre line (a checker boundary at
    camera height): white over black against grey, so the five-line mean gradient cancels."""
    top = _columns_image([300.0], [(120, 120, 120), (230, 230, 230)], seed=2)
    bottom = _columns_image([300.0], [(120, 120, 120), (30, 30, 30)], seed=3)
    img = np.where(np.arange(480)[:, None, None] < 240, top, bottom).astype(np.uint8)
    assert not np.any(np.abs(detect_vertical_edges(img, DetectorParams(), 240).u - 300.0) < 1.0)
    e = detect_vertical_edges(img, DetectorParams(split_lines=True), 240)
    k = np.flatnonzero(np.abs(e.u - 300.0) < 0.3)
    assert len(k) == 1
    # it keeps the gradient of the lines above the centre line: grey to white (+110 over the mask)
    np.testing.assert_allclose(e.gradient[k[0]], 110 / 3, rtol=0.1)
    # an ordinary edge is measured as before
    plain = _columns_image([300.0], [(120, 120, 120), (230, 230, 230)], seed=2)
    a = detect_vertical_edges(plain, DetectorParams(), 240)
    b = detect_vertical_edges(plain, DetectorParams(split_lines=True), 240)
    np.testing.assert_allclose(a.u, b.u)
    np.testing.assert_allclose(a.gradient, b.gradient)
