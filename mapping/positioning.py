"""Positioning module (Gartshore et al., sec. 2): refine the odometry pose against known features.

The odometry prediction is refined by minimising the discrepancy between the detected edges and
the projections of the known features into the image. We minimise it in bearing (the linear
camera maps bearing to column one to one) as a maximum a posteriori problem: the squared
bearing residuals weighted by the edge and feature uncertainty plus the odometry prior, solved
by Gauss-Newton with re-association and a Huber weight; the covariance is the inverse of the
information at the solution.

Also here (additions, see below): calibration of the odometry's heading drift per metre from
the feature tracks, and of its distance scale from where edges meet the floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mapping.edges import colour_weight

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PositioningParams:
    """Pose refinement settings [m, rad]."""

    enabled: bool = True  # off: poses are the raw odometry (no refinement, no calibration)
    min_votes: int = 3  # features used as landmarks
    min_confidence: float = 0.5
    max_range: float = 6.0
    gate_sigma: float = 3.0  # association gate on the predicted bearing
    min_colour_weight: float = 0.2
    huber: float = 2.0  # [sigmas]
    iterations: int = 5
    min_matches: int = 3
    # odometry prior on the increment since the last refined pose (same model as the voting)
    odo_frac: float = 0.01
    odo_heading_per_m: float = math.radians(0.5)
    base_xy: float = 0.002
    base_theta: float = math.radians(0.1)
    # Departure: the model-fit residual also carries the feature's own uncertainty and a floor
    # for unmodelled effects (sub-pixel detector bias), so a few over-confident features cannot
    # pull the pose.
    sigma_bearing_floor: float = math.radians(0.05)
    # odometry heading drift calibration (see estimate_drift)
    drift_calibration: bool = True
    drift_min_tracks: int = 4
    drift_min_observations: int = 4  # per track
    drift_step: float = math.radians(0.05)  # [rad/m] change (and > 1 std) that triggers a replay
    drift_max_frames: int = 60  # replays only while the map holds this few frames
    # Departure (addition): odometry distance scale from the floor. The camera height is known,
    # so where a vertical edge meets the floor its image row gives a metric range; the median
    # ratio of those ranges to the map's ranges to the same features rescales the odometry (the
    # bearings alone cannot: a monocular map is only known up to scale).
    scale_calibration: bool = True
    scale_min_ratios: int = 12
    scale_max_error: float = 0.15  # ratios further than this from 1 are outliers (occlusions)
    scale_step: float = 0.003  # change (and > 1 std) that triggers a replay
    scale_after_drift_std: float = math.radians(0.25)  # a drift-distorted map would bias the scale
    replay_cooldown: int = 3  # frames between two replays (bounds their cost)


@dataclass(frozen=True, slots=True)
class CameraOffset:
    """The camera's optical centre in the robot frame (x, y) [m] and its yaw offset [rad]."""

    x: float
    y: float
    yaw: float


@dataclass(frozen=True, slots=True)
class PoseEstimate:
    """Refined robot pose (x, y, heading), its covariance, and how it was obtained."""

    pose: F64  # (3,)
    cov: F64  # (3, 3)
    matches: int
    rms: float  # [rad] bearing residual of the matches
    refined: bool


def odometry_prior(delta_dist: float, delta_heading: float, heading: float, p: PositioningParams) -> F64:
    """Covariance (3, 3) of the pose increment predicted by odometry."""
    s_d = p.base_xy + p.odo_frac * abs(delta_dist)
    s_l = p.base_xy + 0.5 * abs(delta_dist) * (p.odo_heading_per_m * abs(delta_dist))
    s_t = p.base_theta + p.odo_heading_per_m * abs(delta_dist) + 0.01 * abs(delta_heading)
    c, s = math.cos(heading), math.sin(heading)
    R = np.array([[c, -s], [s, c]])
    cov = np.zeros((3, 3))
    cov[:2, :2] = R @ np.diag([s_d * s_d, s_l * s_l]) @ R.T
    cov[2, 2] = s_t * s_t
    return cov


