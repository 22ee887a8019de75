"""One-frame depth-from-focus floor segmentation (Pacheco et al., "A monocular occupancy grid for local WMR
navigation", sections 2.1-3.1).

Pipeline per frame:
1. grey image -> Gaussian pyramid down to the working level (the paper: 768x576 -> 384x288 -> 192x144 ->
   96x72; other sizes take the number of levels that brings the width nearest 96, e.g. 640x480 -> 80x60);
2. brightness normalisation (energies and brightness divided by a floor reference brightness);
3. modified-Laplacian energy (eq. 3) on the working level;
4. the 9x7 array of patch means of the energy, patch standard deviations of the energy (and, beyond the
   paper, patch mean brightness);
5. the 9x7 array explored top to bottom against per-row thresholds (calibrated on floor-only frames):
   patches out of the floor's range are candidates, and inside candidate patches obstacle pixels are
   segmented at the working resolution (per-row pixel thresholds, then half-maximum boundaries so the
   mask ends on the real step: beyond the paper, for the map's precision);
6. blob analysis (areas and extremes, small blobs removed);
7. the floor-model check (section 3.1): the previous frame predicted into this one through the flat floor
   and odometry; obstacle blobs whose texture and binary shape the flat floor explains (better than a
   vertical face would) are floor texture changes, not obstacles;
8. per image column, scanning up from the robot: free floor pixels and the obstacle's base
   (`column_evidence`, `refine_bases`), which `focus_method` turns into grid evidence.

Everything here is pure numpy/OpenCV on arrays; `mapping.focus_method` ties it to poses and the grid.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]
BoolA = NDArray[np.bool_]

PAPER_WORK_WIDTH = 96  # the paper's top pyramid level is 96x72
PATCH_COLS, PATCH_ROWS = 9, 7  # the paper's 9x7 array
THRESHOLDS_VERSION = 1


@dataclass(frozen=True, slots=True)
class FocusParams:
    """Parameters of the focus method. Defaults follow the paper where it gives a value."""

    work_width: int = PAPER_WORK_WIDTH  # pyramid levels chosen so the working width is nearest this [px]
    patch_cols: int = PATCH_COLS
    patch_rows: int = PATCH_ROWS
    # Fine segmentation inside candidate patches. The paper segments "within the 96x72 resolution" without
    # giving the rule; we threshold the 3x3-window energy and brightness of each pixel per image row.
    local_window: int = 3  # [px] window of the pixel high-energy test ("energy over 3x3 windows")
    wide_window: int = 5  # [px] window of the pixel low-energy and brightness tests (steadier on texture)
    use_low_energy: bool = True  # beyond the paper: floor texture missing = not floor (plain walls)
    use_brightness: bool = True  # beyond the paper: floor radiance out of its calibrated band = not floor
    candidate_dilate: int = 1  # [patches] the fine search also covers neighbours of candidate patches
    min_blob_px: int = 6  # [px at the working level] blob analysis: smaller blobs are removed
    refine_px: int = 3  # [px] reach of the half-maximum boundary refinement of the mask (0 = off)
    # Floor-model check (section 3.1). Not quantified in the paper; these are our choices.
    use_floor_model: bool = True
    qsm_base_band_px: int = 2  # rows above a blob's lower boundary that lie on the floor even for a 3D obstacle
    qsm_min_px: int = 12  # voting pixels needed inside a blob to judge it (plain blobs stay obstacles)
    qsm_flat_frac: float = 0.15  # at most this fraction of the votes may favour a face -> flat texture
    qsm_min_iou: float = 0.5  # predicted vs observed blob overlap needed to call it flat
    qsm_residual_k: float = 4.0  # tolerance = k x the median floor residual ...
    qsm_residual_min: float = 0.06  # ... and at least this (fraction of the floor brightness)
    # From segmentation to evidence (beyond the paper, see focus_method's docstring).
    base_spill_px: int = 1  # [px] how far a (refined) region still smears its boundary (eq. 3's support)
    refine_bases: bool = True  # sub-pixel obstacle bases from the column's brightness step
    base_reach_px: int = 4  # [px] how far below a base pixel the step is looked for
    side_angle: float = math.radians(25.0)  # [rad] bases on boundaries this close to vertical edges are dropped
    free_guard_px: int = 1  # [px] floor pixels this close to an obstacle region give no free evidence
    free_behind_obstacles: bool = False  # floor pixels above an obstacle in the same column give free cells
    # Occupancy. The paper gives the Bayes rule and unknown = 0.5, not the values.
    p_free: float = 0.35  # P(O | floor pixel)
    p_occ: float = 0.8  # P(O | obstacle base)
    hit_offset: float = 0.025  # [m] the occupied evidence goes this far behind the face (half a cell)
    obstacle_depth: float = 0.10  # [m] presumed thickness behind an obstacle's face (a thin wall) ...
    p_behind: float = 0.6  # ... a prior that saturates there: a later view of the floor overrides it
    max_range: float = 6.0  # [m] pixels whose floor point is further are ignored (a pixel is > 2 cells there)
    grid_size: float = 8.0  # [m] side of the local grid
    grid_resolution: float = 0.05  # [m]
    geometry: str = "pinhole"  # "pinhole" (exact, mapping.camera) or "paper" (eq. 2, needs a fixed camera)

    def __post_init__(self) -> None:
        if self.geometry not in ("pinhole", "paper"):
            raise ValueError(f"geometry: must be 'pinhole' or 'paper', not {self.geometry!r}")
        if self.work_width < 8 or self.patch_cols < 1 or self.patch_rows < 1:
            raise ValueError("work_width must be >= 8 and the patch array at least 1x1")
        if not (0.0 < self.p_free < 0.5 < self.p_occ < 1.0 and 0.5 <= self.p_behind < 1.0):
            raise ValueError("need 0 < p_free < 0.5 < p_occ < 1 and 0.5 <= p_behind < 1")


def pyramid_levels(width: int, target: int = PAPER_WORK_WIDTH) -> int:
    """Number of pyrDown levels that brings `width` nearest `target` (768 -> 3 for 96; 640 -> 3 for 80)."""
    if width <= target:
        return 0
    return max(0, round(math.log2(width / target)))


def working_image(image: NDArray[np.uint8], levels: int) -> F32:
    """Grey float32 image after `levels` Gaussian pyramid steps (kept float: at 10% light the floor texture is
    below one grey level at full resolution and only the averaged levels carry it)."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    out: F32 = np.asarray(grey, np.float32)
    for _ in range(levels):
        out = _f32(cv2.pyrDown(out))
    return out


