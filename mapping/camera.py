"""Pinhole camera model and camera pose from robot pose, mount and pan-tilt angles.

Frames (all right-handed, metres, radians):
- world: x east, y north, z up; headings counter-clockwise from +x.
- robot: x forward, y left, z up, origin on the floor at the centre of rotation.
- camera (OpenCV): x right, y down, z forward along the optical axis.

The camera sits on a pan-tilt head at `CameraMount.position` in the robot frame. Pan turns
about the robot's z axis (positive = left), tilt about the panned y axis (positive = up), and the
optical centre is offset from the tilt axis by `arm` (forward, left, up in the tilted head
frame). A fixed camera is a mount with pan = tilt = 0 and `tilt0` set (down is negative).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for an image of `width` x `height`."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_fov(cls, width: int, height: int, hfov: float, vfov: float | None = None) -> Intrinsics:
        """Intrinsics from horizontal (and vertical) field of view [rad], centred principal point."""
        fx = (width / 2) / math.tan(hfov / 2)
        fy = fx if vfov is None else (height / 2) / math.tan(vfov / 2)
        return cls(fx, fy, (width - 1) / 2, (height - 1) / 2, width, height)

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera at another resolution (pyramid levels, 640x480 -> 160x120)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, width, height
        )

    @property
    def hfov(self) -> float:
        return 2 * math.atan((self.width / 2) / self.fx)

    @property
    def vfov(self) -> float:
        return 2 * math.atan((self.height / 2) / self.fy)

    def matrix(self) -> F64:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])


@dataclass(frozen=True, slots=True)
class CameraMount:
    """Where the pan-tilt head (or fixed camera) sits on the robot [m, rad]."""

    x: float = 0.0
    y: float = 0.0
    z: float = 1.0
    arm: tuple[float, float, float] = (0.0, 0.0, 0.0)  # optical centre from the tilt axis
    tilt0: float = 0.0  # fixed tilt added to the PTU tilt (negative = looking down)
    pan0: float = 0.0


@dataclass(frozen=True, slots=True)
class CameraPose:
    """Camera position in the world and rotation world_from_camera (columns = camera axes)."""

    position: F64  # (3,)
    rotation: F64  # (3, 3)

    def to_camera(self, points: F64) -> F64:
        """World points (N, 3) into camera coordinates (N, 3)."""
        return (np.asarray(points, dtype=np.float64) - self.position) @ self.rotation

    def to_world(self, points: F64) -> F64:
        """Camera points (N, 3) into world coordinates (N, 3)."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.position


# camera axes (x right, y down, z forward) expressed in head axes (x forward, y left, z up)
_CAM_IN_HEAD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _rot_z(a: float) -> F64:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y_up(a: float) -> F64:
    """Rotation that pitches the forward axis up by `a` (about the left axis)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def camera_pose(
    x: float, y: float, heading: float, mount: CameraMount, pan: float = 0.0, tilt: float = 0.0
) -> CameraPose:
    """Camera pose in the world for a robot at (x, y, heading) with the head at (pan, tilt)."""
    r_robot = _rot_z(heading)
    r_head = r_robot @ _rot_z(mount.pan0 + pan) @ _rot_y_up(mount.tilt0 + tilt)
    base = np.array([x, y, 0.0]) + r_robot @ np.array([mount.x, mount.y, mount.z])
    position = base + r_head @ np.asarray(mount.arm, dtype=np.float64)
    return CameraPose(position=position, rotation=r_head @ _CAM_IN_HEAD)


def upright(pose: CameraPose, intr: Intrinsics) -> tuple[CameraPose, Intrinsics, F64]:
    """The camera turned to a vertical image plane at the same centre and yaw (no pitch, no roll),
    its principal point moved so the middle of the view stays in the middle, and the homography
    (3, 3) from this camera's pixels to it: in a frame re-projected with it (cv2.warpPerspective)
    the world's vertical lines are vertical, as a tilted head's frames are not."""
    fwd = pose.rotation[:, 2]
    yaw = math.atan2(fwd[1], fwd[0])
    pitch = math.atan2(fwd[2], math.hypot(fwd[0], fwd[1]))
    rot = _rot_z(yaw) @ _CAM_IN_HEAD
    up = Intrinsics(intr.fx, intr.fy, intr.cx, intr.cy + intr.fy * math.tan(pitch), intr.width, intr.height)
    k = np.array([[intr.fx, 0.0, intr.cx], [0.0, intr.fy, intr.cy], [0.0, 0.0, 1.0]])
    k_up = np.array([[up.fx, 0.0, up.cx], [0.0, up.fy, up.cy], [0.0, 0.0, 1.0]])
    return CameraPose(pose.position, rot), up, k_up @ rot.T @ pose.rotation @ np.linalg.inv(k)


def project(points: F64, pose: CameraPose, intr: Intrinsics) -> tuple[F64, NDArray[np.bool_]]:
    """World points (N, 3) to pixels (N, 2) and a mask of points in front of the camera."""
    pc = pose.to_camera(points)
    z = pc[:, 2]
    front = z > 1e-9
    zs = np.where(front, z, 1.0)
    uv = np.stack([intr.fx * pc[:, 0] / zs + intr.cx, intr.fy * pc[:, 1] / zs + intr.cy], axis=1)
    return uv, front


def pixel_rays(uv: F64, pose: CameraPose, intr: Intrinsics) -> F64:
    """Unit ray directions in the world (N, 3) through pixels (N, 2)."""
    uv = np.asarray(uv, dtype=np.float64)
    d = np.stack([(uv[:, 0] - intr.cx) / intr.fx, (uv[:, 1] - intr.cy) / intr.fy, np.ones(len(uv))], axis=1)
    d = d @ pose.rotation.T
    return d / np.linalg.norm(d, axis=1, keepdims=True)