def predict_bearings(pose: F64, off: CameraOffset, feats: F64) -> tuple[F64, F64, F64, F64]:
    """Camera-relative bearings [rad, positive left] of features (M, 2), ranges, and Jacobians.

    Returns (bearing (M,), range (M,), d bearing / d pose (M, 3), d bearing / d feature (M, 2)).
    """
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    cx, cy = x + c * off.x - s * off.y, y + s * off.x + c * off.y
    dx, dy = feats[:, 0] - cx, feats[:, 1] - cy
    r2 = dx * dx + dy * dy
    b = np.arctan2(dy, dx) - th - off.yaw
    b = np.angle(np.exp(1j * b))
    # d atan2(dy, dx) / d (cx, cy) = (dy, -dx) / r2 ; dc/dth = (-s ox - c oy, c ox - s oy)
    dbc = np.stack([dy / r2, -dx / r2], axis=1)
    dth = dbc[:, 0] * (-s * off.x - c * off.y) + dbc[:, 1] * (c * off.x - s * off.y) - 1.0
    jp = np.column_stack([dbc[:, 0], dbc[:, 1], dth])
    return b, np.sqrt(r2), jp, -dbc


def refine_pose(
    pred: F64,
    prior: F64,
    off: CameraOffset,
    hfov: float,
    bearings: F64,
    sigma_bearing: F64,
    gradients: F64,
    feat_mean: F64,
    feat_cov: F64,
    feat_colour: F64,
    p: PositioningParams,
) -> PoseEstimate:
    """MAP pose from the prediction `pred` (3,) with covariance `prior`, and bearing matches.

    bearings (N,) are the detected edges' camera-relative bearings, feat_* the landmarks.
    """
    x = np.asarray(pred, dtype=np.float64).copy()
    P_inv = np.linalg.inv(prior)
    if len(bearings) == 0 or len(feat_mean) == 0:
        return PoseEstimate(x, prior.copy(), 0, 0.0, False)
    colour_ok = (
        colour_weight(feat_colour[:, None, :], gradients[None, :, :], 4.0, 0.25) >= p.min_colour_weight
    )  # (M, N)
    n_match, rms = 0, 0.0
    H = P_inv
    for _ in range(p.iterations):
        b, rng, jp, jf = predict_bearings(x, off, feat_mean)
        front = (np.abs(b) < hfov / 2) & (rng < p.max_range) & (rng > 0.2)
        # predicted bearing variance: pose prior + feature covariance + the edge's own noise
        v_feat = np.einsum("mi,mij,mj->m", jf, feat_cov, jf)
        v_pose = np.einsum("mi,ij,mj->m", jp, prior, jp)
        fi, ei = _associate(b, v_pose + v_feat, front, bearings, sigma_bearing, colour_ok, p)
        if len(fi) < p.min_matches:
            return PoseEstimate(np.asarray(pred, dtype=np.float64).copy(), prior.copy(), len(fi), 0.0, False)
        r = np.angle(np.exp(1j * (bearings[ei] - b[fi])))
        var = sigma_bearing[ei] ** 2 + v_feat[fi] + p.sigma_bearing_floor**2
        z = np.abs(r) / np.sqrt(var)
        hub = np.where(z <= p.huber, 1.0, p.huber / np.maximum(z, 1e-12))
        W = hub / var
        J = jp[fi]
        H = J.T @ (W[:, None] * J) + P_inv
        g = J.T @ (W * r) - P_inv @ (x - pred)
        dx = np.linalg.solve(H, g)
        x = x + dx
        x[2] = math.atan2(math.sin(x[2]), math.cos(x[2]))
        n_match, rms = len(fi), float(np.sqrt(np.mean(r * r)))
        if np.all(np.abs(dx) < [1e-5, 1e-5, 1e-6]):
            break
    return PoseEstimate(x, np.linalg.inv(H), n_match, rms, True)


