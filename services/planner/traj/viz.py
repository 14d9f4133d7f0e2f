"""Pictures for the trace: the value map projected onto the camera image, with the candidates.

Every image pixel's scene point (from depth), lifted a little off the surface it lies on, is
looked up in V; the values are colour-coded (blue = attractive, red = interference/forbidden) and
blended over the image. Candidate trajectories are drawn thin, the chosen one thick, the sub-goal
as a ring. Returned as base64 PNG.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from services.common.codecs import encode_png
from services.common.geometry import Camera
from services.planner.traj.plan import PlanResult
from services.planner.traj.value_map import sample_map

LIFT_M = 0.02  # sample V this far above each surface point (the table itself is forbidden)
MIN_SIDE_PX = 256


def value_colours(values: np.ndarray, vmax: float) -> np.ndarray:
    """Values in [−1, vmax] → RGB uint8: blue (−1) · white (0) · red (vmax)."""
    v = np.asarray(values, float)
    neg = np.clip(-v, 0.0, 1.0)[..., None]
    pos = np.clip(v / max(vmax, 1e-9), 0.0, 1.0)[..., None]
    white = np.array([255.0, 255.0, 255.0])
    out = white - neg * (white - np.array([30.0, 60.0, 230.0]))
    out = out - pos * (out - np.array([220.0, 30.0, 30.0]))
    return np.asarray(out, dtype=np.uint8)


def value_map_picture(
    rgb: np.ndarray,
    depth: np.ndarray,
    camera: Camera,
    plan: PlanResult,
    goal: np.ndarray,
    n_drawn: int = 24,
    alpha: float = 0.45,
) -> str:
    h, w = depth.shape
    pts = camera.depth_to_points(np.where(np.isfinite(depth), depth, 0.0))
    pts[..., 2] += LIFT_M
    vals = sample_map(plan.value, plan.grid, torch.as_tensor(pts, dtype=torch.float32), 0.0)
    vmax = float(plan.value.max())
    tint = value_colours(vals.numpy(), vmax)
    blend = (rgb.astype(float) * (1 - alpha) + tint.astype(float) * alpha).astype(np.uint8)
    scale = max(1, int(np.ceil(MIN_SIDE_PX / max(h, w))))
    img = cv2.resize(blend, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)

    def pix(p: np.ndarray) -> np.ndarray:
        uv, z = camera.project(p)
        ok = z > 0
        return np.asarray(np.round((uv[ok] + 0.5) * scale - 0.5).astype(np.int32))

    order = torch.argsort(plan.costs)
    drawn = order[torch.linspace(0, len(order) - 1, min(n_drawn, len(order))).long()]
    for j in drawn.tolist():
        poly = pix(plan.trajectories.points[j].numpy())
        cv2.polylines(img, [poly.reshape(-1, 1, 2)], False, (200, 200, 200), 1, cv2.LINE_AA)
    best = pix(plan.best_points)
    cv2.polylines(img, [best.reshape(-1, 1, 2)], False, (0, 200, 0), 2, cv2.LINE_AA)
    g = pix(np.asarray(goal, float)[None])
    if len(g):
        cv2.circle(img, (int(g[0, 0]), int(g[0, 1])), 2 * scale + 2, (0, 120, 255), 2)
    return encode_png(img)
