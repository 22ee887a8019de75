"""The goal marker in a camera frame: a chequered post found by multi-scale template matching.

armstrong-boticelli.txt: "The goal is sought by checking each image frame for the existence of a
pattern previously stored in memory." The marker (../shared/specs/world.md) is a 0.2 x 0.2 m post,
1.2 m high, of black and white 0.1 m checks. The stored pattern is a patch of it: 2 check columns
by 4 rows, at three column aspects (a face seen square-on, and narrower, as the post turns).

1. Normalised cross-correlation (cv2.matchTemplate, TM_CCOEFF_NORMED, either phase of the checks)
   over an image pyramid, so the template's check size meets checks from `min_check_px` to
   `max_check_px` pixels; the best peaks are refined in scale (parabola over log scale) and
   position (parabola over the peak).
2. Verification of a peak: the checks must be neutral grey (low chroma, both the black and the
   white ones: other chequered things in a room are coloured); the chequered columns around it
   (each column's intensity correlated with the square wave of the matched rows) must alternate
   in phase, 2 to 5 check columns, and span the width of one post, 0.2 to 0.28 m at the range.
3. Range from the check boundaries: the chequered columns, phase-aligned, give one square wave
   along the rows; its boundaries are followed up and down the post at sub-pixel precision.
With a prior (the post is known to be within some radius of a point, e.g. a commanded goal or
an earlier sighting) the search is only over the image columns that disc can project to and the
check sizes its distances give (one pyramid step of margin each way); a disc out of view is not
searched at all. The full search is for a goal not known yet.

A frame from a pitched or rolled camera (the Boticelli head scans 28 deg down) is first
re-projected onto a vertical image plane (`mapping.camera.upright`): the post's edges are then
vertical and its checks rectangles, as the template and the column test assume; the sighting's
`pixel` and `check_px` refer to that frame.

4. Geometry: the first and last boundaries found are n checks (0.1 n m) apart on a vertical face,
   so with the rays through them (camera pose and intrinsics, any tilt) the horizontal distance D
   to the faces follows from the elevation tangents, ``D = 0.1 n / (tan e_top - tan e_bottom)``; the
   bearing is the azimuth of the ray through the centre of the chequered span; the post centre
   lies half a post depth beyond the face.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from mapping.camera import CameraPose, Intrinsics, pixel_rays, project, upright

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


UPRIGHT_TOL = math.radians(1.0)  # pitch or roll beyond which a frame is re-projected upright first


@dataclass(frozen=True, slots=True)
class GoalParams:
    check: float = 0.1  # [m] side of one check
    width: float = 0.2  # [m] side of the post
    rows: int = 4  # template height in checks
    template_check_px: int = 4  # check size of the template [px]
    aspects: tuple[float, ...] = (1.0, 0.65)  # check column width / check height
    min_check_px: float = 4.5  # smallest check to find [px] (range ~ f * check / this)
    max_check_px: float = 0.0  # largest [px]; 0 = image height / (rows + 1)
    scale_step: float = 1.2  # pyramid ratio
    min_score: float = 0.6  # normalised correlation
    max_chroma: float = 40.0  # 75th percentile of max(B, G, R) - min(B, G, R) over the checks
    min_column_corr: float = 0.7  # a column is chequered above this (a single edge across the rows gets ~0.55)
    width_tol: float = 0.06  # [m] allowed beyond [width, width * sqrt 2]
    candidates: int = 6  # peaks verified, best first
    height: float = 1.2  # [m] of the post (its columns in the image span its whole height)


@dataclass(frozen=True, slots=True)
class GoalPrior:
    """The post's centre is within `radius` [m] of (x, y), in the frame of the camera pose."""

    x: float
    y: float
    radius: float


@dataclass(frozen=True, slots=True)
class _Window:
    u0: int  # image columns searched [u0, u1)
    u1: int
    check_lo: float  # check heights searched [px]
    check_hi: float


@dataclass(frozen=True, slots=True)
class GoalSighting:
    """Where the goal post is: its centre in the frame of the camera pose (odometry) [m]."""

    x: float
    y: float
    range: float  # [m] horizontal, camera to post centre
    bearing: float  # [rad] azimuth of the post centre from the camera, same frame
    bearing_cam: float  # [rad] relative to the camera's horizontal viewing direction (left +)
    score: float  # template correlation
    pixel: tuple[float, float]  # (u, v) centre of the chequered span
    check_px: float  # apparent check height [px]


