"""Edge evidence grid and feature map (Gartshore et al.) as a `MappingMethod`.

Per frame: vertical edges on the central scan lines -> pose (odometry, refined against the known
features when positioning is on) -> back-projection rays -> intersections with the rays of a
bounded history of frames vote into the evidence grid -> peaks in the voted area -> Gaussian
measurements matched (Bhattacharyya) and fused into features -> confidence from votes over views.
Per think: the topological map (nodes, barriers, openings) and the outputs.

Additions to the paper (each documented where it is done; all switchable by parameters): a
texture-ambiguity flag on edges (edges.py), a multi-view support check on votes (evidence.py),
votes/views counted from the frames' edges rather than from peaks (`_count_views`), surface
points on straight runs of features left out of the report (topology.surface_points), and
odometry heading-drift and distance-scale calibration with a replay of the stored frames
(positioning.py; the paper's results used globally corrected odometry).

Outputs (odometry frame): `MapUpdate.grid` is the evidence normalised into 0.5..1 (see
`EvidenceGrid.to_occupancy`; 0.5 = no evidence, there is no free-space evidence);
`MapUpdate.features` are the confirmed features (votes >= 3, confidence >= 0.3, not surface
points), `Feature.seen` = frames with an edge of its colour at its bearing ("votes"),
`Feature.confidence` = votes / frames that had it in view. The poses, and so the map, are
odometry corrected for the estimated drift and scale and refined against the features.
"""

from __future__ import annotations

import itertools
import math
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mapping.camera import CameraMount, CameraPose, Intrinsics, camera_pose, pixel_rays, project
from mapping.edges import DetectorParams, Edges, detect_vertical_edges, edge_bottoms
from mapping.evidence import (
    EvidenceGrid,
    RayFrame,
    VoteParams,
    bearing_sigma,
    intersect,
    stamp,
    views,
)
from mapping.features import FeatureMap, FeatureParams, Track, find_peaks, measure_peaks, peak_colours
from mapping.positioning import (
    CameraOffset,
    PoseEstimate,
    PositioningParams,
    TrackObservations,
    associate,
    corrected_poses,
    estimate_drift,
    observation_ranges,
    odometry_prior,
    refine_pose,
)
from mapping.topology import TopologicalMap, Viewpoint, build_topology, suggest_viewpoints, surface_points
from mapping.types import HeadPose, Look, MapUpdate, Pose2D, View

F64 = NDArray[np.float64]

STAGES = ("edges", "pose", "votes", "peaks", "features", "drift", "topology", "grid")


@dataclass(frozen=True, slots=True)
class EdgeParams:
    """All settings of the edge method; defaults follow the paper where it gives them."""

    detector: DetectorParams = field(default_factory=DetectorParams)
    votes: VoteParams = field(default_factory=VoteParams)
    features: FeatureParams = field(default_factory=FeatureParams)
    positioning: PositioningParams = field(default_factory=PositioningParams)
    grid_scale: float = 10.0  # evidence at which the output grid reads 0.82
    grid_every: int = 1  # output the grid every n-th think (0 = never; it is the costly copy)
    topology_every: int = 1
    occlusion: bool = False  # topological barriers hide features from the "area seen" counts
    # Map analysis: features inside a straight run of features are texture on a face, not object
    # boundaries; they stay in the map (they support its barriers) but are not reported.
    report_surface: bool = False
    surface_tol: float = 0.02  # [m]
    surface_gap: float = 0.3  # [m]
    sight_lines: int = 6  # camera positions kept per feature for the visibility constraint