def _f32(a: Any) -> F32:
    """OpenCV results typed as float32 arrays (no copy when they already are)."""
    return np.asarray(a, np.float32)


def modified_laplacian(img: F32) -> F32:
    """Eq. 3: |2i - i(x-1) - i(x+1)| + |2i - i(y-1) - i(y+1)| (borders replicated)."""
    dxx = cv2.Sobel(img, cv2.CV_32F, 2, 0, ksize=1, borderType=cv2.BORDER_REPLICATE)
    dyy = cv2.Sobel(img, cv2.CV_32F, 0, 2, ksize=1, borderType=cv2.BORDER_REPLICATE)
    return _f32(np.abs(dxx) + np.abs(dyy))


def patch_means(a: F32, cols: int, rows: int) -> F32:
    """Mean of `a` over a rows x cols array of equal patches covering the image (area weights)."""
    return _f32(cv2.resize(a, (cols, rows), interpolation=cv2.INTER_AREA))


def box(a: F32, k: int) -> F32:
    return _f32(cv2.blur(a, (k, k), borderType=cv2.BORDER_REPLICATE)) if k > 1 else a


@dataclass(frozen=True, slots=True)
class FocusMeasures:
    """Raw (not yet brightness-normalised) focus measures of one frame at the working level."""

    work: F32  # grey working image (h, w)
    energy: F32  # modified Laplacian (h, w)
    local_energy: F32  # `local_window` box mean of the energy (h, w)
    low_energy: F32  # `wide_window` box mean of the energy (h, w)
    local_bright: F32  # `wide_window` box mean of the grey image (h, w)
    patch_energy: F32  # (patch_rows, patch_cols) mean energy
    patch_std: F32  # std of the energy within each patch
    patch_bright: F32  # mean grey level