def _template(t: int, aspect: float, rows: int) -> F32:
    cw = max(2, round(aspect * t))
    tpl = np.zeros((rows * t, 2 * cw), np.float32)
    for r in range(rows):
        for c in range(2):
            if (r + c) % 2 == 0:
                tpl[r * t : (r + 1) * t, c * cw : (c + 1) * cw] = 1.0
    return tpl


@dataclass(frozen=True, slots=True)
class _Peak:
    score: float
    k: float  # image scale
    aspect: float
    u: float  # template centre, original pixels
    v: float
    top: float  # template top / bottom edges, original pixels
    bottom: float


def _match(gray: F32, k: float, tpl: F32) -> F32:
    img = cv2.resize(gray, None, fx=k, fy=k, interpolation=cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR)
    if img.shape[0] < tpl.shape[0] or img.shape[1] < tpl.shape[1]:
        return np.zeros((0, 0), np.float32)
    return np.abs(cv2.matchTemplate(img, tpl, cv2.TM_CCOEFF_NORMED))


def _parabola(a: float, b: float, c: float) -> float:
    """Offset in (-0.5, 0.5) of the vertex of a parabola through (-1, a), (0, b), (1, c)."""
    den = a - 2 * b + c
    return 0.0 if den >= 0 else float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))


def _peak_at(res: F32, k: float, aspect: float, tpl: F32, x: int, y: int) -> _Peak:
    h, w = res.shape
    dx = _parabola(float(res[y, x - 1]), float(res[y, x]), float(res[y, x + 1])) if 0 < x < w - 1 else 0.0
    dy = _parabola(float(res[y - 1, x]), float(res[y, x]), float(res[y + 1, x])) if 0 < y < h - 1 else 0.0
    th, tw = tpl.shape
    xk, yk = x + dx, y + dy
    # pixel centres: x_orig = (x_k + 0.5) / k - 0.5; the template spans rows y .. y + th - 1
    return _Peak(
        float(res[y, x]),
        k,
        aspect,
        (xk + (tw - 1) / 2 + 0.5) / k - 0.5,
        (yk + (th - 1) / 2 + 0.5) / k - 0.5,
        yk / k - 0.5,
        (yk + th) / k - 0.5,
    )


def _window(prior: GoalPrior, pose: CameraPose, intr: Intrinsics, params: GoalParams) -> _Window | None:
    """Where a post within the prior's disc can appear: columns and check sizes, or None (out of view)."""
    reach = prior.radius + params.width / math.sqrt(2)  # the disc a post's footprint can reach
    a = np.linspace(-math.pi, math.pi, 24, endpoint=False)
    ring = np.column_stack([prior.x + reach * np.cos(a), prior.y + reach * np.sin(a)])
    ring = np.vstack([ring, [[prior.x, prior.y]]])
    # one check (a vertical `check` of the post) at its bottom, middle and top, over the disc
    zs = np.linspace(0.0, params.height - params.check, 3)
    lo = np.vstack([np.column_stack([ring, np.full(len(ring), z)]) for z in zs])
    hi = lo + np.array([0.0, 0.0, params.check])
    uv_lo, f_lo = project(lo, pose, intr)
    uv_hi, f_hi = project(hi, pose, intr)
    front = f_lo & f_hi
    if not front.any():
        return None
    cam = pose.position
    if math.hypot(prior.x - cam[0], prior.y - cam[1]) <= reach or not front.all():
        u0, u1 = 0, intr.width  # the camera is in or beside the disc: any column
    else:
        u0, u1 = math.floor(uv_lo[:, 0].min()), math.ceil(uv_lo[:, 0].max()) + 1
    margin = 4 * params.template_check_px  # the template's half width at the largest aspect, and some
    u0, u1 = max(0, u0 - margin), min(intr.width, u1 + margin)
    if u1 - u0 < 2 * margin:
        return None
    px = np.abs(uv_hi[front, 1] - uv_lo[front, 1])
    return _Window(u0, u1, float(px.min()) / params.scale_step, float(px.max()) * params.scale_step)


