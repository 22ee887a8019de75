"""Vertical edge detector on the central scan lines (Gartshore et al., sec. 2).

A fixed mask spans five scan lines around the centre line: the rows are averaged and a
horizontal derivative mask is run along them, per colour channel. Edges are the local maxima of
the gradient magnitude; each keeps its signed RGB gradient (the colour change across the edge),
which later weights matches by colour consistency.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class DetectorParams:
    """Vertical edge detector settings (paper: five scan lines, a fixed mask, gradient maxima)."""

    lines: int = 5  # scan lines around the centre line (paper: 5)
    mask_halfwidth: int = 2  # derivative mask [-1..-1, 0, 1..1] of 2*h+1 columns
    threshold: float = 3.0  # min gradient magnitude [grey levels per column, RGB norm]
    # Departure (addition): the threshold rises with the image's own noise level, estimated from
    # the median gradient magnitude (most columns hold no edge): threshold = max(threshold,
    # noise_factor * median). The paper gives no threshold.
    noise_factor: float = 6.0
    min_separation: int = 4  # [px] between two edges; the weaker one is dropped
    # Departure: the paper does not test that the edge is vertical; we require it to cross every
    # scan line with a consistent gradient (min over lines >= this fraction of the mean), which
    # drops slanted lines and blobs that only touch some of the lines.
    line_consistency: float = 0.4
    # Departure (addition): repetitive texture. Inside a run of alike edges (stripes, checks) every
    # edge matches its neighbours, and the rays of such runs make ghost intersections the grid
    # cannot tell from edges. An edge with at least `texture_neighbours` others of consistent
    # colour within `texture_window` columns is marked ambiguous (the ends of a run are not).
    texture_window: int = 24  # [px]
    texture_neighbours: int = 2
    texture_colour: float = 0.5  # colour weight (see colour_weight) that counts as alike
    # Departure (addition): periodic texture. An edge with neighbouring edges (any colour) on both
    # sides at about the same spacing (within `periodic_tol` of it, up to `periodic_max` of the
    # image width)
    # lies inside a periodic pattern (stripes, checks: the spacing shrinks only slowly with
    # perspective); the run ends, where one side is not textured, are not. The colour test above
    # misses the first boundaries of a run (their alike neighbour is two periods away). These
    # edges are only flagged (`Edges.periodic`): they are real vertical lines on a face, so they
    # still vote and support positioning, but a feature they mostly support is not reported.
    periodic_max: float = 0.1  # [fraction of the image width] (64 px at 640)
    periodic_tol: float = 0.25
    periodic_votes: bool = True  # False: drop those edges like the ambiguous ones
    # Measure edges that change colour at the centre line above and below it (see the detector).
    # Off by default: it finds the goal post's and checkered boxes' silhouettes (a checker row
    # boundary at camera height), but their checker lines then make ghosts and periodic flags on
    # the corners, and over office, cluttered and arena it added false features, no found ones.
    split_lines: bool = False
    side_band: int = 3  # [px] columns averaged for each side colour (`Edges.sides`)


@dataclass(frozen=True, slots=True)
class Edges:
    """Edges found on one frame's central lines."""

    u: F64  # (N,) sub-pixel column [px]
    v: float  # row of the centre line [px]
    strength: F64  # (N,) gradient magnitude
    gradient: F64  # (N, 3) signed RGB gradient (right minus left) [grey levels per column]
    ambiguous: NDArray[np.bool_]  # (N,) inside a run of alike edges (repetitive texture)
    periodic: NDArray[np.bool_] | None = None  # (N,) inside a periodic pattern (see `periodic`)
    sides: F64 | None = None  # (N, 2, 3) mean RGB left and right of the edge on the central lines

    def __len__(self) -> int:
        return len(self.u)

    def in_pattern(self) -> NDArray[np.bool_]:
        return np.zeros(len(self.u), dtype=bool) if self.periodic is None else self.periodic

    def unambiguous(self) -> Edges:
        k = ~self.ambiguous
        sides = None if self.sides is None else self.sides[k]
        return Edges(
            self.u[k], self.v, self.strength[k], self.gradient[k], self.ambiguous[k], self.in_pattern()[k], sides
        )


