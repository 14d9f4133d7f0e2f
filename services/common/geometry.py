"""Pinhole camera geometry: pixel + depth ↔ 3-D world point (the paper's `T`), vectorised.

Camera frame is OpenCV's (x right, y down, z forward); depth is the camera-frame z in metres;
the centre of pixel (column i, row j) is at (u, v) = (i, j).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def intrinsics_from_fov(width: int, height: int, fov_y_deg: float) -> np.ndarray:
    """K for a symmetric pinhole with vertical field of view ``fov_y_deg`` (square pixels)."""
    f = 0.5 * height / np.tan(np.deg2rad(fov_y_deg) / 2.0)
    return np.array(
        [[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]],
        dtype=np.float64,
    )


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """world_T_cam (4×4) of a camera at ``eye`` looking at ``target``, OpenCV axes."""
    eye = np.asarray(eye, np.float64)
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, np.float64)
    z = np.asarray(target, np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("up vector is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # points down in the image
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


@dataclass(frozen=True)
class Camera:
    """Intrinsics ``K`` (3×3) and pose ``world_T_cam`` (4×4)."""

    K: np.ndarray
    world_T_cam: np.ndarray

    @property
    def cam_T_world(self) -> np.ndarray:
        R, t = self.world_T_cam[:3, :3], self.world_T_cam[:3, 3]
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R.T, -R.T @ t
        return T

    def unproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels ``uv[..., 2]`` with depths ``depth[...]`` → world points ``[..., 3]``."""
        uv = np.asarray(uv, np.float64)
        d = np.asarray(depth, np.float64)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        cam = np.stack([(uv[..., 0] - cx) / fx * d, (uv[..., 1] - cy) / fy * d, d], axis=-1)
        R, t = self.world_T_cam[:3, :3], self.world_T_cam[:3, 3]
        out: np.ndarray = cam @ R.T + t
        return out

    def ray_at_height(self, uv: np.ndarray, z: float) -> np.ndarray | None:
        """Where the ray through pixel ``uv`` meets the world plane at height ``z`` (None when
        it runs parallel to it or meets it behind the camera)."""
        origin = self.world_T_cam[:3, 3]
        ray = self.unproject(uv, np.asarray(1.0)) - origin
        if abs(float(ray[2])) < 1e-9:
            return None
        t = (z - float(origin[2])) / float(ray[2])
        hit: np.ndarray = origin + t * ray
        return hit if t > 0 else None

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points ``[..., 3]`` → (pixels ``[..., 2]``, depths ``[...]``)."""
        p = np.asarray(points, np.float64)
        T = self.cam_T_world
        cam = p @ T[:3, :3].T + T[:3, 3]
        z = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.K[0, 0] * cam[..., 0] / z + self.K[0, 2]
            v = self.K[1, 1] * cam[..., 1] / z + self.K[1, 2]
        return np.stack([u, v], axis=-1), z

    def depth_to_points(self, depth: np.ndarray) -> np.ndarray:
        """A whole H×W depth image → H×W×3 world points."""
        h, w = depth.shape
        vv, uu = np.mgrid[0:h, 0:w]
        return self.unproject(np.stack([uu, vv], axis=-1), depth)

    def scaled(self, sx: float, sy: float) -> Camera:
        """The same camera for an image resized by (sx, sy) (pixel centres kept aligned)."""
        S = np.array([[sx, 0, 0.5 * (sx - 1)], [0, sy, 0.5 * (sy - 1)], [0, 0, 1.0]])
        return Camera(K=S @ self.K, world_T_cam=self.world_T_cam)


MAX_CAMERA_DISTANCE_M = 1000.0
"""A tabletop camera sits metres from the robot; beyond this a pose is an input error."""


def check_camera(
    K: np.ndarray, world_T_cam: np.ndarray, width: int | None = None, height: int | None = None
) -> None:
    """Raise ValueError unless ``K`` is a pinhole of a ``width``×``height`` image and
    ``world_T_cam`` a rigid transform: garbage cameras make NaN geometry, not errors, later.
    Without an image size the principal point is not checked."""
    K = np.asarray(K, np.float64)
    T = np.asarray(world_T_cam, np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise ValueError("intrinsics must be a finite 3×3 matrix")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError("intrinsics: focal lengths fx, fy must be positive")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0:
        raise ValueError("intrinsics: the last row must be [0, 0, 1] and K[1][0] zero")
    if (
        width is not None
        and height is not None
        and not (0 <= K[0, 2] <= width and 0 <= K[1, 2] <= height)
    ):
        raise ValueError(f"intrinsics: principal point outside the {width}×{height} image")
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError("world_T_cam must be a finite 4×4 matrix")
    R = T[:3, :3]
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]) or not np.allclose(
        R @ R.T, np.eye(3), atol=1e-4
    ):
        raise ValueError("world_T_cam must be rigid: orthonormal rotation, last row [0, 0, 0, 1]")
    if np.linalg.det(R) < 0:
        raise ValueError("world_T_cam: the rotation is a reflection (determinant -1)")
    if np.abs(T[:3, 3]).max() > MAX_CAMERA_DISTANCE_M:  # per axis: no overflow in a norm
        raise ValueError(f"world_T_cam: camera further than {MAX_CAMERA_DISTANCE_M:g} m away")