def _candidates(gray: F32, params: GoalParams, window: _Window | None = None) -> list[_Peak]:
    """The best peak per (scale, aspect), merged over nearby scales, best first."""
    u0 = 0
    if window is not None:
        u0 = window.u0
        gray = np.ascontiguousarray(gray[:, window.u0 : window.u1])
    t = params.template_check_px
    h = gray.shape[0]
    min_px = params.min_check_px
    max_px = params.max_check_px or h / (params.rows + 1)
    if window is not None:
        min_px, max_px = max(min_px, window.check_lo), min(max_px, window.check_hi)
        if max_px < min_px:
            return []
    n = max(1, math.ceil(math.log(max_px / min_px) / math.log(params.scale_step)) + 1)
    checks = min_px * params.scale_step ** np.arange(n)
    peaks: list[_Peak] = []
    tpls = [(aspect, _template(t, aspect, params.rows)) for aspect in params.aspects]
    level, k_level = gray, 1.0
    for s in checks:
        k = t / float(s)
        # each level from the previous finer one (or the frame when upsampling): cheap and exact in k
        src, k_src = (gray, 1.0) if k >= 1.0 or k_level < k else (level, k_level)
        interp = cv2.INTER_LINEAR if k > k_src else cv2.INTER_AREA
        size = (max(1, round(gray.shape[1] * k)), max(1, round(gray.shape[0] * k)))
        img: F32 = np.asarray(cv2.resize(src, size, interpolation=interp), np.float32)
        k_eff = size[0] / gray.shape[1]
        if k < 1.0:
            level, k_level = img, k_eff
        for aspect, tpl in tpls:
            if img.shape[0] < tpl.shape[0] or img.shape[1] < tpl.shape[1]:
                continue
            res = np.abs(cv2.matchTemplate(img, tpl, cv2.TM_CCOEFF_NORMED))
            y, x = np.unravel_index(int(np.argmax(res)), res.shape)
            if res[y, x] >= params.min_score:
                peaks.append(_peak_at(res, k_eff, aspect, tpl, int(x), int(y)))
    peaks.sort(key=lambda p: -p.score)
    if u0:
        peaks = [dataclasses.replace(p, u=p.u + u0) for p in peaks]
    kept: list[_Peak] = []
    for p in peaks:  # one per place: the best scale and aspect there
        if all(math.hypot(p.u - q.u, p.v - q.v) > 0.5 * (q.bottom - q.top) for q in kept):
            kept.append(p)
        if len(kept) >= params.candidates:
            break
    return kept


def _refine_scale(gray: F32, p: _Peak, params: GoalParams) -> _Peak:
    """Parabola of the local match score over log scale at steps of a third of the pyramid ratio."""
    t = params.template_check_px
    tpl = _template(t, p.aspect, params.rows)
    r = params.scale_step ** (1 / 3)
    # a window around the peak, big enough for the template at the finest scale tried
    half_h = (p.bottom - p.top) * 0.5 * r + 4
    half_w = half_h * 2 * p.aspect / params.rows + 4
    y0, y1 = int(max(0, p.v - 2 * half_h)), int(min(gray.shape[0], p.v + 2 * half_h))
    x0, x1 = int(max(0, p.u - 2 * half_w)), int(min(gray.shape[1], p.u + 2 * half_w))
    win = gray[y0:y1, x0:x1]
    best: list[_Peak | None] = []
    for e in (-1, 0, 1):
        k = p.k * r**e
        res = _match(win, k, tpl)
        if res.size == 0:
            best.append(None)
            continue
        y, x = np.unravel_index(int(np.argmax(res)), res.shape)
        q = _peak_at(res, k, p.aspect, tpl, int(x), int(y))
        best.append(_Peak(q.score, k, p.aspect, q.u + x0, q.v + y0, q.top + y0, q.bottom + y0))
    lo, mid, hi = best
    if lo is None or mid is None or hi is None:
        return mid or p
    off = _parabola(lo.score, mid.score, hi.score)
    k = mid.k * r**off
    # the template's vertical extent scales with 1/k about its centre
    half = (mid.bottom - mid.top) * 0.5 * mid.k / k
    return _Peak(mid.score, k, p.aspect, mid.u, mid.v, mid.v - half, mid.v + half)


def _column_corr(gray: F32, p: _Peak, params: GoalParams) -> tuple[F64, int]:
    """Correlation of each image column's intensity over the peak's rows with its square wave."""
    top, bottom = round(p.top), round(p.bottom)
    top, bottom = max(top, 0), min(bottom, gray.shape[0])
    rows = np.arange(top, bottom)
    if len(rows) < 2 * params.rows:
        return np.zeros(0), 0
    s = (p.bottom - p.top) / params.rows
    wave = np.where(np.floor((rows + 0.5 - p.top - 0.5) / s) % 2 == 0, 1.0, -1.0)
    wave -= wave.mean()
    x0 = int(max(0, round(p.u - 6 * s)))
    x1 = int(min(gray.shape[1], round(p.u + 6 * s) + 1))
    block = gray[top:bottom, x0:x1].astype(np.float64)
    block = block - block.mean(axis=0)
    num = wave @ block
    den = np.sqrt((wave @ wave) * np.sum(block * block, axis=0)) + 1e-9
    return num / den, x0


