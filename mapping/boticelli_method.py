"""Boticelli (armstrong-boticelli.txt) as a `MappingMethod`: PTU stereo scan -> ALN occupancy -> polygon.

LOOK: 15 pan positions; at each, a frame at tilt t0 and one at the tilt that lowers the camera
`drop` (2 cm) on its arm. THINK: depth per pair (`mapping.stereo`), features kept only near the
middle of their image (each direction is seen in at least two images, and kept from the one whose
centre is nearest), the occupancy function of the scan (`mapping.occupancy_fn`), its inverse at
occupancy 0.2 over several heights, the navigation polygon with obstacle and exploration points
(`mapping.navpoly`). Everything is in the odometry frame.

Geometry assumed where the paper gives none (say so when configuring a real robot): the PTU centre
0.75 m above the floor on the base's axis (RWI B12 with an enclosure), the camera 21 cm forward of
the tilt axis (the paper's arm, which makes a tilt move the camera vertically), a 50 degree
horizontal field of view (15 pan positions over the PTU-46's +-158.9 degrees must overlap so every
direction is seen twice), robot radius 0.2 m (B12 body, 12 in = 0.30 m across, plus margin).

Choices the paper leaves open: the first tilt is -28 degrees (the view spans -47..-9 degrees, so
obstacles are seen from about 0.4 m out between 0.3 m and the camera's height); the polygon heights
are 0.3, 0.4, 0.5 and 0.6 m above the floor, and at each the camera sees nothing nearer than a
known distance (`blind_distances`: 0.53 m at 0.3 m, 0.24 m at 0.6 m), where the fit is
extrapolation and is not taken as an obstacle (`navpoly`); obstacles lower than 0.3 m are not in
the polygon's model. Floor points only free their rays (see `occupancy_fn`). Where no ray went the
space is unknown, not free (`navpoly`, evidence reach). Head angles are on the PTU's position grid
and scans alternate direction.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from mapping.camera import CameraMount, CameraPose, Intrinsics, camera_pose, pixel_rays
from mapping.navpoly import (
    LocalPolygon,
    NavPolyParams,
    agreed_ends,
    doubted_floor,
    evidence_ends,
    floor_ends,
    horizontal,
    kept_ends,
    local_polygon,
    nav_polygon,
    points_in_star,
    ray_reach,
    swept_limit,
    to_odometry,
)
from mapping.occupancy_fn import (
    GridParams,
    OccupancyFunction,
    OccupancyParams,
    OccupancyTrainer,
    ScanFrame,
    VoxelGrid,
    grid_free_range,
    grid_from_points,
    training_samples,
)
from mapping.stereo import DepthFeatures, StereoParams, depth_from_pair, reduced_intrinsics
from mapping.types import DepthPoint, HeadPose, Look, MapUpdate, Pose2D, View

F64 = NDArray[np.float64]

BOTICELLI_MOUNT = CameraMount(x=0.0, y=0.0, z=0.75, arm=(0.21, 0.0, 0.0))
BOTICELLI_INTRINSICS = Intrinsics.from_fov(640, 480, math.radians(50.0))  # capture resolution
BOTICELLI_RADIUS = 0.2  # [m]
PTU46_PAN_LIMIT = math.radians(158.9)  # +-3090 positions x 185.1428 arc-seconds


@dataclass(frozen=True, slots=True)
class BoticelliParams:
    n_pans: int = 15
    pan_limit: float = math.radians(158.0)  # scan from -limit to +limit [rad]
    tilt: float = math.radians(-28.0)  # PTU tilt of the first frame of each pair [rad]
    drop: float = 0.02  # camera lowering between the frames of a pair [m]
    # head positions are asked for on this grid [rad] (the PTU-46's step, 185.1428 arc-seconds), so
    # the angles a view is stamped with are the ones the unit reached: at 160x120 a 2 cm baseline
    # gives about 1 px of parallax at 3 m, and a rounding of 0.03 deg in the tilt would be 8 % depth
    head_step: float = math.radians(185.1428 / 3600.0)
    # kept azimuth sector per image: +-(1 + overlap)/2 pan steps; 0 keeps each direction from the
    # image whose centre is nearest, 1 from both images that see it (the paper's "observed twice")
    band_overlap: float = 1.0
    stereo: StereoParams = field(default_factory=StereoParams)
    occupancy: OccupancyParams = field(default_factory=OccupancyParams)
    navpoly: NavPolyParams = field(default_factory=NavPolyParams)
    grid_baseline: bool = False  # also build the voxel-grid baseline (metrics only)
    grid: GridParams = field(default_factory=GridParams)


def drop_tilt(mount: CameraMount, tilt: float, drop: float) -> float:
    """PTU tilt [rad] at which the camera is `drop` [m] lower than at `tilt` (bisection)."""

    def z(t: float) -> float:
        return float(camera_pose(0.0, 0.0, 0.0, mount, 0.0, t).position[2])

    target = z(tilt) - drop
    lo, hi = tilt - math.pi / 2, tilt
    if not z(lo) <= target <= z(hi):
        raise ValueError(f"the camera cannot drop {drop} m from tilt {tilt:.3f} rad on this mount")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if z(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


def blind_distances(
    mount: CameraMount, intrinsics: Intrinsics, tilt: float, heights: Sequence[float], stereo: StereoParams
) -> F64:
    """Nearest horizontal distance [m] from the PTU axis at which a scan sees each height.

    The lowest image row a feature may come from (the marginal rows excluded) of the first frame
    of a pair, at `tilt`; heights above the camera are seen from the axis on (0).
    """
    intr = reduced_intrinsics(intrinsics, stereo.reduce)
    cam = camera_pose(0.0, 0.0, 0.0, mount, 0.0, tilt)
    v = intr.height - 1 - (stereo.margin_px + stereo.window // 2)
    ray = pixel_rays(np.array([[intr.cx, float(v)]]), cam, intr)[0]
    x0, z0 = float(cam.position[0]), float(cam.position[2])
    out = []
    for h in heights:
        if h >= z0 or ray[2] >= 0:  # seen from the axis on; or never seen (no clamp, conservative)
            out.append(0.0)
            continue
        t = (h - z0) / ray[2]
        out.append(max(0.0, x0 + t * float(np.hypot(ray[0], ray[1]))))
    return np.array(out)


def _wrap(a: F64) -> F64:
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


@dataclass
class BoticelliScan:
    """What one THINK computed (kept on the method as `last` for evaluation and debugging)."""

    frame: ScanFrame
    pairs: list[DepthFeatures]
    cameras: F64  # (N, 3) first-frame camera centre of each kept feature
    points: F64  # (N, 3)
    evidence: F64  # (N,)
    sigma_r: F64  # (N,)
    occupancy: OccupancyFunction | None
    local: LocalPolygon
    grid: VoxelGrid | None = None
    grid_local: LocalPolygon | None = None


@dataclass(eq=False)
class _ScanWork:
    """A scan integrated pair by pair: its views so far, their depth features and the ALN training."""

    pose: Pose2D
    frame: ScanFrame
    trainer: OccupancyTrainer
    views: list[View] = field(default_factory=list)
    kept: list[DepthFeatures] = field(default_factory=list)
    cams: list[F64] = field(default_factory=list)
    pts: list[F64] = field(default_factory=list)
    ev: list[F64] = field(default_factory=list)
    sig: list[F64] = field(default_factory=list)
    stereo_s: float = 0.0
    aln_s: float = 0.0


class BoticelliMethod:
    """Single-camera PTU stereo + ALN occupancy function + navigation polygon."""

    name = "boticelli"

    def __init__(
        self,
        params: BoticelliParams | None = None,
        intrinsics: Intrinsics = BOTICELLI_INTRINSICS,
        mount: CameraMount = BOTICELLI_MOUNT,
        robot_radius: float = BOTICELLI_RADIUS,
    ) -> None:
        """`intrinsics` are the capture camera's (640x480); depth runs at 1/`params.stereo.reduce`."""
        self.params = params or BoticelliParams()
        self.intrinsics = intrinsics
        self.mount = mount
        self.robot_radius = robot_radius
        p = self.params
        if p.n_pans > 1:  # evenly spaced on the head's grid
            step = float(self._on_grid(np.array([2 * p.pan_limit / (p.n_pans - 1)]))[0])
            self.pans = self._on_grid(np.array([-p.pan_limit]))[0] + step * np.arange(p.n_pans)
        else:
            self.pans = np.zeros(1)
        self.step = float(self.pans[1] - self.pans[0]) if p.n_pans > 1 else 2 * math.pi
        self.tilt = float(self._on_grid(np.array([p.tilt]))[0])
        self.tilt2 = float(self._on_grid(np.array([drop_tilt(mount, self.tilt, p.drop)]))[0])
        self.blind = blind_distances(mount, intrinsics, self.tilt, p.navpoly.heights, p.stereo)
        self.floor_blind = float(blind_distances(mount, intrinsics, self.tilt, (0.0,), p.stereo)[0])
        self.last: BoticelliScan | None = None
        self._work: _ScanWork | None = None  # the scan `prepare` is integrating
        self._reverse = False  # direction of the next scan
        # remembered scans: where each was taken (PTU axis) and its evidence ends, odometry frame
        self._ends: deque[tuple[F64, F64]] = deque(maxlen=max(1, self.params.navpoly.remember))
        # ... and where each scan stood (odometry) and how far its evidence reached per direction
        self._looks: deque[tuple[Pose2D, F64]] = deque(maxlen=max(1, self.params.navpoly.doubt_scans))

    def _on_grid(self, a: F64) -> F64:
        step = self.params.head_step
        return np.round(a / step) * step if step > 0 else np.asarray(a, dtype=np.float64)

    @property
    def seen_twice(self) -> bool:
        """Whether the pan step lets every direction between the end pans appear in two images."""
        return self.step <= self.intrinsics.hfov / 2 + 1e-9

    def look_request(self) -> list[HeadPose]:
        """The pairs of the next scan. Scans alternate direction (the PTU starts where the last one
        ended instead of slewing 317 degrees back); THINK pairs views by pan, not by order."""
        out: list[HeadPose] = []
        for pan in self.pans[::-1] if self._reverse else self.pans:
            out += [HeadPose(float(pan), self.tilt), HeadPose(float(pan), self.tilt2)]
        return out

    # ---- think -------------------------------------------------------------------------------
    def _sector(self, i: int) -> tuple[float, float]:
        """PTU-azimuth sector [rad, relative to the pan] kept from image i; the end images cover the back."""
        half = 0.5 * self.step * (1 + self.params.band_overlap)
        lo = -math.pi if i == 0 else -half
        hi = math.pi if i == len(self.pans) - 1 else half
        return lo, hi

    def _pairs(self, views: Sequence[View]) -> list[tuple[View, View]]:
        pairs = []
        for a, b in zip(views[0::2], views[1::2], strict=False):
            if abs(a.pan - b.pan) > 1e-3 or a.camera_pose().position[2] <= b.camera_pose().position[2]:
                raise ValueError("views must come in (upper, lower) pairs at one pan, as look_request() asks")
            pairs.append((a, b))
        return pairs

    def _work_for(self, look: Look) -> _ScanWork:
        """The scan being integrated for this LOOK: the one `prepare` began on its first views, or a new one."""
        w = self._work
        if (
            w is not None
            and w.pose == look.pose
            and len(w.views) <= len(look.views)
            and all(a is b for a, b in zip(w.views, look.views, strict=False))
        ):
            return w
        c, s = math.cos(look.pose.heading), math.sin(look.pose.heading)
        centre = np.array(
            [
                look.pose.x + c * self.mount.x - s * self.mount.y,
                look.pose.y + s * self.mount.x + c * self.mount.y,
                self.mount.z,
            ]
        )
        frame = ScanFrame(centre, look.pose.heading)
        self._work = _ScanWork(look.pose, frame, OccupancyTrainer(frame, self.params.occupancy, pairs=len(self.pans)))
        return self._work

    def _integrate(self, work: _ScanWork, views: Sequence[View]) -> None:
        """Depth and ALN training of every complete pair in `views` not yet integrated."""
        p = self.params
        for a, b in self._pairs(views)[len(work.views) // 2 :]:
            t0 = time.perf_counter()
            i = int(np.argmin(np.abs(_wrap(self.pans - a.pan))))
            lo, hi = self._sector(i)
            intr = reduced_intrinsics(a.intrinsics, p.stereo.reduce)
            # columns whose camera azimuth could hold a kept feature (the arm makes the camera azimuth
            # of a near point larger than its PTU azimuth, hence the slack)
            slack = 1.6
            ulo = intr.cx + intr.fx * math.tan(max(lo * slack, -1.5))
            uhi = intr.cx + intr.fx * math.tan(min(hi * slack, 1.5))
            df = depth_from_pair(a, b, p.stereo, (ulo, uhi))
            az = _wrap(work.frame.to_phr(df.points)[:, 0] - a.pan)
            keep = (az >= lo) & (az <= hi)
            work.kept.append(df)
            work.cams.append(np.broadcast_to(df.camera, (int(keep.sum()), 3)))
            work.pts.append(df.points[keep])
            work.ev.append(df.evidence[keep])
            work.sig.append(df.sigma_r[keep])
            t1 = time.perf_counter()
            X, y = np.zeros((0, 3)), np.zeros(0)  # an empty pair still counts toward the scan's pairs
            if keep.any():
                X, y = training_samples(work.frame, work.cams[-1], work.pts[-1], work.ev[-1], work.sig[-1],
                                        p.occupancy.sensor)  # fmt: skip
            work.trainer.add(X, y, int(keep.sum()))
            work.views.extend((a, b))
            work.stereo_s += t1 - t0
            work.aln_s += time.perf_counter() - t1

    def prepare(self, look: Look) -> None:
        """Integrate the pairs captured so far while the scan goes on (the daemon calls this in a
        worker thread between captures). `think` on the whole LOOK then finishes what is left; its
        result is the same whether or not, and however often, this ran."""
        self._integrate(self._work_for(look), look.views)

    def think(self, look: Look) -> MapUpdate:
        p = self.params
        t0 = time.perf_counter()
        work = self._work_for(look)
        prepared = len(work.views) // 2
        stereo0 = work.stereo_s
        self._integrate(work, look.views)
        self._work = None
        frame, kept = work.frame, work.kept
        cameras = np.concatenate(work.cams) if work.cams else np.zeros((0, 3))
        points = np.concatenate(work.pts) if work.pts else np.zeros((0, 3))
        evidence = np.concatenate(work.ev) if work.ev else np.zeros(0)
        sigma_r = np.concatenate(work.sig) if work.sig else np.zeros(0)
        metrics: dict[str, Any] = {
            "pairs": len(kept),
            "prepared_pairs": prepared,
            "candidates": int(sum(d.n_candidates for d in kept)),
            "tracked": int(sum(len(d.r) for d in kept)),
            "features": len(points),
            "seen_twice": self.seen_twice,
            # the whole scan's depth and training time, including what ran during the LOOK
            "stereo_total_s": round(work.stereo_s, 4),
            "aln_total_s": round(work.aln_s, 4),
        }
        angles = np.linspace(-math.pi, math.pi, p.navpoly.n_angles, endpoint=False)
        occ = work.trainer.finish()
        if occ is not None:
            metrics |= {
                "samples": occ.n_samples,
                "aln_leaves": occ.aln.n_leaves,
                "aln_epochs": occ.report.epochs,
                "aln_rmse": occ.report.rmse,
                "aln_bytes": occ.aln.nbytes,
            }
        t2 = time.perf_counter()
        # nothing seen: nowhere is known to be free
        free_h = self.free_ranges(occ, angles) if occ is not None else np.zeros((1, len(angles)))
        ptu_xy = (self.mount.x, self.mount.y)
        reach = self.reach(frame, points, angles)
        blind = self.blind
        surface = self.surface(look.pose, points)
        remembered = walls = None
        if reach is not None and p.navpoly.remember > 0:
            ends = evidence_ends(angles, reach, ptu_xy, self.robot_radius, p.navpoly)
            remembered, walls = self.remembered(look.pose, angles, reach, ends)
            self._ends.append((to_odometry(look.pose, np.array([ptu_xy]))[0], to_odometry(look.pose, ends)))
        doubted = None
        if reach is not None and p.navpoly.doubt_scans > 0:
            self._looks.append((look.pose, reach))
            doubted = self.doubted(look.pose, angles)
        local = local_polygon(
            angles, free_h, ptu_xy, self.robot_radius, p.navpoly, reach, blind, surface, remembered, doubted
        )
        unseen = float(np.max(blind)) if blind is not None else 0.0
        navpoly = nav_polygon(look.pose, local, p.navpoly, unseen, walls)
        t3 = time.perf_counter()
        # this THINK's share (the pairs `prepare` integrated during the LOOK are in the metrics)
        stereo_now = work.stereo_s - stereo0
        timings = {"stereo": stereo_now, "aln": t2 - t0 - stereo_now, "navpoly": t3 - t2}
        scan = BoticelliScan(frame, kept, cameras, points, evidence, sigma_r, occ, local)
        if p.grid_baseline and len(points):
            tg = time.perf_counter()
            grid = grid_from_points(frame, cameras, points, evidence, sigma_r, p.grid, p.occupancy.sensor)
            scan.grid = grid
            gfree = np.stack(
                [
                    grid_free_range(grid, frame, angles, h - self.mount.z, p.grid, p.navpoly.r_max)
                    for h in p.navpoly.heights
                ]
            )
            scan.grid_local = local_polygon(
                angles, gfree, ptu_xy, self.robot_radius, p.navpoly, reach, blind, surface, remembered, doubted
            )
            timings["grid"] = time.perf_counter() - tg
            metrics["grid_bytes"] = grid.nbytes
        self.last = scan
        self._reverse = not self._reverse
        depth_points = [
            DepthPoint(float(q[0]), float(q[1]), float(q[2]), float(e)) for q, e in zip(points, evidence, strict=True)
        ]
        ends = np.zeros((0, 2)) if reach is None else to_odometry(look.pose, floor_ends(angles, reach, ptu_xy))
        return MapUpdate(depth_points=depth_points, navpoly=navpoly, floor_ends=ends, metrics=metrics, timings=timings)

    def reach(self, frame: ScanFrame, points: F64, angles: F64) -> F64 | None:
        """How far the scan's rays went near each direction (horizontal, from the PTU axis) [m]
        (`ray_reach`), or None when `navpoly.reach_window` is 0 (off: no information = free)."""
        if self.params.navpoly.reach_window <= 0:
            return None
        if not len(points):
            return np.zeros(len(angles))
        phr = frame.to_phr(points)
        dist = np.sqrt(np.maximum(phr[:, 2] ** 2 - phr[:, 1] ** 2, 0.0))
        nav = self.params.navpoly
        return ray_reach(angles, phr[:, 0], dist, nav.reach_window, nav.reach_lateral)

    def remembered(self, pose: Pose2D, angles: F64, reach: F64, now: F64) -> tuple[F64 | None, F64 | None]:
        """The earlier scans' evidence ends (robot frame) that another scan's (or this scan's ends
        `now`) agree on and this scan does not see past (`agreed_ends`, `kept_ends`), and of those the
        ones `wall_views` scans saw from ranges `wall_range_gap` apart (a wall's foot)."""
        if not self._ends:
            return None, None
        nav, ptu = self.params.navpoly, (self.mount.x, self.mount.y)
        groups = [local_to_robot(pose, e) for _, e in self._ends]
        origins = np.vstack([local_to_robot(pose, np.array([o for o, _ in self._ends])), ptu])  # and this scan's
        near = nav.cap + self.robot_radius + nav.remember_clearance
        ends = agreed_ends(groups, now, near, nav.remember_agree)
        walls = agreed_ends(groups, now, near, nav.remember_agree, origins, nav.wall_range_gap, nav.wall_views)
        return (kept_ends(ends, angles, reach, ptu, self.robot_radius, nav),
                kept_ends(walls, angles, reach, ptu, self.robot_radius, nav))  # fmt: skip

    def doubted(self, pose: Pose2D, angles: F64) -> F64:
        """Cells (robot frame, (M, 2)) in this scan's floor blind zone on the edge of the floor that
        a remembered scan (this one among them) saw past its evidence and none saw in front of it
        (`doubted_floor`), less the floor the robot stood on at each scan and drove over between.
        Beyond the blind zone this scan looked, and its own evidence bounds the disc."""
        nav, r = self.params.navpoly, self.robot_radius
        # a grid about the robot centre one cell past the blind zone (nothing beyond it is doubted)
        k = math.ceil((self.floor_blind + math.hypot(self.mount.x, self.mount.y)) / nav.doubt_cell) + 1
        g = nav.doubt_cell * np.arange(-k, k + 1)
        gx, gy = np.meshgrid(g, g, indexing="ij")
        cells = np.column_stack([gx.ravel(), gy.ravel()])
        ptu = np.array([[self.mount.x, self.mount.y]])
        scans = [(local_to_robot(pose, to_odometry(q, ptu))[0], q.heading - pose.heading, e) for q, e in self._looks]
        doubt = doubted_floor(cells, scans, angles, nav.remember_range, nav.body_margin)
        doubt &= np.hypot(cells[:, 0] - self.mount.x, cells[:, 1] - self.mount.y) < self.floor_blind
        centres = local_to_robot(pose, np.array([(q.x, q.y) for q, _ in self._looks]))
        steps = [np.linspace(a, b, 2 + int(float(np.hypot(*(b - a))) / 0.05)) for a, b in pairwise(centres)]
        trail = np.vstack([centres[:1], *steps])
        idx = np.flatnonzero(doubt)
        d2 = (cells[idx, None, 0] - trail[None, :, 0]) ** 2 + (cells[idx, None, 1] - trail[None, :, 1]) ** 2
        doubt[idx[d2.min(axis=1, initial=np.inf) < r**2]] = False
        # only the edge of the doubted floor can stop a disc coming from outside it
        m = np.pad(doubt.reshape(gx.shape), 1, constant_values=False)
        inner = m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
        return cells[(m[1:-1, 1:-1] & ~inner).ravel()]

    def surface(self, pose: Pose2D, points: F64) -> F64:
        """Depth points (robot frame, (M, 2)) at the polygon's heights within reach of the robot's
        body, each with another in its `navpoly.surface_agree` cube (a lone one may be a mismatch)."""
        nav = self.params.navpoly
        if not nav.surface_agree or not len(points):
            return np.zeros((0, 2))
        lo, hi = self.params.occupancy.sensor.floor_z, max(nav.heights) + 0.05
        xy = local_to_robot(pose, points[:, :2])
        sel = (points[:, 2] >= lo) & (points[:, 2] <= hi) & (np.hypot(xy[:, 0], xy[:, 1]) <= nav.cap + 0.5)
        q = points[sel]
        if len(q) < 2:
            return np.zeros((0, 2))
        _, inv, counts = np.unique(
            np.floor(q / nav.surface_agree).astype(np.int64), axis=0, return_inverse=True, return_counts=True
        )
        return xy[sel][counts[inv.ravel()] >= 2]

    def free_ranges(self, occ: OccupancyFunction, angles: F64) -> F64:
        """Horizontal free distance (H, A) [m] from the PTU axis per polygon height and direction."""
        out = []
        for h_floor in self.params.navpoly.heights:
            h = h_floor - self.mount.z
            r = occ.free_range(angles, np.full(len(angles), h), self.params.navpoly.level)
            out.append(horizontal(r, h))
        return np.stack(out)


def local_to_robot(pose: Pose2D, xy: F64) -> F64:
    """Odometry points (N, 2) into the robot frame of `pose`."""
    c, s = math.cos(pose.heading), math.sin(pose.heading)
    d = np.asarray(xy, dtype=np.float64) - np.array([pose.x, pose.y])
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


# ---- evaluation against ground truth (simulation) ------------------------------------------------
class SceneRenderer(Protocol):
    """What evaluation needs from a renderer (drivers.sim.render.Renderer fits)."""

    def render(self, pose: CameraPose, *, noise_sigma: float = ..., rng: np.random.Generator | None = ...) -> Any: ...

    def depth(self, pose: CameraPose) -> Any: ...


class GroundTruth(Protocol):
    """What evaluation needs from a world (drivers.sim.world.World fits)."""

    def obstacle_at(self, x: F64, y: F64) -> NDArray[np.bool_]: ...


def polygon_truth(
    world: GroundTruth, pose: Pose2D, local: LocalPolygon, robot_radius: float, cap: float, res: float = 0.02
) -> dict[str, float]:
    """Obstacle cells inside a robot-frame polygon, and how much of the true free area it covers.

    `coverage` is against the ideal polygon: the same construction on the true obstacles (every
    point within `cap` that the robot disc reaches in a straight line without touching one), i.e.
    the free area the polygon is meant to describe. `coverage_cspace` is against all cells within
    `cap` at least the robot radius from any obstacle (as `robotd eval` counts it; a star-shaped
    polygon cannot reach round corners, so this is lower near walls), and `coverage_free` against
    every unoccupied cell within `cap`.
    """
    n = math.ceil((cap + robot_radius + 0.1) / res)
    ax = (np.arange(-n, n) + 0.5) * res
    gx, gy = np.meshgrid(ax, ax)
    g = np.column_stack([gx.ravel(), gy.ravel()])
    c, s = math.cos(pose.heading), math.sin(pose.heading)
    occ = world.obstacle_at(pose.x + c * g[:, 0] - s * g[:, 1], pose.y + s * g[:, 0] + c * g[:, 1])
    dist = cv2.distanceTransform((~occ.reshape(gx.shape)).astype(np.uint8), cv2.DIST_L2, 5).ravel() * res
    within = np.hypot(g[:, 0], g[:, 1]) <= cap
    cspace = (dist >= robot_radius) & within
    free = ~occ & within
    inside = points_in_star(local, g)
    ideal_d = swept_limit(local.angles, g[occ], robot_radius, cap)
    ideal = points_in_star(LocalPolygon(local.angles, ideal_d, ideal_d), g)

    def frac(a: NDArray[np.bool_]) -> float:
        return int(np.count_nonzero(inside & a)) / max(1, int(np.count_nonzero(a)))

    return {
        "obstacle_cells": int(np.count_nonzero(inside & occ)),
        "coverage": frac(ideal),
        "coverage_cspace": frac(cspace),
        "coverage_free": frac(free),
        "area": float(np.count_nonzero(inside) * res * res),
    }


def scan_views(
    renderer: SceneRenderer,
    method: BoticelliMethod,
    pose: Pose2D,
    intrinsics: Intrinsics,
    rng: np.random.Generator,
    noise_sigma: float = 2.0,
) -> list[View]:
    """The views of one LOOK rendered from a (true = odometry) pose."""
    views = []
    for hp in method.look_request():
        cp = camera_pose(pose.x, pose.y, pose.heading, method.mount, hp.pan, hp.tilt)
        img = renderer.render(cp, noise_sigma=noise_sigma, rng=rng)
        views.append(View(img, 0.0, pose, intrinsics, method.mount, hp.pan, hp.tilt))
    return views


def depth_errors(renderer: SceneRenderer, scan: BoticelliScan, views: Sequence[View], reduce: int) -> F64:
    """(true range, estimated range) per tracked feature, truth from the renderer's depth [m]."""
    out = []
    for k, df in enumerate(scan.pairs):
        v = views[2 * k]
        if not len(df.r):
            continue
        intr = v.intrinsics
        z = np.asarray(renderer.depth(v.camera_pose()), dtype=np.float64)
        uf = np.clip(np.rint(df.uv1[:, 0] * reduce + (reduce - 1) / 2).astype(int), 0, intr.width - 1)
        vf = np.clip(np.rint(df.uv1[:, 1] * reduce + (reduce - 1) / 2).astype(int), 0, intr.height - 1)
        ray = np.column_stack([(uf - intr.cx) / intr.fx, (vf - intr.cy) / intr.fy, np.ones(len(uf))])
        out.append(np.column_stack([z[vf, uf] * np.linalg.norm(ray, axis=1), df.r]))
    return np.concatenate(out) if out else np.zeros((0, 2))


def evaluate_boticelli(
    world: GroundTruth,
    poses: Sequence[Pose2D],
    seed: int = 0,
    *,
    renderer: SceneRenderer,
    params: BoticelliParams | None = None,
    intrinsics: Intrinsics = BOTICELLI_INTRINSICS,
    mount: CameraMount = BOTICELLI_MOUNT,
    robot_radius: float = BOTICELLI_RADIUS,
    noise_sigma: float = 2.0,
) -> dict[str, Any]:
    """Run a full scan + THINK at each pose (odometry = truth) and score it against the world.

    `renderer` must render for `intrinsics` (the capture resolution). Returns the acceptance
    figures: depth median relative error over true ranges 1-3 m, polygons containing obstacles,
    coverage of the true free area within the cap, the same for the voxel-grid baseline, memory
    and per-stage times.
    """
    params = params or BoticelliParams(grid_baseline=True)
    method = BoticelliMethod(params, intrinsics, mount, robot_radius)
    rng = np.random.default_rng(seed)
    reduce = params.stereo.reduce
    depth_pairs, per_pose = [], []
    timings: dict[str, list[float]] = {}
    for pose in poses:
        views = scan_views(renderer, method, pose, intrinsics, rng, noise_sigma)
        up = method.think(Look(tuple(views), pose))
        scan = method.last
        assert scan is not None
        depth_pairs.append(depth_errors(renderer, scan, views, reduce))
        for k, v in up.timings.items():
            timings.setdefault(k, []).append(v)
        row: dict[str, Any] = {"pose": (pose.x, pose.y, pose.heading), **up.metrics}
        row |= {
            f"aln_{k}": v for k, v in polygon_truth(world, pose, scan.local, robot_radius, params.navpoly.cap).items()
        }
        if scan.grid_local is not None:
            row |= {
                f"grid_{k}": v
                for k, v in polygon_truth(world, pose, scan.grid_local, robot_radius, params.navpoly.cap).items()
            }
        per_pose.append(row)
    dp = np.concatenate(depth_pairs) if depth_pairs else np.zeros((0, 2))
    sel = (dp[:, 0] >= 1.0) & (dp[:, 0] <= 3.0)
    rel = np.abs(dp[sel, 1] - dp[sel, 0]) / dp[sel, 0]

    def col(key: str) -> list[Any]:
        return [r[key] for r in per_pose if key in r]

    out: dict[str, Any] = {
        "poses": len(poses),
        "depth_points_1_3m": int(sel.sum()),
        "depth_median_rel_error": float(np.median(rel)) if len(rel) else None,
        "depth_p90_rel_error": float(np.percentile(rel, 90)) if len(rel) else None,
        "depth_outliers_10pct": float(np.mean(rel > 0.1)) if len(rel) else None,
    }
    for name in ("aln", "grid"):
        if not col(f"{name}_coverage"):
            continue
        out |= {
            f"{name}_polygons_containing_obstacles": int(sum(c > 0 for c in col(f"{name}_obstacle_cells"))),
            f"{name}_obstacle_cells": int(sum(col(f"{name}_obstacle_cells"))),
            f"{name}_coverage_mean": float(np.mean(col(f"{name}_coverage"))),
            f"{name}_coverage_min": float(np.min(col(f"{name}_coverage"))),
            f"{name}_coverage_cspace_mean": float(np.mean(col(f"{name}_coverage_cspace"))),
            f"{name}_coverage_free_mean": float(np.mean(col(f"{name}_coverage_free"))),
        }
    out |= {
        "aln_bytes_mean": float(np.mean(col("aln_bytes"))) if col("aln_bytes") else None,
        "aln_leaves_mean": float(np.mean(col("aln_leaves"))) if col("aln_leaves") else None,
        "grid_bytes": int(col("grid_bytes")[0]) if col("grid_bytes") else None,
        "features_mean": float(np.mean(col("features"))),
        "timings_mean": {k: float(np.mean(v)) for k, v in timings.items()},
        "timings_max": {k: float(np.max(v)) for k, v in timings.items()},
        "per_pose": per_pose,
    }
    return out