def colour_weight(ga: F64, gb: F64, floor: float = 4.0, rel: float = 0.25) -> F64:
    """Colour-consistency weight of edge pairs from their RGB gradients (..., 3), 0..1.

    The difference of the gradients relative to a noise floor plus a fraction of their size
    (scale-free across contrast): w = exp(-d^2 / 2).
    """
    d2 = np.sum((ga - gb) ** 2, axis=-1)
    s2 = floor * floor + rel * rel * 0.5 * (np.sum(ga * ga, axis=-1) + np.sum(gb * gb, axis=-1))
    return np.exp(-0.5 * d2 / s2)


def side_weight(sa: F64, sb: F64, floor: float = 5.0, rel: float = 0.06) -> F64:
    """Consistency weight of edge pairs from their side colours (..., 2, 3) (left, right), 0..1:
    the better of the two sides, each w = exp(-d^2 / 2) for the colour difference d relative to a
    noise floor plus a fraction of the colour's size.
    """
    d2 = np.sum((sa - sb) ** 2, axis=-1)
    s2 = floor * floor + rel * rel * 0.5 * (np.sum(sa * sa, axis=-1) + np.sum(sb * sb, axis=-1))
    return np.asarray(np.exp(-0.5 * d2 / s2).max(axis=-1), dtype=np.float64)


def _mask(h: int) -> F64:
    """Derivative mask over 2h+1 columns, normalised to give grey levels per column."""
    m = np.concatenate([-np.ones(h), [0.0], np.ones(h)])
    return m / (2.0 * float(np.sum(np.arange(1, h + 1))))


def detect_vertical_edges(image: NDArray[np.uint8], params: DetectorParams, centre_row: float) -> Edges:
    """Vertical edges on `params.lines` rows around `centre_row` of a BGR image."""
    h_img, w_img = image.shape[:2]
    half = params.lines // 2
    vc = round(centre_row)
    r0, r1 = max(0, vc - half), min(h_img, vc + half + 1)
    strip = image[r0:r1, :, ::-1].astype(np.float32)  # (L, W, 3) RGB
    hw = params.mask_halfwidth
    m = _mask(hw).astype(np.float32)
    # Row-wise derivative: g[:, u] = sum_k m[k] * strip[:, u + k - hw], valid for hw <= u < W - hw.
    n = w_img - 2 * hw
    g_rows = np.zeros((strip.shape[0], n, 3), dtype=np.float32)
    for k, mk in enumerate(m):
        if mk != 0.0:
            g_rows += mk * strip[:, k : k + n]
    g = g_rows.mean(axis=0)  # (n, 3) the five-line mask response
    mag = np.sqrt(np.sum(g * g, axis=1))
    # Departure: an edge whose colours change at the centre line (a texture boundary at camera
    # height, e.g. a checker row boundary, projects onto the centre line at every range) has
    # opposite gradients above and below it that cancel in the five-line mean. Such an edge is
    # measured on the lines above and below the centre line separately (the centre line, which
    # straddles the boundary, left out) and keeps the gradient of the lines above it.
    split = np.zeros(n, dtype=bool)
    above, below = vc - 1 - r0, vc + 1 - r0  # last line above / first line below the centre line
    if params.split_lines and above >= 0 and below < strip.shape[0]:
        gu = g_rows[: above + 1].mean(axis=0)
        gl = g_rows[below:].mean(axis=0)
        mu = np.sqrt(np.sum(gu * gu, axis=1))
        ml = np.sqrt(np.sum(gl * gl, axis=1))
        split = np.minimum(mu, ml) > mag
        mag = np.where(split, np.minimum(mu, ml), mag)
        g = np.where(split[:, None], gu, g)
    # Local maxima (plateaus keep their left end) above the threshold.
    peak = np.zeros(n, dtype=bool)
    thr = max(params.threshold, params.noise_factor * float(np.median(mag))) if n else params.threshold
    peak[1:-1] = (mag[1:-1] > mag[:-2]) & (mag[1:-1] >= mag[2:]) & (mag[1:-1] >= thr)
    idx = np.flatnonzero(peak)
    if len(idx) and params.line_consistency > 0:
        # Projection of each line's gradient onto the mean gradient direction.
        gn = g[idx] / np.maximum(np.sqrt(np.sum(g[idx] ** 2, axis=1)), 1e-9)[:, None]
        proj = np.einsum("lnc,nc->ln", g_rows[:, idx], gn)
        ok = proj.min(axis=0) >= params.line_consistency * mag[idx]
        sp = split[idx]
        if sp.any():
            # a split edge: the lines above along its (upper) gradient, those below along theirs
            gl_n = g_rows[below:, idx].mean(axis=0)
            gl_n /= np.maximum(np.sqrt(np.sum(gl_n * gl_n, axis=1)), 1e-9)[:, None]
            p_low = np.einsum("lnc,nc->ln", g_rows[below:, idx], gl_n).min(axis=0)
            p_up = proj[: above + 1].min(axis=0)
            ok_split = np.minimum(p_up, p_low) >= params.line_consistency * mag[idx]
            ok = np.where(sp, ok_split, ok)
        idx = idx[ok]
    if len(idx) > 1 and params.min_separation > 1:
        idx = _suppress(idx, mag[idx], params.min_separation)
    # Sub-pixel position from a parabola through the magnitude at u-1, u, u+1.
    a, b, c = mag[idx - 1], mag[idx], mag[np.minimum(idx + 1, n - 1)]
    den = a - 2 * b + c
    off = np.where(np.abs(den) > 1e-9, 0.5 * (a - c) / np.where(np.abs(den) > 1e-9, den, 1.0), 0.0)
    off = np.clip(off, -0.5, 0.5)
    u = (idx + hw + off).astype(np.float64)
    grad = g[idx].astype(np.float64)
    amb = np.zeros(len(u), dtype=bool)
    if len(u) > params.texture_neighbours and params.texture_neighbours > 0:
        near = np.abs(u[:, None] - u[None, :]) <= params.texture_window
        alike = colour_weight(grad[:, None, :], grad[None, :, :]) >= params.texture_colour
        np.fill_diagonal(alike, False)
        amb = (near & alike).sum(axis=1) >= params.texture_neighbours
    per = (
        periodic(u, params.periodic_max * w_img, params.periodic_tol, float(w_img), grad, params.texture_colour)
        if params.periodic_max > 0
        else np.zeros(len(u), bool)
    )
    if not params.periodic_votes:
        amb |= per
    return Edges(
        u=u, v=float(vc), strength=mag[idx].astype(np.float64), gradient=grad, ambiguous=amb, periodic=per,
        sides=side_colours(strip.mean(axis=0), u, hw + 1, params.side_band),
    )  # fmt: skip