def _span(corr: F64, x0: int, u: float, thr: float) -> tuple[float, float] | None:
    """The run of chequered columns [left, right) around column u (original pixels); gaps of up to
    two columns (the blurred boundary between two check columns) are bridged."""
    ok = np.abs(corr) >= thr
    n = len(ok)
    for gap in (1, 2):
        for i in range(1, n - gap):
            if ok[i - 1] and ok[i + gap] and not ok[i : i + gap].any():
                ok[i : i + gap] = True
    c = round(u) - x0
    near = [j for j in range(c - 2, c + 3) if 0 <= j < n and ok[j]]
    if not near:
        return None
    c = min(near, key=lambda j: abs(j - (u - x0)))
    lo = c
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    hi = c
    while hi < n - 1 and ok[hi + 1]:
        hi += 1
    return x0 + lo - 0.5, x0 + hi + 0.5


def _alternates(corr: F64, x0: int, span: tuple[float, float], s: float, params: GoalParams) -> bool:
    """The span holds 2 to 5 check columns of alternating phase, none wider than 1.5 checks
    (horizontal stripes or a single edge correlate with one phase only)."""
    c = corr[math.ceil(span[0]) - x0 : int(span[1]) + 1 - x0]
    sig = np.sign(c[np.abs(c) >= params.min_column_corr])
    if len(sig) == 0:
        return False
    runs = 1 + int(np.count_nonzero(sig[1:] != sig[:-1]))
    if not 2 <= runs <= 5:
        return False
    edges = np.flatnonzero(np.diff(np.sign(c)) != 0)
    widths = np.diff(np.concatenate([[-1], edges, [len(c) - 1]]))
    return bool(widths.max() <= 1.5 * s + 2)