def measure(image: NDArray[np.uint8], params: FocusParams, levels: int | None = None) -> FocusMeasures:
    """Stages 1, 3 and 4: pyramid, modified-Laplacian energy and the patch statistics."""
    lv = pyramid_levels(image.shape[1], params.work_width) if levels is None else levels
    work = working_image(image, lv)
    return measure_work(work, params)


def measure_work(work: F32, params: FocusParams) -> FocusMeasures:
    """Focus measures of a grey working-level image."""
    ml = modified_laplacian(work)
    c, r = params.patch_cols, params.patch_rows
    pe = patch_means(ml, c, r)
    pe2 = patch_means(ml * ml, c, r)
    ps = np.sqrt(np.maximum(pe2 - pe * pe, 0.0)).astype(np.float32)
    return FocusMeasures(
        work=work,
        energy=ml,
        local_energy=box(ml, params.local_window),
        low_energy=box(ml, params.wide_window),
        local_bright=box(work, params.wide_window),
        patch_energy=pe,
        patch_std=ps,
        patch_bright=patch_means(work, c, r),
    )


@dataclass(frozen=True, slots=True)
class FocusThresholds:
    """Per-row floor thresholds (brightness-normalised units), calibrated on floor-only frames.

    Patch rows are indexed top (far) to bottom (near) like the 9x7 array; pixel rows like the working image.
    """

    work_shape: tuple[int, int]  # (h, w) of the working image they were calibrated for
    patch_energy_hi: tuple[float, ...]  # (patch_rows,)
    patch_std_hi: tuple[float, ...]
    patch_energy_lo: tuple[float, ...]
    patch_bright_lo: tuple[float, ...]
    patch_bright_hi: tuple[float, ...]
    pixel_energy_hi: tuple[float, ...]  # (h,)
    pixel_energy_lo: tuple[float, ...]
    pixel_bright_lo: tuple[float, ...]
    pixel_bright_hi: tuple[float, ...]
    meta: dict[str, Any] = field(default_factory=dict)  # illuminations, frame counts, margins

    def arrays(self) -> dict[str, F32]:
        return {
            f.name: np.asarray(getattr(self, f.name), np.float32) for f in fields(self) if f.name.endswith(("hi", "lo"))
        }

    def merged(self, other: FocusThresholds) -> FocusThresholds:
        """The envelope of two calibrations of the same camera pose (say, a second illumination later)."""
        if other.work_shape != self.work_shape or len(other.patch_energy_hi) != len(self.patch_energy_hi):
            raise ValueError("focus thresholds: cannot merge calibrations of different shapes")
        a, b = self.arrays(), other.arrays()
        kw: dict[str, Any] = {
            k: tuple(float(v) for v in (np.maximum(a[k], b[k]) if k.endswith("hi") else np.minimum(a[k], b[k])))
            for k in a
        }
        ill = list(self.meta.get("illuminations", [])) + list(other.meta.get("illuminations", []))
        frames = int(self.meta.get("frames", 0)) + int(other.meta.get("frames", 0))
        return FocusThresholds(self.work_shape, meta={**self.meta, "illuminations": ill, "frames": frames}, **kw)

    def to_json(self) -> str:
        d = asdict(self)
        d["version"] = THRESHOLDS_VERSION
        d["work_shape"] = list(self.work_shape)
        return json.dumps(d, indent=1)

    @classmethod
    def from_json(cls, text: str) -> FocusThresholds:
        d = json.loads(text)
        if d.pop("version", None) != THRESHOLDS_VERSION:
            raise ValueError(f"focus thresholds: version must be {THRESHOLDS_VERSION}")
        kw: dict[str, Any] = {
            "work_shape": (int(d["work_shape"][0]), int(d["work_shape"][1])),
            "meta": d.get("meta", {}),
        }
        for f in fields(cls):
            if f.name.endswith(("hi", "lo")):
                kw[f.name] = tuple(float(v) for v in d[f.name])
        th = cls(**kw)
        th.check()
        return th

    def check(self, patch_rows: int | None = None) -> None:
        """Raise ValueError when the arrays do not fit together."""
        h = self.work_shape[0]
        pr = len(self.patch_energy_hi)
        for name, arr in self.arrays().items():
            want = pr if name.startswith("patch") else h
            if arr.shape != (want,):
                raise ValueError(f"focus thresholds: {name} has {arr.shape[0]} rows, expected {want}")
        if patch_rows is not None and pr != patch_rows:
            raise ValueError(f"focus thresholds: {pr} patch rows, the method uses {patch_rows}")