def side_colours(row: NDArray[np.float32], u: F64, gap: int, band: int) -> F64:
    """Mean colour (N, 2, 3) of `band` columns left and right of each edge column u, `gap` px clear
    of it (the derivative mask's reach), from a (W, 3) row; clipped at the image border."""
    w = row.shape[0]
    c = np.cumsum(np.vstack([np.zeros((1, row.shape[1])), row.astype(np.float64)]), axis=0)
    uc = np.rint(np.asarray(u, np.float64)).astype(np.intp)
    l1 = np.clip(uc - gap + 1, 1, w)
    l0 = np.clip(l1 - band, 0, w - 1)
    r0 = np.clip(uc + gap, 0, w - 1)
    r1 = np.clip(r0 + band, 1, w)
    left = (c[l1] - c[l0]) / np.maximum(l1 - l0, 1)[:, None]
    right = (c[r1] - c[r0]) / np.maximum(r1 - r0, 1)[:, None]
    return np.stack([left, right], axis=1)


def periodic(
    u: F64, max_gap: float, tol: float, width: float | None = None, gradient: F64 | None = None, alike: float = 0.5
) -> NDArray[np.bool_]:
    """Edges (sorted columns u) whose gaps to the previous and the next edge agree within `tol`
    (relative, +1 px) and are both at most `max_gap`: inside a periodic pattern. With their RGB
    `gradient` (N, 3), the colours must repeat too: the edge two places before or after it, or its
    two neighbours, alike (colour weight >= `alike`); evenly spaced edges of other colours are not.

    With the image `width`, the outermost edge of a pattern cut by the image border counts too:
    its two inner gaps agree and the border is nearer than the next period would be.
    """
    out = np.zeros(len(u), dtype=bool)
    if len(u) < 3:
        return out
    same2 = np.ones(len(u) - 2, dtype=bool)  # edge k + 2 alike edge k
    if gradient is not None:
        same2 = colour_weight(gradient[:-2], gradient[2:]) >= alike
    pad = np.concatenate([[False, False], same2, [False, False]])  # pad[k + 2] = same2[k]
    idx = np.arange(len(u))
    same = pad[idx + 1] | pad[idx + 2] | pad[idx]  # i-1 ~ i+1, i ~ i+2, i-2 ~ i

    def even(a: F64, b: F64) -> NDArray[np.bool_]:
        big = np.maximum(a, b)
        return np.asarray((big <= max_gap) & (np.abs(a - b) <= tol * big + 1.0), dtype=bool)

    out[1:-1] = even(u[1:-1] - u[:-2], u[2:] - u[1:-1]) & same[1:-1]
    if width is not None:
        g1, g2 = u[1] - u[0], u[2] - u[1]
        out[0] |= bool(even(np.array([g1]), np.array([g2]))[0] and same[0]) and u[0] < (1 + tol) * g1 + 1.0
        h1, h2 = u[-1] - u[-2], u[-2] - u[-3]
        out[-1] |= (
            bool(even(np.array([h1]), np.array([h2]))[0] and same[-1]) and width - 1 - u[-1] < (1 + tol) * h1 + 1.0
        )
    return out


