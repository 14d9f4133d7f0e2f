"""Eq. 12 in world coordinates (``PLANNER_VLM_COST_SPACE=world``; docs/planner.md).

The paper measures Eq. 12 between box centres on the image. Seen from a tabletop camera, the
gripper's box centre lies on the hand, above the fingertips, and one image offset is any mix of
"further from the camera" and "higher": on the decision benchmark the image-space cost prefers
candidates that move away from the robot (Spearman +0.4 to +0.6 with the x deviation on
push_button and push_off_table) where true progress does not care (about 0). Here:

* the gripper's future is the fingertips' *commanded* path, e_τ = e_t + Σ_{k≤τ} Δp_k (the sim
  adds each clipped translation to its target pose): where the hand goes is known from the
  action, what the prediction is needed for is how the objects respond;
* each object's tracked image centre is lifted back to the world on the horizontal plane at the
  height its surface had on O_t (depth image): objects slide or are carried, they do not climb.
"""

from __future__ import annotations

import numpy as np
import torch

from services.common.geometry import Camera

SURFACE_QUANTILE = 0.25  # of a box's world heights: the object, not a hand hovering over it


def surface_heights(boxes: np.ndarray, depth: np.ndarray, camera: Camera) -> np.ndarray:
    """World height of each box's surface on O_t ([K, 4] boxes in ``depth``'s pixels → [K]).

    The inner half of the box, valid depths only; the lower quartile, because a box the gripper
    hides part of sees the hand above the object. NaN where no depth is valid."""
    h, w = depth.shape
    out = np.full(len(boxes), np.nan)
    for k, (x1, y1, x2, y2) in enumerate(np.asarray(boxes, np.float64)):
        cu, cv, hw, hh = (x1 + x2) / 2, (y1 + y2) / 2, (x2 - x1) / 4, (y2 - y1) / 4
        u0, u1 = int(max(0, round(cu - hw))), int(min(w, round(cu + hw) + 1))
        v0, v1 = int(max(0, round(cv - hh))), int(min(h, round(cv + hh) + 1))
        vv, uu = np.mgrid[v0:v1, u0:u1]
        d = depth[v0:v1, u0:u1].ravel()
        ok = np.isfinite(d) & (d > 0)
        if ok.any():
            uv = np.stack([uu.ravel()[ok], vv.ravel()[ok]], axis=-1)
            out[k] = float(np.quantile(camera.unproject(uv, d[ok])[:, 2], SURFACE_QUANTILE))
    return out


def lift(camera: Camera, uv: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """Pixels ``uv`` [..., 2] → world points [..., 3] on the planes at heights ``z`` [...]
    (vectorised :meth:`Camera.ray_at_height`; a ray that does not meet its plane in front of
    the camera keeps its point at unit depth, far from everything)."""
    K = torch.as_tensor(camera.K, dtype=torch.float64)
    T = torch.as_tensor(camera.world_T_cam, dtype=torch.float64)
    uv64 = uv.to(torch.float64)
    rays_cam = torch.stack(
        [(uv64[..., 0] - K[0, 2]) / K[0, 0], (uv64[..., 1] - K[1, 2]) / K[1, 1],
         torch.ones_like(uv64[..., 0])], dim=-1,
    )  # fmt: skip
    rays = rays_cam @ T[:3, :3].T
    origin = T[:3, 3]
    t = (z.to(torch.float64) - origin[2]) / rays[..., 2]
    t = torch.where(torch.isfinite(t) & (t > 0), t, torch.ones_like(t))
    return (origin + t[..., None] * rays).to(torch.float32)


def fingertip_path(ee_m: np.ndarray, seq: torch.Tensor) -> torch.Tensor:
    """e_τ for τ = 1..T: the fingertips' commanded positions [N, T, 3] from e_t and the
    candidates' translations ``seq[..., :3]`` (already clipped to the step limit)."""
    ee = torch.as_tensor(np.asarray(ee_m, np.float64), dtype=torch.float32)
    return ee + torch.cumsum(seq[..., :3], dim=1)


def metres_per_pixel(camera: Camera, point_m: np.ndarray) -> float:
    """Image scale at a world point: metres spanned by one pixel at its depth."""
    _, depth = camera.project(np.asarray(point_m, np.float64))
    return float(depth) / float(camera.K[0, 0])