def save_thresholds(th: FocusThresholds, path: str | Path) -> None:
    """Write thresholds as JSON (atomically: write a sibling then rename)."""
    p = Path(path)
    tmp = p.with_suffix(p.suffix + ".tmp")
    tmp.write_text(th.to_json())
    tmp.replace(p)


def load_thresholds(path: str | Path) -> FocusThresholds:
    p = Path(path)
    try:
        return FocusThresholds.from_json(p.read_text())
    except (KeyError, TypeError, json.JSONDecodeError) as e:
        raise ValueError(f"{p}: not a focus thresholds file ({e})") from e


def floor_reference(m: FocusMeasures, th: Mapping[str, F32] | None) -> float:
    """Floor brightness used to normalise this frame.

    The paper normalises by the average image brightness; an obstacle that fills part of the view biases
    that average (a bright wall darkens the normalised floor), so we use the median brightness of the patches
    whose texture looks like floor, preferring the lower half of the view (the robot's vicinity, where the
    paper expects floor), falling back to the median of all patches.
    """
    ref0 = float(np.median(m.patch_bright))
    if th is None or ref0 <= 0:
        return max(ref0, 1e-3)
    e, s = m.patch_energy / ref0, m.patch_std / ref0
    ok = (
        (e <= th["patch_energy_hi"][:, None])
        & (s <= th["patch_std_hi"][:, None])
        & (e >= th["patch_energy_lo"][:, None])
    )
    near = ok.copy()
    near[: ok.shape[0] // 2] = False
    if near.sum() >= max(3, ok.shape[1] // 2):
        return max(float(np.median(m.patch_bright[near])), 1e-3)
    if ok.sum() >= max(3, ok.size // 8):
        return max(float(np.median(m.patch_bright[ok])), 1e-3)
    return max(ref0, 1e-3)


@dataclass(frozen=True, slots=True)
class Blob:
    """A connected obstacle region at the working level: label, area [px] and extremes [px]."""

    label: int
    area: int
    left: int
    top: int
    width: int
    height: int


@dataclass(frozen=True, slots=True)
class Segmentation:
    """Binary floor/obstacle result of one frame at the working level."""

    obstacle: BoolA  # (h, w) True = not floor
    candidates: BoolA  # (patch_rows, patch_cols) patches out of the floor's range
    labels: NDArray[np.int32]  # (h, w) blob label per obstacle pixel, 0 = floor
    blobs: tuple[Blob, ...]
    reference: float  # floor reference brightness [grey level]
    removed_small: int  # blobs removed by size


def segment(m: FocusMeasures, thresholds: FocusThresholds, params: FocusParams) -> Segmentation:
    """Stages 2, 5, 6: normalise, explore the patch array top to bottom, segment candidates, blob analysis."""
    th = thresholds.arrays()
    h, w = m.work.shape
    if (h, w) != thresholds.work_shape:
        raise ValueError(f"thresholds are for a {thresholds.work_shape} working image, got {(h, w)}")
    ref = floor_reference(m, th)
    inv = 1.0 / ref
    # Coarse: the 9x7 array, each row against its own thresholds (rows = distance bands; the array is
    # explored top to bottom, i.e. far to near, as a whole-array comparison).
    e = m.patch_energy * inv
    s = m.patch_std * inv
    cand = (e > th["patch_energy_hi"][:, None]) | (s > th["patch_std_hi"][:, None])
    if params.use_low_energy:
        cand |= e < th["patch_energy_lo"][:, None]
    if params.use_brightness:
        b = m.patch_bright * inv
        cand |= (b < th["patch_bright_lo"][:, None]) | (b > th["patch_bright_hi"][:, None])
    # Fine: pixels of candidate patches (and their neighbours) at the working resolution.
    search = cand.astype(np.uint8)
    if params.candidate_dilate > 0:
        k = 2 * params.candidate_dilate + 1
        search = np.asarray(cv2.dilate(search, np.ones((k, k), np.uint8)), np.uint8)
    region = cv2.resize(search, (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    le = m.local_energy * inv
    hi_e = le > th["pixel_energy_hi"][:, None]
    lo_e = np.zeros_like(hi_e)
    if params.use_low_energy:
        lo_e = m.low_energy * inv < th["pixel_energy_lo"][:, None]
    out_b = np.zeros_like(hi_e)
    dev = np.zeros_like(le)
    if params.use_brightness:
        lb = m.local_bright * inv
        out_b = (lb < th["pixel_bright_lo"][:, None]) | (lb > th["pixel_bright_hi"][:, None])
        dev = np.abs(lb - 1.0)
    obs = (hi_e | lo_e | out_b) & region
    if params.refine_px > 0 and obs.any():
        obs = _refine(obs, le, hi_e, dev, out_b, lo_e, params.refine_px)
    labels, blobs, removed = blob_analysis(obs, params.min_blob_px)
    return Segmentation(labels > 0, cand, labels, blobs, ref, removed)


def _refine(obs: BoolA, le: F32, hi_e: BoolA, dev: F32, out_b: BoolA, lo_e: BoolA, r: int) -> BoolA:
    """Half-maximum boundaries: a windowed test fires wherever its window reaches the obstacle, which smears
    a region by up to the window's half-width plus the pyramid blur, more for contrastier obstacles. A pixel
    keeps a cue only where that cue is above half its strongest value within `r` pixels, which puts the
    boundary back on the step whatever the contrast (the beyond-the-paper refinement that lets the flat-floor
    position of an obstacle's base be trusted to a pixel)."""
    k = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    peak_e = _f32(cv2.dilate(np.where(hi_e, le, 0.0).astype(np.float32), k))
    keep = hi_e & (le > 0.5 * peak_e)
    if out_b.any():
        peak_b = _f32(cv2.dilate(np.where(out_b, dev, 0.0).astype(np.float32), k))
        keep |= out_b & (dev > 0.5 * peak_b)
    keep |= lo_e
    closed = np.asarray(cv2.morphologyEx(keep.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)), bool)
    return closed & obs


def blob_analysis(mask: BoolA, min_area: int) -> tuple[NDArray[np.int32], tuple[Blob, ...], int]:
    """Connected components (8-connected) with areas and extremes; blobs smaller than `min_area` removed.

    Returns labels relabelled 1..n for the kept blobs.
    """
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    keep = np.zeros(n, np.int32)
    blobs: list[Blob] = []
    for i in range(1, n):
        x, y, bw, bh, area = (int(v) for v in stats[i])
        if area >= min_area:
            keep[i] = len(blobs) + 1
            blobs.append(Blob(len(blobs) + 1, area, x, y, bw, bh))
    return keep[np.asarray(labels)], tuple(blobs), n - 1 - len(blobs)


@dataclass(frozen=True, slots=True)
class FloorModelCheck:
    """Section 3.1: this frame's blobs against the previous frame predicted through the flat floor."""

    flat: tuple[int, ...]  # blob labels the flat floor explains (floor texture changes)
    solid: tuple[int, ...]  # blob labels that contradict it (3D obstacles)
    undecided: tuple[int, ...]  # too little overlap or texture to tell
    overlap: float  # fraction of valid pixels also seen by the previous frame
    tolerance: float  # residual above which a pixel is inconsistent [fraction of floor brightness]


def _base_band(obs: BoolA, k: int) -> BoolA:
    """Obstacle pixels within `k` rows above the lower boundary of their region (they lie on the floor)."""
    band = np.zeros_like(obs)
    h = obs.shape[0]
    for d in range(1, k + 1):
        below_free = np.ones_like(obs)
        below_free[: h - d] = ~obs[d:]
        band |= obs & below_free
    return band


def run_bottoms(obstacle: BoolA) -> NDArray[np.intp]:
    """For each pixel, the lowest row of the vertical run of `obstacle` pixels it belongs to (itself if floor)."""
    h = obstacle.shape[0]
    rows = np.broadcast_to(np.arange(h)[:, None], obstacle.shape)
    below = np.zeros_like(obstacle)
    below[: h - 1] = obstacle[1:]
    ends = np.where(obstacle & ~below, rows, h)  # the lowest pixel of each run
    nearest_end = np.minimum.accumulate(ends[::-1], axis=0)[::-1]  # first run end at or below each pixel
    return np.where(obstacle, nearest_end, rows).astype(np.intp)


def floor_model_check(
    cur: FocusMeasures,
    seg: Segmentation,
    prev_work: F32,
    prev_reference: float,
    prev_obstacle: BoolA,
    flat_map: tuple[F32, F32],
    face_map: tuple[F32, F32],
    overlap: BoolA,
    params: FocusParams,
) -> FloorModelCheck:
    """Compare this frame with the previous one predicted through the flat-floor model (section 3.1).

    `flat_map` gives, for each pixel of this frame, the previous frame's pixel that saw the same floor point
    (odometry and the floor map); `overlap` marks pixels whose floor point the previous frame saw. A floor
    texture change lies on the floor, so its grey values and its binary shape are predicted; a 3D obstacle
    breaks the prediction above its base. Beyond the paper, each blob pixel is also predicted under the
    rival hypothesis, a vertical face standing on the blob's base in that column (`face_map`, where the
    previous frame saw that face point), and only pixels where the two predictions differ by more than the
    tolerance vote, for the hypothesis with the smaller residual. So nothing is concluded from small
    baselines, turns on the spot or stripes along the parallax (where face and floor look alike), and
    blobs without such evidence (plain obstacles) stay obstacles: the safe side.
    """
    blobs = seg.blobs
    n_valid = max(int(overlap.size), 1)
    if not blobs or not overlap.any():
        return FloorModelCheck((), (), tuple(b.label for b in blobs), float(overlap.sum()) / n_valid, 0.0)
    k3 = np.ones((3, 3), np.uint8)
    cur_n = cur.work / seg.reference

    def residual(mx: F32, my: F32) -> tuple[F32, F32]:
        pred = _f32(cv2.remap(prev_work, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))
        pred /= prev_reference
        hi = _f32(cv2.dilate(pred, k3))
        lo = _f32(cv2.erode(pred, k3))
        # tolerant of a one-pixel misregistration (odometry, calibration)
        return pred, np.maximum(np.maximum(cur_n - hi, lo - cur_n), 0.0).astype(np.float32)

    pred_flat, r_flat = residual(*flat_map)
    pred_face, r_face = residual(*face_map)
    pred_obs = cv2.remap(prev_obstacle.astype(np.uint8), flat_map[0], flat_map[1], cv2.INTER_NEAREST) > 0
    floor_ov = overlap & ~seg.obstacle
    base_noise = float(np.median(r_flat[floor_ov])) if floor_ov.sum() > 20 else 0.0
    tol = max(params.qsm_residual_k * base_noise, params.qsm_residual_min)
    # a vote needs the two predictions to differ and one of them to fit clearly better
    judge = overlap & (np.abs(pred_face - pred_flat) > 2.0 * tol) & (np.abs(r_face - r_flat) > 0.5 * tol)
    judge &= ~_base_band(seg.obstacle, params.qsm_base_band_px)
    for_face = r_face < r_flat
    flat: list[int] = []
    solid: list[int] = []
    undecided: list[int] = []
    for b in blobs:
        ys, xs = slice(b.top, b.top + b.height), slice(b.left, b.left + b.width)
        mine = seg.labels[ys, xs] == b.label
        ov = mine & overlap[ys, xs]
        j = mine & judge[ys, xs]
        nj = int(j.sum())
        if nj < params.qsm_min_px or ov.sum() < 0.5 * b.area:
            undecided.append(b.label)
            continue
        frac_face = float(for_face[ys, xs][j].sum()) / nj
        # and the flat prediction must itself fit, not just fit better than a wrong face hypothesis
        frac_fit = float((r_flat[ys, xs][j] <= tol).sum()) / nj
        p = pred_obs[ys, xs] & overlap[ys, xs]
        iou = float((ov & p).sum()) / max(float((ov | p).sum()), 1.0)
        if frac_face <= params.qsm_flat_frac and frac_fit >= 1 - params.qsm_flat_frac and iou >= params.qsm_min_iou:
            flat.append(b.label)
        elif frac_face >= 0.5:
            solid.append(b.label)
        else:
            undecided.append(b.label)
    return FloorModelCheck(tuple(flat), tuple(solid), tuple(undecided), float(overlap.sum()) / n_valid, tol)


def column_evidence(
    obstacle: BoolA,
    valid: BoolA,
    behind: bool,
    spill: int = 3,
    guard: int = 0,
    vertical: F32 | None = None,
    side_angle: float = math.radians(25.0),
) -> tuple[BoolA, tuple[NDArray[np.intp], NDArray[np.intp]]]:
    """Free pixels and obstacle-base pixels (rows, cols) of each image column, scanning up from the robot.

    The lowest pixel of an obstacle region in a column is where the obstacle meets the floor (its flat-floor
    point is right); the pixels above it are the obstacle's face, whose flat-floor points lie behind the
    obstacle (the paper's enlarged obstacles), so they give no evidence.

    The measurement windows smear a region about `spill` pixels onto the floor all round, so a region's
    bases come from its core (pixels more than `spill` from the floor, by the distance transform): the
    lowest core pixel of each column's run. A region without a core (a plain obstacle's edge band, a thin
    pole) keeps its runs, each moved up by `spill` rows or to its centre if it is thinner than that.
    Smeared pixels are not free, nor floor pixels within `guard` of a region (an obstacle's floor-like
    stripe at its edge must not clear the cells of its face). With `behind`, floor pixels above an obstacle
    (seen over a low obstacle) are free and every run gives a base; otherwise only floor below the first run
    is free and only the first run gives a base.

    With `vertical` (the image direction of the world vertical per pixel, `floor_geometry.
    vertical_directions`), bases whose boundary runs within `side_angle` of it are dropped: they are on an
    obstacle's vertical side edge above the floor (perspective makes an obstacle wider at the top), and
    their flat-floor point lies beside and behind the obstacle.
    """
    h, w = obstacle.shape
    rows = np.arange(h)[:, None]
    near = obstacle
    if guard > 0:
        k = np.ones((2 * guard + 1, 2 * guard + 1), np.uint8)
        near = np.asarray(cv2.dilate(obstacle.astype(np.uint8), k), bool)
    floor = valid & ~near
    if not behind:
        floor &= rows > _first_from_bottom(near)[None, :]
    if not obstacle.any():
        return floor, (np.zeros(0, np.intp), np.zeros(0, np.intp))
    m8 = obstacle.astype(np.uint8)
    if spill > 0:
        dist = cv2.distanceTransform(m8, cv2.DIST_L2, 5)
        core = np.asarray(dist > spill)
        n, labels = cv2.connectedComponents(m8, connectivity=8, ltype=cv2.CV_32S)
        has_core = np.bincount(labels[core], minlength=n) > 0
        coreless = obstacle & ~has_core[np.asarray(labels)]
    else:
        core = obstacle
        coreless = np.zeros_like(obstacle)
    # runs of the mask in each column, numbered from the bottom (1 = nearest the robot)
    below = np.zeros_like(obstacle)
    below[: h - 1] = obstacle[1:]
    bottom = obstacle & ~below
    run = np.cumsum(bottom[::-1], axis=0)[::-1] * obstacle
    if not behind:
        run = np.where(run == 1, run, 0)
    key = np.where(run > 0, np.arange(w)[None, :] * (h + 1) + run, 0)
    nk = w * (h + 1) + h + 1
    r_all = np.broadcast_to(rows, (h, w))
    sel = run > 0
    lo_row = np.full(nk, -1, np.intp)  # lowest (largest row index) pixel of the run
    np.maximum.at(lo_row, key[sel], r_all[sel])
    length = np.bincount(key[sel], minlength=nk)
    base = np.full(nk, -1, np.intp)
    c_sel = sel & core & ~coreless
    np.maximum.at(base, key[c_sel], r_all[c_sel])
    cl = np.zeros(nk, bool)
    cl[key[sel & coreless]] = True
    k_ok = np.flatnonzero((lo_row >= 0) & ((base >= 0) | cl))
    lo = lo_row[k_ok]
    touching = lo == h - 1  # the run leaves the bottom edge: its base is not in view, keep the edge
    shift = np.where(touching, 0, np.minimum(spill, length[k_ok] // 2))
    r_out = np.where(cl[k_ok], lo - shift, base[k_ok])
    c_out = k_ok // (h + 1)
    ok = valid[r_out, c_out]
    if vertical is not None and ok.any():
        sm = cv2.GaussianBlur(m8.astype(np.float32), (5, 5), 1.0)
        gu = cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3)[r_out, c_out]
        gv = cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3)[r_out, c_out]
        g = np.hypot(gu, gv)
        vu, vv = vertical[r_out, c_out, 0], vertical[r_out, c_out, 1]
        # boundary tangent (-gv, gu) against the vertical direction
        along = np.abs(-gv * vu + gu * vv) > math.cos(side_angle) * np.maximum(g, 1e-9)
        ok &= ~(along & (g > 1e-3))
    return floor, (r_out[ok], c_out[ok])


def _first_from_bottom(mask: BoolA) -> NDArray[np.intp]:
    """Row of the lowest True pixel of each column, -1 where none."""
    h = mask.shape[0]
    return np.where(mask.any(axis=0), h - 1 - np.argmax(mask[::-1], axis=0), -1)


def refine_bases(
    img: F32, obstacle: BoolA, rows: NDArray[np.intp], cols: NDArray[np.intp], reach: int = 4, min_step: float = 0.15
) -> NDArray[np.float64]:
    """Sub-pixel row of the floor/obstacle boundary at each base pixel (rows, cols) of `obstacle`.

    Beyond the paper: the working level is coarse (a pixel is ~2 cm of floor at 1 m) and a windowed mask
    ends a pixel or two off the real step, so in each column the brightness of `img` (normalised, floor ~1)
    is followed down from inside the obstacle (`reach` rows above the base) into the floor below the mask,
    and the step is put where it crosses halfway between the obstacle's and the floor's level. Where the
    column has no clear brightness step (`min_step`), the boundary is the lower edge of the base pixel.
    Rows are in pixel units (pixel centres at integers).
    """
    h = img.shape[0]
    out = rows.astype(np.float64) + 0.5
    if rows.size == 0:
        return out
    # lowest mask pixel of each base's run (the smeared end) and the floor just below it
    low = rows.copy()
    for _ in range(reach + 1):
        nxt = np.minimum(low + 1, h - 1)
        more = (nxt > low) & obstacle[nxt, cols]
        low = np.where(more, nxt, low)
    top = np.maximum(rows - reach, 0)
    has_floor = low + 1 < h
    f_rows = np.clip(low[:, None] + np.arange(1, 4)[None, :], 0, h - 1)
    floor_lv = img[f_rows, cols[:, None]].mean(axis=1)
    o_rows = np.clip(top[:, None] - np.arange(0, 3)[None, :], 0, h - 1)
    obst_lv = np.median(img[o_rows, cols[:, None]], axis=1)
    step = obst_lv - floor_lv
    ok = has_floor & (np.abs(step) >= min_step)
    if not ok.any():
        return out
    mid = (obst_lv + floor_lv) / 2
    sign = np.sign(step)
    found = np.zeros(rows.size, bool)
    for k in range(1, 2 * reach + 3):
        y = top + k
        inside = ok & ~found & (y <= low + 1)
        y = np.minimum(y, h - 1)
        v1 = img[y, cols]
        v0 = img[y - 1, cols]
        cross = inside & ((v1 - mid) * sign < 0) & ((v0 - mid) * sign >= 0)
        den = np.where(cross, v0 - v1, 1.0)
        frac = np.clip((v0 - mid) / den, 0.0, 1.0)
        out = np.where(cross, (y - 1) + frac, out)
        found |= cross
    return out