def _transitions(
    gray: F32, corr: F64, x0: int, span: tuple[float, float], p: _Peak, params: GoalParams
) -> tuple[tuple[int, float], tuple[int, float]] | None:
    """The first and last check boundaries found along the post: (index, row) each, sub-pixel.

    The chequered columns, each multiplied by the sign of its correlation, average to one square
    wave along the rows; its derivative peaks at every boundary with alternating sign. Starting
    from the template's boundaries, boundaries are followed up and down one check at a time.
    """
    s = (p.bottom - p.top) / params.rows
    cols = [c for c in range(math.ceil(span[0]), int(span[1]) + 1) if abs(corr[c - x0]) >= params.min_column_corr]
    if len(cols) < 2 or s < 2:
        return None
    r0 = int(max(0, math.floor(p.top - 13 * s)))
    r1 = int(min(gray.shape[0], math.ceil(p.bottom + 13 * s)))
    block = gray[r0:r1, cols].astype(np.float64)
    prof = (block - block.mean(axis=0)) @ np.sign(corr[np.array(cols) - x0]) / len(cols)
    der = np.diff(prof)  # der[i] is the step between rows r0 + i and r0 + i + 1, at r0 + i + 0.5

    def peak_near(v: float, sign: float) -> float | None:
        i = v - 0.5 - r0
        lo, hi = math.floor(i - 0.35 * s), math.ceil(i + 0.35 * s)
        lo, hi = max(lo, 1), min(hi, len(der) - 2)
        if hi < lo:
            return None
        seg = sign * der[lo : hi + 1]
        j = int(np.argmax(seg)) + lo
        if sign * der[j] <= 0:
            return None
        off = _parabola(sign * der[j - 1], sign * der[j], sign * der[j + 1])
        return r0 + j + 0.5 + off

    # the boundaries inside the template: their sign alternates, fix it from the middle one
    mid = p.top + (params.rows // 2) * s
    i_mid = round(mid - 0.5 - r0)
    if not 0 <= i_mid < len(der):
        return None
    sign0 = 1.0 if der[max(0, i_mid - 1) : i_mid + 2].sum() > 0 else -1.0
    found: dict[int, float] = {}
    strength: list[float] = []
    for k in range(params.rows + 1):
        sg = sign0 * (-1.0) ** (k - params.rows // 2)
        v = peak_near(p.top + k * s, sg)
        if v is not None:
            found[k] = v
            strength.append(abs(float(np.interp(v - 0.5 - r0, np.arange(len(der)), der))))
    if len(found) < 3:
        return None
    floor = 0.35 * float(np.median(strength))
    for direction in (-1, 1):
        k = min(found) if direction < 0 else max(found)
        while True:
            nk = k + direction
            prev = found[k]
            sg = sign0 * (-1.0) ** (nk - params.rows // 2)
            v = peak_near(prev + direction * s, sg)
            if v is None:
                break
            if abs(float(np.interp(v - 0.5 - r0, np.arange(len(der)), der))) < floor:
                break
            found[nk] = v
            k = nk
    ks = sorted(found)
    return (ks[0], found[ks[0]]), (ks[-1], found[ks[-1]])


def detect_goal(
    image: NDArray[np.uint8],
    intrinsics: Intrinsics,
    pose: CameraPose,
    params: GoalParams | None = None,
    prior: GoalPrior | None = None,
) -> GoalSighting | None:
    """The goal post in a BGR frame taken from `pose`, or None; positions in `pose`'s frame.
    With a `prior`, only where a post within its disc can appear is searched."""
    params = params or GoalParams()
    if image.shape[:2] != (intrinsics.height, intrinsics.width):
        intrinsics = intrinsics.scaled(image.shape[1], image.shape[0])
    warp = None
    if pose.rotation[2, 1] > -math.cos(UPRIGHT_TOL):  # the camera's down axis is not the world's
        pose, intrinsics, warp = upright(pose, intrinsics)
    window = None
    if prior is not None:
        window = _window(prior, pose, intrinsics, params)
        if window is None:
            return None
    if warp is not None:
        size = (intrinsics.width, intrinsics.height)
        image = np.asarray(cv2.warpPerspective(image, warp, size, flags=cv2.INTER_LINEAR), dtype=np.uint8)
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    for p in _candidates(gray, params, window):
        p = _refine_scale(gray, p, params)
        if p.score < params.min_score:
            continue
        top, bottom = max(int(p.top), 0), min(math.ceil(p.bottom), gray.shape[0])
        corr, x0 = _column_corr(gray, p, params)
        span = _span(corr, x0, p.u, params.min_column_corr) if len(corr) else None
        if span is None or bottom - top < params.rows:
            continue
        left, right = span
        if not _alternates(corr, x0, span, (p.bottom - p.top) / params.rows, params):
            continue
        # both the black and the white checks are grey: others are coloured
        rgb = image[top:bottom, max(int(left), 0) : math.ceil(right)]
        patch = rgb.max(axis=2).astype(np.int16) - rgb.min(axis=2)
        if patch.size == 0 or float(np.percentile(patch, 75)) > params.max_chroma:
            continue
        u = 0.5 * (left + right)
        trans = _transitions(gray, corr, x0, span, p, params)
        if trans is None:
            continue
        (i0, v0), (i1, v1) = trans
        rays = pixel_rays(np.array([[u, v0], [u, v1], [u, 0.5 * (v0 + v1)]]), pose, intrinsics)
        hz = np.hypot(rays[:, 0], rays[:, 1])
        m_top, m_bot = rays[0, 2] / hz[0], rays[1, 2] / hz[1]
        if m_top - m_bot <= 1e-9:
            continue
        d_face = (i1 - i0) * params.check / (m_top - m_bot)
        # the post's visible width at that distance: one face square-on up to the diagonal
        w_m = (right - left) * d_face / intrinsics.fx
        if not (params.width - params.width_tol <= w_m <= params.width * math.sqrt(2) + params.width_tol):
            continue
        az = math.atan2(rays[2, 1], rays[2, 0])
        # the post centre behind the mean depth of its visible faces: seen at angle t off a face's
        # normal, faces of projected widths w cos t and w sin t with centres w/2 cos t and w/2 sin t
        # deep average (per image column) to w/2 / (cos t + sin t) = w^2 / (2 w_visible)
        w_vis = min(params.width * math.sqrt(2), max(params.width, w_m))
        depth = 0.5 * params.width**2 / w_vis
        rng = d_face + depth
        cam = pose.position
        axis = pose.rotation[:, 2]
        cam_az = math.atan2(axis[1], axis[0])
        return GoalSighting(
            x=float(cam[0] + rng * math.cos(az)),
            y=float(cam[1] + rng * math.sin(az)),
            range=float(rng),
            bearing=az,
            bearing_cam=math.remainder(az - cam_az, 2 * math.pi),
            score=p.score,
            pixel=(u, 0.5 * (v0 + v1)),
            check_px=(v1 - v0) / (i1 - i0),
        )
    return None