def _compose(a: F64, b: F64) -> F64:
    """SE(2) a (+) b for poses (x, y, heading)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], _wrap(a[2] + b[2])])


def _inverse(a: F64) -> F64:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2]])


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def camera_offset(mount: CameraMount, pan: float, tilt: float) -> CameraOffset:
    """Optical centre (x, y) in the robot frame and the yaw of the optical axis [rad]."""
    cp = camera_pose(0.0, 0.0, 0.0, mount, pan, tilt)
    ax = cp.rotation[:, 2]
    return CameraOffset(float(cp.position[0]), float(cp.position[1]), math.atan2(ax[1], ax[0]))


def floor_ranges(
    image: NDArray[np.uint8], edges: Edges, mount: CameraMount, pan: float, tilt: float, intr: Intrinsics
) -> F64:
    """Horizontal range [m] from the camera centre to where each edge meets the floor (NaN if
    its lower end is not in the image): the pixel ray through the edge's lower end, met with the
    floor plane z = 0. Assumes a level camera, where vertical lines stay image columns.
    """
    v = edge_bottoms(image, edges.u, edges.v)
    out = np.full(len(edges), np.nan)
    ok = np.isfinite(v)
    if not ok.any():
        return out
    cp = camera_pose(0.0, 0.0, 0.0, mount, pan, tilt)
    d = pixel_rays(np.column_stack([edges.u[ok], v[ok]]), cp, intr)
    down = d[:, 2] < -1e-6
    t = np.where(down, -cp.position[2] / np.where(down, d[:, 2], -1.0), np.nan)
    out[np.flatnonzero(ok)] = t * np.hypot(d[:, 0], d[:, 1])
    return out


def edge_bearings(edges: Edges, mount: CameraMount, pan: float, tilt: float, intr: Intrinsics) -> F64:
    """Camera-relative bearings [rad, positive left] of the vertical world lines through the edges.

    The plane through the camera centre and a vertical line contains the pixel ray and the
    vertical, so its trace on the floor is the ray's horizontal part: exact for any tilt.
    For a level camera this is the linear camera's -atan((u - u0) / k) (paper, eq. 8).
    """
    if len(edges) == 0:
        return np.zeros(0)
    cp = camera_pose(0.0, 0.0, 0.0, mount, pan, tilt)
    uv = np.column_stack([edges.u, np.full(len(edges), edges.v)])
    d = pixel_rays(uv, cp, intr)
    ax = cp.rotation[:, 2]
    return np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - math.atan2(ax[1], ax[0]))))


@dataclass(frozen=True, slots=True)
class FrameData:
    """What one frame contributes, independent of the pose it is placed at (kept for replays)."""

    index: int
    odometry: F64  # (3,) odometry pose
    step: float  # signed distance driven since the previous frame (odometry) [m]
    turn: float  # heading change since the previous frame (odometry) [rad]
    slip: float  # direction of the step from the arc's mid heading [rad]: 0 on an arc (see corrected_poses)
    odometer: float  # distance driven since the first frame [m]
    bearings: F64  # (N,) camera-relative [rad]
    sigma_bearing: F64  # (N,)
    gradients: F64  # (N, 3)
    offset: CameraOffset
    hfov: float
    floor_range: F64  # (N,) horizontal range [m] to where each edge meets the floor, NaN unknown
    periodic: NDArray[np.bool_] | None = None  # (N,) edges inside a periodic pattern
    sides: F64 | None = None  # (N, 2, 3) colours left and right of each edge


@dataclass
class FrameRecord:
    """Where a frame was placed and what it produced (metrics and evaluation)."""

    index: int
    odometry: F64
    pose: F64
    pose_cov: F64
    edges: int
    intersections: int
    peaks: int
    matches: int


class EdgeMethod:
    """The edge evidence grid method (one frame per LOOK, wherever the head is)."""

    name = "edges"

    def __init__(
        self,
        params: EdgeParams | None = None,
        intrinsics: Intrinsics | None = None,
        mount: CameraMount | None = None,
    ) -> None:
        """`intrinsics` (e.g. calibrated, `LinearCamera.apply`) override the views' when given.

        `mount` is only a fallback: each view carries the mount and head angles it was taken with.
        """
        self.params = params or EdgeParams()
        self.intrinsics = intrinsics
        self.mount = mount
        self.data: list[FrameData] = []
        self.drift = 0.0  # odometry heading drift [rad/m] the poses are corrected for
        self.drift_std = math.inf
        self.scale = 1.0  # odometry distance scale the poses are corrected by
        self.scale_ratios = 0  # floor-range / map-range ratios behind the last scale estimate
        self._replayed_at = -(10**9)
        self.replays = 0
        self.replayed_frames = 0  # frames processed again by replays (cost accounting)
        self._thinks = 0
        self._reset()

    def _reset(self) -> None:
        p = self.params
        self.grid = EvidenceGrid(p.votes.resolution)
        self.features = FeatureMap(p.features)
        self.history: list[RayFrame] = []
        self.frames: list[FrameRecord] = []
        self.topology: TopologicalMap | None = None
        self._corr = np.zeros(3)  # map pose = corr (+) drift-corrected odometry pose
        self._cpose = np.zeros(3)  # drift-corrected odometry pose of the last frame
        self._hfov = math.radians(60)

    def look_request(self) -> list[HeadPose]:
        return []

    @property
    def pose(self) -> F64:
        """The latest (refined) robot pose in the odometry frame."""
        return self.frames[-1].pose.copy() if self.frames else np.zeros(3)

    def think(self, look: Look) -> MapUpdate:
        p = self.params
        timings = dict.fromkeys(STAGES, 0.0)
        for view in look.views:
            fd = self._capture(view, timings)
            self.data.append(fd)
            self._process(fd, timings)
            t0 = time.perf_counter()
            self._calibrate_drift()
            timings["drift"] += time.perf_counter() - t0
        self._thinks += 1
        t0 = time.perf_counter()
        if p.topology_every and self._thinks % p.topology_every == 0:
            self.topology = self._build_topology()
        t1 = time.perf_counter()
        grid = self.grid.to_occupancy(p.grid_scale) if p.grid_every and self._thinks % p.grid_every == 0 else None
        t2 = time.perf_counter()
        timings["topology"] += t1 - t0
        timings["grid"] += t2 - t1
        last = self.frames[-1] if self.frames else None
        metrics: dict[str, Any] = {
            "frames": len(self.frames),
            "tracks": len(self.features),
            "drift_deg_per_m": math.degrees(self.drift),
            "odometry_scale": self.scale,
            "replays": self.replays,
        }
        if last is not None:
            metrics.update(
                edges=last.edges,
                intersections=last.intersections,
                peaks=last.peaks,
                positioning_matches=last.matches,
                pose=[float(v) for v in last.pose],
                pose_std=[float(math.sqrt(max(0.0, last.pose_cov[i, i]))) for i in range(3)],
                pose_correction=[float(v) for v in last.pose - last.odometry],
            )
        if self.topology is not None:
            metrics.update(barriers=len(self.topology.barriers), openings=len(self.topology.openings))
        feats = [t.to_feature() for t in self.reported_tracks()]
        metrics["features"] = len(feats)
        metrics["surface_features"] = len(self.confirmed_tracks()) - len(feats)
        return MapUpdate(grid=grid, grid_is_occupancy=False, features=feats, metrics=metrics, timings=timings)

    def viewpoints(self, n: int = 5) -> list[Viewpoint]:
        """Viewpoint suggestions from the current topological map (odometry frame)."""
        if self.topology is None:
            self.topology = self._build_topology()
        return suggest_viewpoints(self.topology, self.pose[:2], n=n)

    def reported_tracks(self) -> list[Track]:
        """Confirmed tracks, without the surface (texture) points unless `report_surface`."""
        conf = self._reportable(self.confirmed_tracks())
        p = self.params
        if p.report_surface or len(conf) < 3:
            return conf
        fp = p.features
        # runs are judged among every track with enough votes, confirmed or not
        cand = [t for t in self.features.tracks if t.votes >= fp.report_min_votes]
        surf = surface_points(np.array([t.mean for t in cand]), p.surface_tol, p.surface_gap)
        flat = {t.id for t, sf in zip(cand, surf, strict=True) if sf}
        return [t for t in conf if t.id not in flat]

    def _reportable(self, tracks: list[Track]) -> list[Track]:
        """Without the features voted mostly by pattern edges or fused from too few peaks."""
        fp = self.params.features
        return [
            t for t in tracks if t.pattern_votes <= fp.report_max_pattern * t.votes and t.fused >= fp.report_min_fused
        ]

    def confirmed_tracks(self) -> list[Track]:
        fp = self.params.features
        return [
            t
            for t in self.features.tracks
            if t.votes >= fp.report_min_votes and t.confidence >= fp.report_min_confidence
        ]

    # -- one frame -------------------------------------------------------------------------------

    def _capture(self, view: View, timings: dict[str, float]) -> FrameData:
        """Edges and bearings of a view (the only stage that looks at the image)."""
        p = self.params
        intr = view.intrinsics
        if self.intrinsics is not None:
            intr = self.intrinsics
            if (intr.width, intr.height) != (view.image.shape[1], view.image.shape[0]):
                intr = intr.scaled(view.image.shape[1], view.image.shape[0])
        t0 = time.perf_counter()
        edges = detect_vertical_edges(view.image, p.detector, intr.cy).unambiguous()
        bearings = edge_bearings(edges, view.mount, view.pan, view.tilt, intr)
        s_b = bearing_sigma(edges.u, intr.cx, intr.fx, p.votes.sigma_px)
        floor = np.full(len(edges), np.nan)
        level = abs(view.mount.tilt0 + view.tilt) < math.radians(1.0)
        if p.positioning.enabled and p.positioning.scale_calibration and level:
            floor = floor_ranges(view.image, edges, view.mount, view.pan, view.tilt, intr)
        timings["edges"] += time.perf_counter() - t0
        odo = np.array([view.pose.x, view.pose.y, view.pose.heading])
        step = turn = slip = 0.0
        odometer = 0.0
        if self.data:
            prev = self.data[-1]
            inc = _compose(_inverse(prev.odometry), odo)
            sign = 1.0 if inc[0] >= 0 else -1.0
            step = sign * math.hypot(inc[0], inc[1])
            turn = float(inc[2])
            if abs(step) > 1e-9:
                # a unicycle between two frames need not have driven one arc (turn, drive, turn back)
                slip = _wrap(math.atan2(sign * inc[1], sign * inc[0]) - turn / 2)
            odometer = prev.odometer + abs(step)
        off = camera_offset(view.mount, view.pan, view.tilt)
        return FrameData(
            len(self.data), odo, step, turn, slip, odometer, bearings, s_b, edges.gradient, off, intr.hfov, floor,
            edges.in_pattern(), edges.sides,
        )  # fmt: skip

    def _process(self, fd: FrameData, timings: dict[str, float]) -> None:
        """Place a frame (pose), vote, find peaks, update the features."""
        p = self.params
        idx = len(self.frames)
        self._hfov = fd.hfov
        off = fd.offset
        t1 = time.perf_counter()
        est = self._position(fd)
        pose = est.pose
        self._corr = _compose(pose, _inverse(self._cpose))
        t2 = time.perf_counter()

        c, s = math.cos(pose[2]), math.sin(pose[2])
        origin = np.array([pose[0] + c * off.x - s * off.y, pose[1] + s * off.x + c * off.y])
        yaw = pose[2] + off.yaw
        ang = yaw + fd.bearings
        dirs = np.column_stack([np.cos(ang), np.sin(ang)])
        ray = RayFrame(
            idx, origin, dirs, fd.sigma_bearing, fd.gradients, fd.odometer, yaw, fd.hfov, fd.periodic, fd.sides
        )
        inter = intersect(ray, self.history, p.votes)
        patch = stamp(inter, self.grid.resolution, self.grid.origin, p.votes)
        if patch is not None:
            patch = self.grid.add(patch, self.grid.origin)
        t3 = time.perf_counter()

        peaks = find_peaks(self.grid, patch, p.features) if patch is not None else []
        meas = []
        if peaks and patch is not None:
            cols = peak_colours(self.grid, peaks, origin, dirs, fd.gradients, self.grid.resolution)
            meas = measure_peaks(self.grid, patch, peaks, cols, p.features)
        t4 = time.perf_counter()

        before = {t.id for t in self.features.tracks}
        self.features.update(meas, idx, origin)
        for t in self.features.tracks:
            if len(t.views) > p.sight_lines:
                del t.views[1 : len(t.views) - p.sight_lines + 1]
        self._count_views(ray, before)
        t5 = time.perf_counter()

        self.history.append(ray)
        if len(self.history) > p.votes.history:
            del self.history[0]
        self.frames.append(
            FrameRecord(idx, fd.odometry, pose, est.cov, len(fd.bearings), len(inter), len(peaks), est.matches)
        )
        timings["pose"] += t2 - t1
        timings["votes"] += t3 - t2
        timings["peaks"] += t4 - t3
        timings["features"] += t5 - t4

    def _position(self, fd: FrameData) -> PoseEstimate:
        """Drift-corrected odometry prediction, refined against confident features if enabled."""
        pp = self.params.positioning
        if not self.frames:
            self._cpose = fd.odometry.copy()
            return PoseEstimate(fd.odometry.copy(), np.diag([1e-6, 1e-6, 1e-8]), 0, 0.0, False)
        # the odometry step with the heading drift and distance scale taken out (inverse model)
        step = fd.step * self.scale
        turn = fd.turn - self.drift * abs(step)
        h = self._cpose[2] + turn / 2 + fd.slip
        self._cpose = np.array(
            [self._cpose[0] + step * math.cos(h), self._cpose[1] + step * math.sin(h), _wrap(self._cpose[2] + turn)]
        )
        pred = _compose(self._corr, self._cpose)
        prior = odometry_prior(fd.step, fd.turn, pred[2] + fd.slip, pp)  # along the step
        if not pp.enabled:
            return PoseEstimate(pred, prior, 0, 0.0, False)
        lm = [t for t in self.features.tracks if t.votes >= pp.min_votes and t.confidence >= pp.min_confidence]
        if len(lm) < pp.min_matches:
            return PoseEstimate(pred, prior, 0, 0.0, False)
        fm = np.array([t.mean for t in lm])
        fc = np.array([t.cov for t in lm])
        fcol = np.array([t.colour for t in lm])
        return refine_pose(
            pred, prior, fd.offset, fd.hfov, fd.bearings, fd.sigma_bearing, fd.gradients, fm, fc, fcol, pp
        )

    def set_odometry_correction(self, drift: float, scale: float) -> None:
        """Correct the odometry for a heading drift [rad/m] and a distance scale; rebuild the map."""
        self.drift, self.scale = drift, scale
        self._replayed_at = len(self.data)
        self._replay()

    def _replay(self) -> None:
        self._reset()
        scratch = dict.fromkeys(STAGES, 0.0)
        for fd in self.data:
            self._process(fd, scratch)
        self.replays += 1
        self.replayed_frames += len(self.data)
        self.topology = self._build_topology()

    def _calibrate_drift(self) -> None:
        """Re-estimate the odometry heading drift (feature tracks) and distance scale (floor
        contacts); replay the frames if either moved."""
        pp = self.params.positioning
        n = len(self.data)
        if not pp.enabled or not (pp.drift_calibration or pp.scale_calibration) or n < 3 or n > pp.drift_max_frames:
            return
        # on a geometric schedule of frame counts (every frame early on, then ever more rarely),
        # so the replays a new estimate triggers stay few however long the drive
        if n > 8 and n % max(1, n // 8) != 0:
            return
        if n - self._replayed_at < pp.replay_cooldown:
            return
        tracks = [t for t in self.features.tracks if t.votes >= pp.min_votes and t.confidence >= pp.min_confidence]
        if len(tracks) < pp.drift_min_tracks:
            return
        fm = np.array([t.mean for t in tracks])
        fc = np.array([t.cov for t in tracks])
        fcol = np.array([t.colour for t in tracks])
        fr, tr, be, sg, fl = [], [], [], [], []
        for rec, fd in zip(self.frames, self.data, strict=True):
            fi, ei = associate(
                rec.pose, fd.offset, fd.hfov, fd.bearings, fd.sigma_bearing, fd.gradients, fm, fc, fcol, pp
            )
            fr.append(np.full(len(fi), fd.index, np.intp))
            tr.append(fi)
            be.append(fd.bearings[ei])
            sg.append(np.sqrt(fd.sigma_bearing[ei] ** 2 + pp.sigma_bearing_floor**2))
            fl.append(fd.floor_range[ei])
        track = np.concatenate(tr)
        counts = np.bincount(track, minlength=len(tracks))
        keep_t = counts >= pp.drift_min_observations
        if keep_t.sum() < pp.drift_min_tracks:
            return
        remap = np.cumsum(keep_t) - 1
        sel = keep_t[track]
        obs = TrackObservations(
            np.concatenate(fr)[sel],
            remap[track[sel]],
            np.concatenate(be)[sel],
            np.concatenate(sg)[sel],
            int(keep_t.sum()),
        )
        floor = np.concatenate(fl)[sel]
        step = np.array([fd.step for fd in self.data]) * self.scale
        turn = np.array([fd.turn for fd in self.data])
        slip = np.array([fd.slip for fd in self.data])
        offs = np.array([[fd.offset.x, fd.offset.y, fd.offset.yaw] for fd in self.data])
        start = self.data[0].odometry
        drift, scale = self.drift, self.scale
        if pp.drift_calibration:
            # bearings do not depend on the scale (a monocular map is known up to scale)
            est, std = estimate_drift(step, turn, start, offs, obs, max(pp.odo_heading_per_m, 1e-4), centre=self.drift,
                                      slip=slip)  # fmt: skip
            self.drift_std = std
            if abs(est - self.drift) > max(pp.drift_step, std):
                drift = est
        if pp.scale_calibration and (not pp.drift_calibration or self.drift_std <= pp.scale_after_drift_std):
            # ranges to the tracks re-triangulated with the drift just estimated (the map is still
            # distorted by the old one), against the ranges from the floor
            rng, ok = observation_ranges(corrected_poses(step, turn, start, drift, slip), offs, obs)
            ok &= np.isfinite(floor) & (rng > 0.2)
            r = floor[ok] / rng[ok]
            r = r[(r > 1 - pp.scale_max_error) & (r < 1 + pp.scale_max_error)]
            if len(r) >= pp.scale_min_ratios:
                med = float(np.median(r))
                est_s = self.scale * med
                std_s = self.scale * 1.25 * 1.4826 * float(np.median(np.abs(r - med))) / math.sqrt(len(r))
                self.scale_ratios = len(r)
                if abs(est_s - self.scale) > max(pp.scale_step, std_s):
                    scale = est_s
        if drift != self.drift or scale != self.scale:
            self.set_odometry_correction(drift, scale)

    def _count_views(self, ray: RayFrame, before: set[int]) -> None:
        """Votes and views of every track from this frame; new tracks count the history too."""
        tracks = self.features.tracks
        if not tracks:
            return
        vp, fp = self.params.votes, self.params.features
        means = self.features.means()
        cols = np.array([t.colour for t in tracks])
        frames = [ray]
        new = np.array([t.id not in before for t in tracks])
        if new.any():
            frames = [*self.history, ray]
        masks = []
        for f in frames:
            d = np.hypot(*(means - f.origin).T)
            ok = (d >= fp.view_min_range) & (d <= fp.view_max_range)
            if f is not ray:
                ok &= new
            if self.params.occlusion:
                occ = self._occluded(f.origin)
                if occ is not None:
                    ok &= ~occ
            masks.append(ok)
        hits, n_in = views(means, cols, frames, vp, masks, other_colour=0.0)
        pat, _ = views(means, cols, [f.pattern_rays() for f in frames], vp, masks, other_colour=0.0)
        self.features.count(hits, n_in, pat)

    def _occluded(self, cam: F64) -> NDArray[np.bool_] | None:
        topo = self.topology
        if topo is None or len(self.features) == 0 or len(topo.barriers) == 0:
            return None
        pos = {nid: i for i, nid in enumerate(topo.node_ids)}
        means = self.features.means()
        out = np.zeros(len(means), dtype=bool)
        bar = topo.barriers
        a, b = topo.nodes[bar[:, 0]], topo.nodes[bar[:, 1]]
        from mapping.topology import crosses

        x = crosses(np.repeat(cam[None], len(means), axis=0), means, a, b)  # (F, B)
        for k, t in enumerate(self.features.tracks):
            i = pos.get(t.id)
            if i is not None:
                own = (bar[:, 0] == i) | (bar[:, 1] == i)
                out[k] = bool((x[k] & ~own).any())
            else:
                out[k] = bool(x[k].any())
        return out

    def _build_topology(self) -> TopologicalMap:
        tracks = self.confirmed_tracks()
        nodes = np.array([t.mean for t in tracks]).reshape(-1, 2)
        covs = np.array([t.cov for t in tracks]).reshape(-1, 2, 2)
        conf = np.array([t.confidence for t in tracks])
        sf, st = [], []
        for i, t in enumerate(tracks):
            for v in t.views:
                sf.append(v)
                st.append(i)
        return build_topology(
            nodes,
            [t.id for t in tracks],
            covs,
            conf,
            np.array(sf, np.float64).reshape(-1, 2),
            np.array(st, np.intp),
        )


# -- evaluation against ground truth ----------------------------------------------------------


def straight_route(x: float, y: float, heading: float, steps: int = 20, step: float = 0.1) -> list[Pose2D]:
    """`steps` poses `step` [m] apart along `heading` from (x, y) (world frame)."""
    c, s = math.cos(heading), math.sin(heading)
    return [Pose2D(x + i * step * c, y + i * step * s, heading) for i in range(steps)]


def odometry_along(route: Sequence[Pose2D], distance_frac: float, heading_per_m: float, seed: int) -> list[Pose2D]:
    """Odometry poses along a route of true poses, in the odometry frame (the start = origin).

    The same model as drivers/sim/body.py `Body`: a constant scale error and heading drift per
    run, plus a random walk per step (mapping may not import the simulator).
    """
    rng = random.Random(seed)
    scale = 1.0 + rng.gauss(0.0, distance_frac)
    drift = rng.gauss(0.0, heading_per_m)
    x = y = h = 0.0
    out = [Pose2D(0.0, 0.0, 0.0)]
    for a, b in itertools.pairwise(route):
        ca, sa = math.cos(a.heading), math.sin(a.heading)
        dx, dy = b.x - a.x, b.y - a.y
        fwd = ca * dx + sa * dy
        sign = 1.0 if fwd >= 0 else -1.0
        d = math.hypot(dx, dy) * sign
        dth = _wrap(b.heading - a.heading)
        # the direction driven, from the heading at a: dth / 2 on an arc, +-90 deg for a sideways step
        rel = _wrap(math.atan2(sign * dy, sign * dx) - a.heading) if d else dth / 2
        d_odo = d * scale
        if distance_frac:
            d_odo += rng.gauss(0.0, distance_frac * 0.2) * abs(d)
        dth_odo = dth + drift * abs(d)
        if heading_per_m:
            dth_odo += rng.gauss(0.0, heading_per_m * 0.2) * abs(d)
        hm = h + rel + (dth_odo - dth) / 2
        x += d_odo * math.cos(hm)
        y += d_odo * math.sin(hm)
        h = _wrap(h + dth_odo)
        out.append(Pose2D(x, y, h))
    return out


@dataclass(frozen=True, slots=True)
class EdgeSim:
    """What evaluation needs from a simulator (injected: mapping does not import drivers)."""

    render: Callable[[CameraPose, np.random.Generator], NDArray[np.uint8]]  # BGR from a true camera pose
    edges: F64  # (E, 2) true vertical edges, world xy [m]
    visible: Callable[[CameraPose], NDArray[np.intp]]  # indices into `edges` seen from a camera pose


def edge_contrast(image: NDArray[np.uint8], u: F64, row: float, lines: int = 5, band: int = 3) -> F64:
    """Colour step [grey levels, RGB norm] across columns u on the central lines of a BGR image.

    Mean colour of `band` columns either side, 1.5 px away from u (anti-aliased pixels skipped).
    Columns too near the border give 0.
    """
    w = image.shape[1]
    r0 = max(0, round(row) - lines // 2)
    strip = image[r0 : r0 + lines].astype(np.float64).mean(axis=0)  # (W, 3)
    out = np.zeros(len(u))
    for k, uk in enumerate(np.asarray(u, np.float64)):
        a, b = math.floor(uk - 1.5), math.ceil(uk + 1.5)
        if a - band + 1 < 0 or b + band > w:
            continue
        left = strip[a - band + 1 : a + 1].mean(axis=0)
        right = strip[b : b + band].mean(axis=0)
        out[k] = float(np.linalg.norm(right - left))
    return out


def _parallax(p: F64, cams: list[F64]) -> float:
    """Largest angle [rad] at point p between two of the camera positions."""
    if len(cams) < 2:
        return 0.0
    a = np.arctan2(np.array(cams)[:, 1] - p[1], np.array(cams)[:, 0] - p[0])
    d = np.abs(np.angle(np.exp(1j * (a[:, None] - a[None, :]))))
    return float(d.max())


def evaluate_edges(
    world: object,
    route: Sequence[Pose2D],
    seed: int,
    *,
    sim: EdgeSim,
    intrinsics: Intrinsics,
    mount: CameraMount,
    params: EdgeParams | None = None,
    distance_frac: float = 0.01,
    heading_per_m: float = math.radians(0.5),
    tolerance: float = 0.05,
    min_frames_seen: int = 2,
    min_parallax: float = math.radians(3.0),
    min_contrast: float = 8.0,
) -> dict[str, Any]:
    """Run the method along `route` (true world poses) and score its features against the truth.

    `world` is only named in the result; the simulator hooks do the rendering and the truth.
    Features are mapped to the world with the start pose, like `robotd eval`. Figures:
    - `edges_seen_all`/`found_frac_all`: edges visible from at least `min_frames_seen` frames;
    - `edges_seen`/`found_frac`: the edges that can be seen and placed: visible with image contrast
      (colour step across the edge's column on the central rows >= `min_contrast` grey levels;
      two faces lit alike make no edge) from at least `min_frames_seen` frames spanning
      `min_parallax` (the angle at the edge between the farthest-apart of those cameras): an
      edge on the line of travel has no parallax, and no monocular method can place it;
    - `median_error_m` over the found ones, `false_frac`: reported features farther than
      `tolerance` from every true edge.
    """
    p = params or EdgeParams()
    method = EdgeMethod(p, None, mount)
    odo = odometry_along(route, distance_frac, heading_per_m, seed)
    rng = np.random.default_rng(seed)
    start = np.array([route[0].x, route[0].y, route[0].heading])
    seen_count = np.zeros(len(sim.edges), dtype=int)
    seen_from: list[list[F64]] = [[] for _ in range(len(sim.edges))]
    think_s: list[float] = []
    stage_s: dict[str, list[float]] = {k: [] for k in STAGES}
    poses = []
    upd = MapUpdate()
    for i, (tp, op) in enumerate(zip(route, odo, strict=True)):
        cp = camera_pose(tp.x, tp.y, tp.heading, mount)
        img = sim.render(cp, rng)
        vis = np.asarray(sim.visible(cp), dtype=np.intp)
        seen_count[vis] += 1
        if len(vis):
            pts = np.column_stack([np.asarray(sim.edges)[vis], np.full(len(vis), cp.position[2])])
            uv, _ = project(pts, cp, intrinsics)
            con = edge_contrast(img, uv[:, 0], intrinsics.cy)
            for j, cj in zip(vis, con, strict=True):
                if cj >= min_contrast:
                    seen_from[int(j)].append(cp.position[:2].copy())
        view = View(image=img, t=0.1 * i, pose=op, intrinsics=intrinsics, mount=mount)
        t0 = time.perf_counter()
        upd = method.think(Look(views=(view,), pose=op))
        think_s.append(time.perf_counter() - t0)
        for k in STAGES:
            stage_s[k].append(upd.timings.get(k, 0.0))
        wp = _compose(start, method.pose)
        poses.append({"x": float(wp[0]), "y": float(wp[1]), "heading": float(wp[2])})
        poses[-1].update(x_true=tp.x, y_true=tp.y, heading_true=tp.heading)
    feats = [_compose(start, np.array([f.x, f.y, 0.0]))[:2] for f in upd.features]
    fxy = np.array(feats).reshape(-1, 2)
    truth = np.asarray(sim.edges, np.float64).reshape(-1, 2)
    seen_all = np.flatnonzero(seen_count >= min_frames_seen)
    placeable = np.array(
        [len(seen_from[j]) >= min_frames_seen and _parallax(truth[j], seen_from[j]) >= min_parallax for j in seen_all],
        dtype=bool,
    )
    seen = seen_all[placeable] if len(seen_all) else seen_all
    if len(fxy) and len(seen_all):
        d_all = np.linalg.norm(truth[seen_all][:, None, :] - fxy[None, :, :], axis=2).min(axis=1)
    else:
        d_all = np.full(len(seen_all), np.inf)
    d_seen = d_all[placeable] if len(seen_all) else d_all
    found = d_seen <= tolerance
    if len(fxy) and len(truth):
        d_feat = np.linalg.norm(fxy[:, None, :] - truth[None, :, :], axis=2).min(axis=1)
    else:
        d_feat = np.full(len(fxy), np.inf)
    false = d_feat > tolerance
    # covariance area over the frames of the two most-fused reported features (paper fig. 7)
    top = sorted(method.reported_tracks(), key=lambda t: -t.fused)[:2]
    cov_tracks = {f"{t.mean[0]:.2f},{t.mean[1]:.2f}": t.areas for t in top}
    final_pose_err = math.hypot(poses[-1]["x"] - route[-1].x, poses[-1]["y"] - route[-1].y)
    return {
        "world": getattr(world, "name", str(world)),
        "seed": seed,
        "frames": len(route),
        "positioning": p.positioning.enabled,
        "edges_seen_all": len(seen_all),
        "found_frac_all": float(np.mean(d_all <= tolerance)) if len(seen_all) else 0.0,
        "edges_seen": len(seen),
        "edges_found": int(found.sum()),
        "found_frac": float(found.mean()) if len(seen) else 0.0,
        "median_error_m": float(np.median(d_seen[found])) if found.any() else math.inf,
        "features": len(fxy),
        "false_features": int(false.sum()),
        "false_frac": float(false.mean()) if len(fxy) else 0.0,
        "cov_area_m2": cov_tracks,  # per feature (odometry xy): [(frame, area)] as it was fused
        "final_pose_error_m": final_pose_err,
        "final_odometry_error_m": math.hypot(
            _compose(start, np.array([odo[-1].x, odo[-1].y, odo[-1].heading]))[0] - route[-1].x,
            _compose(start, np.array([odo[-1].x, odo[-1].y, odo[-1].heading]))[1] - route[-1].y,
        ),
        "think_ms_median": 1e3 * float(np.median(think_s)),
        "stage_ms_median": {k: 1e3 * float(np.median(v)) for k, v in stage_s.items()},
        "poses": poses,
        "features_world": [[float(a), float(b)] for a, b in fxy],
        "seen_indices": [int(j) for j in seen_all],  # into sim.edges
        "placeable_indices": [int(j) for j in seen],
    }
