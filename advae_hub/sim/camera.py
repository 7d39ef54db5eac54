"""A fixed pinhole camera: its pose (look-at) and the projection that the renderer and labels share."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError


@dataclass(frozen=True)
class CameraConfig:
    """Fixed camera in front of and above the table (PandaGym-like front view).

    Attributes:
        eye: camera position in metres (world frame, table top at z = 0, centre at the origin).
        target: the point the camera looks at.
        fovy_deg: vertical field of view in degrees.
        near, far: clipping planes in metres.
    """

    eye: tuple[float, float, float] = (-0.30, 0.0, 0.34)
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fovy_deg: float = 60.0
    near: float = 0.01
    far: float = 5.0

    def rotation(self) -> np.ndarray:
        """Camera-to-world rotation in SAPIEN's camera convention (x forward, y left, z up)."""
        eye, target = np.asarray(self.eye, float), np.asarray(self.target, float)
        fwd = target - eye
        fwd /= np.linalg.norm(fwd)
        left = np.cross([0.0, 0.0, 1.0], fwd)
        if np.linalg.norm(left) < 1e-9:
            raise ConfigError("camera looks straight down; tilt it so the image has a 'top' direction")
        left /= np.linalg.norm(left)
        up = np.cross(fwd, left)
        return np.stack([fwd, left, up], axis=1)

    def quaternion_wxyz(self) -> np.ndarray:
        return _mat_to_quat(self.rotation())

    def project(self, points: np.ndarray, image_size: int) -> np.ndarray:
        """World points (..., 3) to pixel coordinates (..., 2) as (column u, row v), origin top-left."""
        rot = self.rotation()
        cam = (np.asarray(points, float) - np.asarray(self.eye, float)) @ rot  # (..., [fwd, left, up])
        f = (image_size / 2) / math.tan(math.radians(self.fovy_deg) / 2)
        c = image_size / 2
        u = c - f * cam[..., 1] / cam[..., 0]
        v = c - f * cam[..., 2] / cam[..., 0]
        return np.stack([u, v], axis=-1)

    def unproject_to_plane(self, pixels: np.ndarray, image_size: int, plane_z: float = 0.0) -> np.ndarray:
        """Pixel coordinates (..., 2) as (column u, row v) to the world points (..., 3) where their camera rays
        meet the horizontal plane ``z = plane_z``: the inverse of ``project`` for points on that plane. A pixel
        box's centre on the plane of an object's mid-height is where the object stands, to within the height's
        spread (the camera looks down at about 50 degrees: 1 cm of height moves the point by about 1 cm)."""
        uv = np.asarray(pixels, float)
        f = (image_size / 2) / math.tan(math.radians(self.fovy_deg) / 2)
        c = image_size / 2
        # A ray in camera coordinates (fwd, left, up) with fwd = 1, then in world coordinates.
        ray_cam = np.stack([np.ones(uv.shape[:-1]), (c - uv[..., 0]) / f, (c - uv[..., 1]) / f], axis=-1)
        ray = ray_cam @ self.rotation().T
        eye = np.asarray(self.eye, float)
        if np.any(ray[..., 2] >= 0):
            raise ValueError(
                f"a pixel's camera ray does not meet the plane z = {plane_z} (it points at or above the horizon)"
            )
        t = (plane_z - eye[2]) / ray[..., 2]
        return eye + t[..., None] * ray


def _mat_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrix to a unit quaternion (w, x, y, z)."""
    tr = np.trace(m)
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def yaw_quaternion(yaw: float) -> np.ndarray:
    """Rotation about world z as a (w, x, y, z) quaternion."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