def _associate(
    b: F64,
    v_pred: F64,
    front: NDArray[np.bool_],
    bearings: F64,
    sigma_bearing: F64,
    colour_ok: NDArray[np.bool_],
    p: PositioningParams,
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Mutually nearest (feature, edge) pairs within the gate and colour-consistent."""
    fidx = np.flatnonzero(front)
    if len(fidx) == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    d = np.abs(np.angle(np.exp(1j * (bearings[None, :] - b[fidx, None]))))  # (F, N)
    sd = np.sqrt(v_pred[fidx, None] + sigma_bearing[None, :] ** 2 + p.sigma_bearing_floor**2)
    z = d / sd
    z[~colour_ok[fidx]] = np.inf
    z[z > p.gate_sigma] = np.inf
    best_e = np.argmin(z, axis=1)
    ok = np.isfinite(z[np.arange(len(fidx)), best_e])
    best_f = np.argmin(z, axis=0)
    mutual = best_f[best_e] == np.arange(len(fidx))
    sel = ok & mutual
    return fidx[sel], best_e[sel]


def associate(
    pose: F64,
    off: CameraOffset,
    hfov: float,
    bearings: F64,
    sigma_bearing: F64,
    gradients: F64,
    feat_mean: F64,
    feat_cov: F64,
    feat_colour: F64,
    p: PositioningParams,
    pose_cov: F64 | None = None,
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(feature, edge) index pairs of the features seen by the edges from `pose`."""
    if len(bearings) == 0 or len(feat_mean) == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    b, rng, jp, jf = predict_bearings(np.asarray(pose, np.float64), off, feat_mean)
    front = (np.abs(b) < hfov / 2) & (rng < p.max_range) & (rng > 0.2)
    v = np.einsum("mi,mij,mj->m", jf, feat_cov, jf)
    if pose_cov is not None:
        v = v + np.einsum("mi,ij,mj->m", jp, pose_cov, jp)
    ok = colour_weight(feat_colour[:, None, :], gradients[None, :, :], 4.0, 0.25) >= p.min_colour_weight
    return _associate(b, v, front, bearings, sigma_bearing, ok, p)


# -- odometry heading drift --------------------------------------------------------------------
#
# Departure (addition): the paper's results use globally corrected odometry. Odometry heading
# drifts at a near-constant rate per metre (wheel diameters, tyres), and that drift biases every
# triangulated depth by about d^2 * drift / sin(bearing) while staying consistent with the map to
# first order, so a per-frame pose refinement against the map cannot see it. Over a drive the
# feature tracks do show it (their bearing curves bend the wrong way), so we estimate the drift
# rate by a bearing-only adjustment over the stored frames: poses = odometry with the drift taken
# out, every feature re-triangulated, robust sum of squared bearing residuals plus a prior.


@dataclass(frozen=True, slots=True)
class TrackObservations:
    """Bearings of feature tracks in frames: frame index, track index, bearing, its std (K,)."""

    frame: NDArray[np.intp]
    track: NDArray[np.intp]
    bearing: F64
    sigma: F64
    n_tracks: int


def corrected_poses(step: F64, turn: F64, start: F64, drift: F64 | float, slip: F64 | None = None) -> F64:
    """Poses (..., N, 3) from odometry steps [m] and turns [rad] with `drift` [rad/m] taken out.

    Inverse of the odometry model: heading += turn - drift |step|, then a move of `step` along the
    mid heading, turned by `slip` [rad] (0 on an arc; +-pi/2 for a sideways step made of turn, drive,
    turn back between two frames). step[0] and turn[0] are ignored (the start pose). `drift` may be
    an array (K,): one pose chain per value.
    """
    dr = np.asarray(drift, np.float64)[..., None]
    st = np.asarray(step, np.float64).copy()
    st[0] = 0.0
    t = np.asarray(turn, np.float64) - dr * np.abs(st)
    t[..., 0] = 0.0
    h = start[2] + np.cumsum(t, axis=-1)
    hm = h - 0.5 * t + (0.0 if slip is None else np.asarray(slip, np.float64))
    x = start[0] + np.cumsum(st * np.cos(hm), axis=-1)
    y = start[1] + np.cumsum(st * np.sin(hm), axis=-1)
    return np.stack([x, y, h], axis=-1)


def _bearing_residuals(poses: F64, offsets: F64, obs: TrackObservations) -> tuple[F64, NDArray[np.bool_]]:
    """Residuals [rad] (..., K) of every observation after re-triangulating each track; valid mask.

    `poses` is (..., N, 3); leading dimensions are independent pose chains.
    """
    P = poses[..., obs.frame, :]
    off = offsets[obs.frame]
    c, s = np.cos(P[..., 2]), np.sin(P[..., 2])
    cx = P[..., 0] + c * off[:, 0] - s * off[:, 1]
    cy = P[..., 1] + s * off[:, 0] + c * off[:, 1]
    phi = P[..., 2] + off[:, 2] + obs.bearing
    nx, ny = -np.sin(phi), np.cos(phi)
    w = 1.0 / obs.sigma**2
    rhs = nx * cx + ny * cy
    n = obs.n_tracks
    lead = P.shape[:-2]
    rows = int(np.prod(lead)) if lead else 1

    def acc(v: F64) -> F64:
        v2 = v.reshape(rows, -1)
        idx = obs.track[None, :] + n * np.arange(rows)[:, None]
        out: F64 = np.bincount(idx.ravel(), v2.ravel(), rows * n).astype(np.float64)
        return out.reshape(*lead, n)

    a, b, d = acc(w * nx * nx), acc(w * nx * ny), acc(w * ny * ny)
    e, f = acc(w * nx * rhs), acc(w * ny * rhs)
    det = a * d - b * b
    good = det > 1e-9 * np.maximum(a * d, 1e-30)
    det = np.where(good, det, 1.0)
    fx, fy = (d * e - b * f) / det, (a * f - b * e) / det
    dx, dy = fx[..., obs.track] - cx, fy[..., obs.track] - cy
    r = np.arctan2(dy, dx) - phi
    r = np.arctan2(np.sin(r), np.cos(r))
    front = (dx * np.cos(phi) + dy * np.sin(phi)) > 0
    return r, good[..., obs.track] & front


def observation_ranges(poses: F64, offsets: F64, obs: TrackObservations) -> tuple[F64, NDArray[np.bool_]]:
    """Range [m] from each observation's camera to its track re-triangulated from `poses` (N, 3),
    and a valid mask (K,)."""
    P = poses[obs.frame]
    off = offsets[obs.frame]
    c, s = np.cos(P[:, 2]), np.sin(P[:, 2])
    cx = P[:, 0] + c * off[:, 0] - s * off[:, 1]
    cy = P[:, 1] + s * off[:, 0] + c * off[:, 1]
    phi = P[:, 2] + off[:, 2] + obs.bearing
    nx, ny = -np.sin(phi), np.cos(phi)
    w = 1.0 / obs.sigma**2
    rhs = nx * cx + ny * cy
    n = obs.n_tracks
    a = np.bincount(obs.track, w * nx * nx, n)
    b = np.bincount(obs.track, w * nx * ny, n)
    d = np.bincount(obs.track, w * ny * ny, n)
    e = np.bincount(obs.track, w * nx * rhs, n)
    f = np.bincount(obs.track, w * ny * rhs, n)
    det = a * d - b * b
    good = det > 1e-9 * np.maximum(a * d, 1e-30)
    det = np.where(good, det, 1.0)
    fx, fy = (d * e - b * f) / det, (a * f - b * e) / det
    return np.hypot(fx[obs.track] - cx, fy[obs.track] - cy), good[obs.track]


def drift_cost(
    drift: F64 | float,
    step: F64,
    turn: F64,
    start: F64,
    offsets: F64,
    obs: TrackObservations,
    huber: float,
    prior_std: float,
    slip: F64 | None = None,
) -> F64:
    """Robust bearing misfit over all tracks for drift rates (K,) [rad/m], plus their prior."""
    dr = np.atleast_1d(np.asarray(drift, np.float64))
    r, ok = _bearing_residuals(corrected_poses(step, turn, start, dr, slip), offsets, obs)
    z2 = (r / obs.sigma) ** 2
    k2 = huber * huber
    rho = np.where(z2 <= k2, z2, 2 * huber * np.sqrt(z2) - k2)
    rho = np.where(ok, rho, k2)
    return np.asarray(rho.sum(axis=-1) + (dr / prior_std) ** 2)


def estimate_drift(
    step: F64,
    turn: F64,
    start: F64,
    offsets: F64,
    obs: TrackObservations,
    prior_std: float,
    centre: float = 0.0,
    huber: float = 2.0,
    slip: F64 | None = None,
) -> tuple[float, float]:
    """Drift rate [rad/m] minimising `drift_cost` near `centre`, and its std from the curvature.

    A scan of +/- 4 prior std (the cost can have shallow local minima), a finer scan around the
    best, and a parabola through the best three.
    """

    def f(x: F64) -> F64:
        return drift_cost(x, step, turn, start, offsets, obs, huber, prior_std, slip)

    xs = centre + np.linspace(-4, 4, 33) * prior_std
    i = int(np.argmin(f(xs)))
    h = xs[1] - xs[0]
    xs = xs[i] + np.linspace(-1, 1, 21) * h
    fs = f(xs)
    i = int(np.clip(np.argmin(fs), 1, len(xs) - 2))
    h = xs[1] - xs[0]
    f0, f1, f2 = fs[i - 1], fs[i], fs[i + 1]
    curv = (f0 - 2 * f1 + f2) / (h * h)
    x = float(xs[i])
    if curv > 0:
        x -= float(0.5 * h * (f2 - f0) / (f0 - 2 * f1 + f2))
    std = math.sqrt(2.0 / curv) if curv > 0 else math.inf
    return x, std