def _suppress(idx: NDArray[np.intp], mag: NDArray[np.float32], sep: int) -> NDArray[np.intp]:
    """Keep the strongest of edges closer than `sep` columns (greedy, strongest first)."""
    order = np.argsort(-mag, kind="stable")
    taken = np.zeros(int(idx.max()) + sep + 1, dtype=bool)
    keep = []
    for o in order:
        u = int(idx[o])
        if not taken[max(0, u - sep + 1) : u + sep].any():
            keep.append(u)
            taken[u] = True
    return np.sort(np.asarray(keep, dtype=np.intp))


def edge_bottoms(
    image: NDArray[np.uint8],
    u: F64,
    centre_row: float,
    band: int = 2,
    rel: float = 0.5,
    run: int = 3,
    min_step: float = 6.0,
) -> F64:
    """Row [px] where each vertical edge at columns u ends below the centre line (NaN if it
    reaches the image border).

    Walking down from the centre line, the edge goes on while the colour step across its column
    (mean of `band` columns either side, 1 px clear of it) stays above `rel` times its step on
    the centre lines; it ends at the last row before `run` rows in a row fall below. For an
    object standing on the floor that is where it meets the floor. A column whose step on the
    centre lines is under `min_step` grey levels holds no edge (NaN).
    """
    h, w = image.shape[:2]
    r0 = round(centre_row)
    uu = np.asarray(u, np.float64)
    out = np.full(len(uu), np.nan)
    if r0 + run + 5 >= h or len(uu) == 0:
        return out
    a = np.floor(uu - 1.0).astype(np.intp)
    b = np.ceil(uu + 1.0).astype(np.intp)
    ok = (a - band + 1 >= 0) & (b + band <= w)
    if not ok.any():
        return out
    k = np.arange(band)
    lcols = a[ok, None] - k[None, :]  # (M, band)
    rcols = b[ok, None] + k[None, :]
    lower = image[r0:].astype(np.float32)  # (rows, W, 3)
    left = lower[:, lcols].mean(axis=2)  # (rows, M, 3)
    right = lower[:, rcols].mean(axis=2)
    g = np.sqrt(np.sum((right - left) ** 2, axis=2))  # (rows, M)
    ref = np.median(g[:5], axis=0)
    low = (g < rel * ref[None, :]).astype(np.int32)
    c = np.cumsum(np.vstack([np.zeros((1, low.shape[1]), np.int32), low]), axis=0)
    ends = (c[run:] - c[:-run]) == run  # (rows - run + 1, M): `run` low rows start here
    has = ends.any(axis=0) & (ref >= min_step)
    first = np.argmax(ends, axis=0)
    res = np.where(has, r0 + first - 0.5, np.nan)
    out[np.flatnonzero(ok)] = res
    return out
