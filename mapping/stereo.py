"""Single-camera stereo from a small vertical camera motion (armstrong-boticelli.txt, "Depth Acquisition").

Stage 1: pixels of high vertical intensity derivative in the first frame are features (about 500
per image, on the 160x120 image reduced from 640x480 by an averaging filter). Stage 2: each
feature's 5x5 window is tracked into the second frame, grabbed after the camera has moved down
about 2 cm; the match error is E = sum over the window of (V[n] - V'[n])^2 (eq. 1) and its
evidence the Tukey biweight (1 - (E/Emax)^2)^2 (eq. 3); features with E >= Emax are dropped.
Stage 3: the depth r is the closest approach of the two rays (eq. 2), both from the known camera
poses of the two frames (`View.camera_pose()`).

The search runs along the expected direction of motion: the epipolar line of the feature in the
second frame, sampled in inverse depth from beyond infinity to `r_min`, so any rotation of the
head between the frames (tilting the arm lowers the camera but also pitches it) is accounted for
exactly. Departures from the paper: the sub-pixel match (bicubic resampling and parabola
refinement) and a uniqueness test on the SSD curve are added, because at 160x120 a 2 cm baseline
gives only about 1 px of parallax at 3 m and repeated texture along the search line would
otherwise give confident wrong depths (the paper leaves those to data fusion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from mapping.camera import CameraPose, Intrinsics, pixel_rays
from mapping.types import View

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]


@dataclass(frozen=True, slots=True)
class StereoParams:
    """Depth acquisition knobs (paper values where it gives them)."""

    reduce: int = 4  # averaging factor, 640x480 -> 160x120
    n_features: int = 500  # per image
    window: int = 5  # N = 5 x 5
    min_gradient: float = 1.5  # |dI/dv| of a feature [grey levels / pixel], reduced image
    e_max: float = 1600.0  # Tukey scale and acceptance limit of E [grey^2 over the window]
    r_min: float = 0.15  # nearest depth searched [m] (the camera swings 0.19 m out on its arm: an
    # obstacle 0.35 m from the robot centre can be 0.17 m from the camera)
    r_max: float = 8.0  # farthest depth kept [m]
    search_step_px: float = 0.5  # coarse epipolar search step [px]
    refine_steps_px: tuple[float, ...] = (0.25, 0.1, 0.04)  # parabola refinement brackets [px]
    uniqueness: float = 2.0  # second SSD minimum (>= 1.5 px away) must exceed this x the best
    # ... and, when it is the farther of the two, must not be a match itself (E below this): on
    # periodic texture along the line (a striped barrel seen past the head's tilt) both ends of the
    # search match, and the false near one often matched better, making confident depths 0.15 m
    # from the camera that closed the polygon in front of the robot [grey^2]
    ambiguous_e: float = 1600.0
    e_floor: float = 100.0  # ... with the best taken as at least this (noise level) [grey^2]
    sigma_px: float = 0.06  # match uncertainty along the epipolar line [px], for sigma_r
    margin_px: int = 3  # features this close to the image border are marginal


@dataclass(frozen=True, slots=True)
class DepthFeatures:
    """Tracked features of one frame pair, all arrays of length N (odometry frame, metres)."""

    uv1: F64  # (N, 2) pixel in the first (reduced) frame
    uv2: F64  # (N, 2) sub-pixel match in the second frame
    points: F64  # (N, 3) 3-D point, midpoint of the closest approach of the rays
    r: F64  # (N,) depth: distance from the first camera centre along its ray [m]
    sigma_r: F64  # (N,) 1-sigma depth uncertainty from `sigma_px` [m]
    error: F64  # (N,) match error E
    evidence: F64  # (N,) Tukey biweight of E, in (0, 1]
    camera: F64  # (3,) first camera centre
    n_candidates: int  # features selected before tracking


def reduce_image(image: NDArray[np.uint8], factor: int) -> F32:
    """Grey float32 image reduced by an averaging filter of `factor` x `factor`."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    g32 = np.asarray(grey, dtype=np.float32)
    if factor == 1:
        return g32
    h, w = g32.shape
    return np.asarray(cv2.resize(g32, (w // factor, h // factor), interpolation=cv2.INTER_AREA), dtype=np.float32)


def reduced_intrinsics(intr: Intrinsics, factor: int) -> Intrinsics:
    return intr if factor == 1 else intr.scaled(intr.width // factor, intr.height // factor)


def select_features(grey: F32, n: int, min_gradient: float, mask: NDArray[np.bool_] | None = None) -> NDArray[np.int64]:
    """Up to n pixels (N, 2) as (u, v) of highest |dI/dv|, local maxima of a 3x3 neighbourhood."""
    dy = np.abs(cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)) / 8.0
    peak = (dy >= cv2.dilate(dy, np.ones((3, 3), np.uint8))) & (dy >= min_gradient)
    if mask is not None:
        peak &= mask
    vs, us = np.nonzero(peak)
    if len(vs) > n:
        keep = np.argpartition(-dy[vs, us], n - 1)[:n]
        vs, us = vs[keep], us[keep]
    return np.column_stack([us, vs]).astype(np.int64)


def tukey_evidence(E: F64, e_max: float) -> F64:
    """Tukey biweight of the match error (eq. 3): (1 - (E/Emax)^2)^2 below Emax, else 0."""
    q = np.asarray(E, dtype=np.float64) / e_max
    return np.where(q < 1.0, (1.0 - q**2) ** 2, 0.0)


def closest_approach(c1: F64, d1: F64, c2: F64, d2: F64) -> tuple[F64, F64, F64]:
    """argmin over (r, r') of |c1 + r d1 - (c2 + r' d2)| for unit rays (eq. 2): r, r', gap [m]."""
    h = c2 - c1
    b = np.einsum("ij,ij->i", d1, d2)
    d = d1 @ h if h.ndim == 1 else np.einsum("ij,ij->i", d1, h)
    e = d2 @ h if h.ndim == 1 else np.einsum("ij,ij->i", d2, h)
    den = np.maximum(1.0 - b**2, 1e-15)
    r = (d - b * e) / den
    r2 = b * r - e
    gap = np.linalg.norm(c1 + r[:, None] * d1 - (c2 + r2[:, None] * d2), axis=1)
    return r, r2, gap


def _epipolar(uv1: F64, p1: CameraPose, p2: CameraPose, intr: Intrinsics) -> tuple[F64, F64, F64]:
    """Rays of the features and the line p2(rho) = (a_xy + rho b_xy) / (a_z + rho b_z), rho = 1/r."""
    d1 = pixel_rays(uv1, p1, intr)
    K = intr.matrix()
    a = d1 @ p2.rotation @ K.T  # K R2^T d1, row-wise
    b = K @ p2.rotation.T @ (p1.position - p2.position)
    return d1, a, np.broadcast_to(b, a.shape)


def _line(a: F64, b: F64, rho: F64) -> tuple[F64, F64]:
    """Pixel (u, v) on the epipolar line for inverse depths rho (F, S) -> two (F, S) arrays."""
    x = a[:, None, 0] + rho * b[:, None, 0]
    y = a[:, None, 1] + rho * b[:, None, 1]
    z = a[:, None, 2] + rho * b[:, None, 2]
    z = np.where(np.abs(z) < 1e-9, 1e-9, z)
    return x / z, y / z


def _ssd(g2: F32, tmpl: F32, u: F64, v: F64, offs: F64, lim: tuple[float, float]) -> tuple[F64, NDArray[np.bool_]]:
    """E (F, S) of templates (F, W) against g2 windows centred at (u, v) (F, S); inside mask."""
    F, S = u.shape
    W = len(offs)
    mx = (u[:, :, None] + offs[None, None, :, 0]).reshape(F, S * W).astype(np.float32)
    my = (v[:, :, None] + offs[None, None, :, 1]).reshape(F, S * W).astype(np.float32)
    samp = cv2.remap(g2, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE).reshape(F, S, W)
    E = ((samp - tmpl[:, None, :]) ** 2).sum(axis=2).astype(np.float64)
    half = 1.0 + float(np.abs(offs).max())
    inside = (u >= half) & (u <= lim[0] - 1 - half) & (v >= half) & (v <= lim[1] - 1 - half)
    return E, inside


def track(
    g1: F32,
    g2: F32,
    uv1: NDArray[np.int64],
    pose1: CameraPose,
    pose2: CameraPose,
    intr: Intrinsics,
    params: StereoParams,
) -> tuple[F64, F64, F64, NDArray[np.bool_]]:
    """Track features from g1 into g2 along their epipolar lines: uv2 (F,2), rho (F,), E (F,), ok (F,)."""
    F = len(uv1)
    if F == 0:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool)
    hw = params.window // 2
    gy, gx = np.mgrid[-hw : hw + 1, -hw : hw + 1]
    offs = np.column_stack([gx.ravel(), gy.ravel()]).astype(np.float64)
    tmpl = g1[
        uv1[:, 1, None] + offs[None, :, 1].astype(np.int64),
        uv1[:, 0, None] + offs[None, :, 0].astype(np.int64),
    ]
    _, a, b = _epipolar(uv1.astype(np.float64), pose1, pose2, intr)
    rho_lo, rho_hi = -0.15 / params.r_min, 1.0 / params.r_min
    # pixels per unit inverse depth, per feature (the line is nearly straight and uniform in rho)
    u0, v0 = _line(a, b, np.array([[rho_lo, rho_hi]]))
    span = np.hypot(u0[:, 1] - u0[:, 0], v0[:, 1] - v0[:, 0])
    n_s = max(8, math.ceil(float(span.max(initial=1.0)) / params.search_step_px) + 1)
    rho = np.linspace(rho_lo, rho_hi, n_s)
    drho = rho[1] - rho[0]
    us, vs = _line(a, b, np.broadcast_to(rho, (F, n_s)))
    lim = (float(intr.width), float(intr.height))
    E, inside = _ssd(g2, tmpl, us, vs, offs, lim)
    E = np.where(inside, E, np.inf)
    k = np.argmin(E, axis=1)
    rows = np.arange(F)
    e_best = E[rows, k]
    # uniqueness: the best minimum must stand out from any other minimum >= 1.5 px away. Both are
    # refined first: on the coarse 0.5 px samples a periodic texture (a stripe period along the
    # line) can give either minimum the lower value, and the near end of the search then made
    # confident depths of a few cm in front of striped objects.
    sep = max(2, math.ceil(1.5 / params.search_step_px))
    far = np.abs(np.arange(n_s)[None, :] - k[:, None]) >= sep
    E_far = np.where(far, E, np.inf)
    # the other candidate: the lowest local minimum far from the best (else the lowest far sample)
    local = np.zeros_like(far)
    local[:, 1:-1] = (E[:, 1:-1] <= E[:, :-2]) & (E[:, 1:-1] <= E[:, 2:])
    E_loc = np.where(local, E_far, np.inf)
    k2 = np.argmin(E_loc, axis=1)
    has2 = np.isfinite(E_loc[rows, k2])
    ok = np.isfinite(e_best) & (k > 0) & (k < n_s - 1)
    px_per_rho = np.maximum(span / (rho_hi - rho_lo), 1e-9)

    def refine(kk: NDArray[np.int64]) -> tuple[F64, F64, F64, NDArray[np.bool_]]:
        """Parabola through the three coarse samples, then tighter brackets on the resampled SSD."""
        kc = np.clip(kk, 1, n_s - 2)
        r_f = rho[kc] + drho * _parabola(E[rows, kc - 1], E[rows, kc], E[rows, kc + 1])
        good = np.ones(F, dtype=bool)
        for step in params.refine_steps_px:
            dr = step / px_per_rho
            trial = r_f[:, None] + dr[:, None] * np.array([-1.0, 0.0, 1.0])[None, :]
            ut, vt = _line(a, b, trial)
            Et, ins = _ssd(g2, tmpl, ut, vt, offs, lim)
            good &= ins.all(axis=1)
            r_f = r_f + dr * _parabola(Et[:, 0], Et[:, 1], Et[:, 2])
        uf, vf = _line(a, b, r_f[:, None])
        Ef, ins = _ssd(g2, tmpl, uf, vf, offs, lim)
        return np.column_stack([uf[:, 0], vf[:, 0]]), r_f, Ef[:, 0], good & ins[:, 0]

    uv_1, rho_1, e_1, ok_1 = refine(k)
    e_other = E_far.min(axis=1)  # no second minimum: the coarse samples away from the best
    uv_f, rho_f, e_f, ok = uv_1, rho_1, e_1, ok & ok_1
    if has2.any():
        uv_2, rho_2, e_2, ok_2 = refine(k2)
        # refined onto the same minimum (a shoulder of one basin): not a second match
        apart = np.abs(rho_2 - rho_1) * px_per_rho >= 1.5
        real2 = has2 & ok_2 & apart
        e_other = np.where(real2, e_2, e_other)
        swap = real2 & (e_2 < e_1)
        e_other = np.where(swap, e_1, e_other)
        uv_f = np.where(swap[:, None], uv_2, uv_1)
        rho_f, e_f = np.where(swap, rho_2, rho_1), np.where(swap, e_2, e_1)
        ok = np.where(swap, ok_2, ok)  # k2 is a local minimum: inside the search
        # a best match nearer than another acceptable one is dropped (see `ambiguous_e`); a farther
        # best keeps the ratio test alone, as most features on irregular texture have some weak
        # match along the long near end of the line and dropping them all cost a tenth of the depth
        ok &= ~(real2 & (e_other < params.ambiguous_e) & (rho_f > np.where(swap, rho_1, rho_2)))
    ok &= e_other >= params.uniqueness * np.maximum(e_f, params.e_floor)
    return uv_f, rho_f, e_f, ok


def _parabola(em: F64, e0: F64, ep: F64) -> F64:
    """Offset of the parabola's minimum through (-1, em), (0, e0), (1, ep), limited to [-1, 1]."""
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        den = em - 2.0 * e0 + ep
        off = np.where(den > 1e-12, 0.5 * (em - ep) / den, 0.0)
    return np.clip(np.nan_to_num(off), -1.0, 1.0)


def depth_from_pair(
    first: View,
    second: View,
    params: StereoParams,
    column_band: tuple[float, float] | None = None,
) -> DepthFeatures:
    """Features of `first` tracked into `second` and triangulated (odometry frame).

    `column_band` keeps features whose column lies in [lo, hi] of the reduced image: the paper's
    "marginal features are disregarded"; rows near the border are always marginal.
    """
    g1 = reduce_image(first.image, params.reduce)
    g2 = reduce_image(second.image, params.reduce)
    intr = reduced_intrinsics(first.intrinsics, params.reduce)
    if g1.shape != (intr.height, intr.width) or g2.shape != g1.shape:
        raise ValueError(f"image {g1.shape} does not match intrinsics {intr.width}x{intr.height}")
    m = params.margin_px + params.window // 2
    mask = np.zeros(g1.shape, dtype=bool)
    mask[m : intr.height - m, m : intr.width - m] = True
    if column_band is not None:
        cols = np.arange(intr.width)
        mask[:, (cols < column_band[0]) | (cols > column_band[1])] = False
    uv1 = select_features(g1, params.n_features, params.min_gradient, mask)
    p1, p2 = first.camera_pose(), second.camera_pose()
    uv2, _, E, ok = track(g1, g2, uv1, p1, p2, intr, params)
    ok &= params.e_max > E
    uv1f = uv1[ok].astype(np.float64)
    uv2 = uv2[ok]
    E = E[ok]
    d1 = pixel_rays(uv1f, p1, intr)
    d2 = pixel_rays(uv2, p2, intr)
    r, r2, _ = closest_approach(p1.position, d1, p2.position, d2)
    keep = (r >= params.r_min) & (r <= params.r_max) & (r2 > 0)
    pts = 0.5 * (p1.position + r[:, None] * d1 + p2.position + r2[:, None] * d2)
    # sigma_r from the pixel uncertainty: |d uv2 / d rho| px per (1/m), sigma_r = r^2 sigma_rho
    _, a, b = _epipolar(uv1f, p1, p2, intr)
    rho = 1.0 / np.maximum(r, 1e-6)
    ua, va = _line(a, b, np.column_stack([rho - 1e-3, rho + 1e-3]))
    px_per_rho = np.hypot(ua[:, 1] - ua[:, 0], va[:, 1] - va[:, 0]) / 2e-3
    sigma_r = r**2 * params.sigma_px / np.maximum(px_per_rho, 1e-9)
    return DepthFeatures(
        uv1=uv1f[keep],
        uv2=uv2[keep],
        points=pts[keep],
        r=r[keep],
        sigma_r=sigma_r[keep],
        error=E[keep],
        evidence=tukey_evidence(E[keep], params.e_max),
        camera=p1.position.copy(),
        n_candidates=len(uv1),
    )
