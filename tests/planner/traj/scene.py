"""Synthetic depth images for grounding tests: a table plane and axis-aligned boxes, ray-cast."""

from __future__ import annotations

import numpy as np

from services.common.geometry import Camera, intrinsics_from_fov, look_at
from services.common.schemas import Box

TABLE_Z = 0.0


def camera(w: int = 96, h: int = 96) -> Camera:
    return Camera(
        K=intrinsics_from_fov(w, h, 60.0),
        world_T_cam=look_at(np.array([1.1, 0.0, 0.7]), np.array([0.5, 0.0, 0.0])),
    )


def render_depth(
    cam: Camera, w: int, h: int, boxes: list[tuple[np.ndarray, np.ndarray]]
) -> np.ndarray:
    """Camera-z depth of the nearest surface: the plane z = TABLE_Z and the AABBs (lo, hi)."""
    vv, uu = np.mgrid[0:h, 0:w]
    d_cam = np.stack(
        [(uu - cam.K[0, 2]) / cam.K[0, 0], (vv - cam.K[1, 2]) / cam.K[1, 1], np.ones_like(uu)], -1
    )
    R, eye = cam.world_T_cam[:3, :3], cam.world_T_cam[:3, 3]
    ray = d_cam @ R.T  # world direction per unit of camera depth
    with np.errstate(divide="ignore", invalid="ignore"):
        best = np.where(ray[..., 2] < 0, (TABLE_Z - eye[2]) / ray[..., 2], np.inf)
        for lo, hi in boxes:
            t1, t2 = (lo - eye) / ray, (hi - eye) / ray
            tn = np.minimum(t1, t2).max(-1)
            tf = np.maximum(t1, t2).min(-1)
            hit = (tn <= tf) & (tf > 0)
            best = np.where(hit & (tn < best), tn, best)
    return best.astype(np.float32)


def project_box(cam: Camera, lo: np.ndarray, hi: np.ndarray, label: str = "") -> Box:
    """The tight pixel box of an AABB's eight corners."""
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    uv, _ = cam.project(corners)
    return Box(
        x1=uv[:, 0].min(), y1=uv[:, 1].min(), x2=uv[:, 0].max(), y2=uv[:, 1].max(), label=label
    )
