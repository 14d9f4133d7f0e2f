"""What is left of a mess in the predicted frames (``PLANNER_W_WIPE``; docs/planner.md).

Eq. 12 measures distances only. For a wipe the sub-goal (the spill) does not move, so
Σ_τ ‖e_τ − s_τ‖ rewards holding the towel over the spill's centre, not sweeping it: true
progress is the area wiped. Two measures of it:

* ``PLANNER_W_WIPE``: the spill's own colour inside its box on O_t is what a camera sees of it;
  where it is gone from a predicted frame, the towel has covered or wiped it. DMVFN-Act's
  frames fade the spill under candidates that do not wipe it, too.
* ``PLANNER_W_SWEEP``: what of the spill O_t shows (its pixels lifted to the table) the
  fingertips' commanded path passes over with the tool down. As Eq. 12 in world space takes
  the gripper's future from the action, this takes the towel's: it moves with the hand. The
  prediction has no part in it.
"""

from __future__ import annotations

import numpy as np
import torch

from services.common.geometry import Camera
from services.common.schemas import Box
from services.planner import world_cost as wc
from services.planner.tracker import Colour, colour_mass

GROW_PX = 1.0  # the box on O_t, grown by this: a spill's edge pixels are mixed with the table
MAX_POINTS = 256  # of the mess on O_t, for the sweep term: its pixels strided to at most these


def _grown(x1: float, y1: float, x2: float, y2: float, h: int, w: int) -> tuple[int, ...]:
    """A box grown by GROW_PX and clipped to an h × w image → (u0, u1, v0, v1), end exclusive."""
    u0, u1 = int(max(0, x1 - GROW_PX)), int(min(w, x2 + GROW_PX + 1))
    v0, v1 = int(max(0, y1 - GROW_PX)), int(min(h, y2 + GROW_PX + 1))
    return u0, u1, v0, v1


def remaining(
    o_t: torch.Tensor, frames: torch.Tensor, box: torch.Tensor, colour: Colour
) -> torch.Tensor:
    """Fraction of the mess's colour mass on O_t still inside its box in each frame → [N, T].

    ``o_t`` [H, W, 3] and ``frames`` [N, T, H, W, 3] uint8, ``box`` [4] in their pixels. 1 where
    O_t shows none of the colour (nothing to measure: no preference)."""
    u0, u1, v0, v1 = _grown(*box.tolist(), *o_t.shape[:2])
    if u1 <= u0 or v1 <= v0:
        return torch.ones(frames.shape[:2])
    rgb = torch.tensor([colour])
    m0 = colour_mass(o_t[v0:v1, u0:u1], rgb).sum()
    if float(m0) <= 0:
        return torch.ones(frames.shape[:2])
    m = colour_mass(frames[:, :, v0:v1, u0:u1], rgb).sum(dim=(-3, -2, -1))
    return (m / m0).clamp(max=1.0)


def wipe_cost(left: torch.Tensor, extent: float) -> torch.Tensor:
    """Σ_τ (fraction left at τ) × the mess's extent → [N], in the units of Eq. 12's distances
    (a spill wiped one frame earlier gains its extent, as if the towel had come that far)."""
    return left.sum(dim=1) * extent


def wet_points(
    rgb: np.ndarray,
    box: Box,
    colour: Colour,
    camera: Camera,
    z: float,
    max_points: int = MAX_POINTS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The mess as O_t shows it, on the table → (points [P, 2] world xy, weights [P]).

    Every pixel of ``rgb`` (O_t at its own size, ``camera`` its camera) inside the box with the
    mess's colour, lifted to the plane at the mess's surface height ``z``, weighted by how
    close its colour is; strided to at most ``max_points``. Empty where O_t shows none."""
    u0, u1, v0, v1 = _grown(box.x1, box.y1, box.x2, box.y2, *rgb.shape[:2])
    if u1 <= u0 or v1 <= v0:
        return torch.zeros((0, 2)), torch.zeros(0)
    st = max(1, int(np.ceil(np.sqrt((u1 - u0) * (v1 - v0) / max_points))))
    patch = torch.from_numpy(np.ascontiguousarray(rgb[v0:v1:st, u0:u1:st]))
    m = colour_mass(patch, torch.tensor([colour]))[..., 0]
    vv, uu = torch.meshgrid(
        torch.arange(v0, v1, st, dtype=torch.float32),
        torch.arange(u0, u1, st, dtype=torch.float32),
        indexing="ij",
    )
    keep = m > 0
    uv = torch.stack([uu[keep], vv[keep]], dim=-1)
    pts = wc.lift(camera, uv, torch.full(uv.shape[:1], float(z)))
    return pts[:, :2], m[keep]


def swept_left(
    e_t: torch.Tensor,
    path: torch.Tensor,
    points: torch.Tensor,
    weights: torch.Tensor,
    radius_m: float,
    contact_z_m: float,
) -> torch.Tensor:
    """Fraction of the mess left after each step of the fingertips' commanded ``path``
    [N, T, 3] from ``e_t`` [3] → [N, T].

    A point is swept once the fingertips pass within ``radius_m`` of it horizontally (the tool
    they hold) at or below ``contact_z_m`` (the tool on the table): along each step's segment
    where both its ends are down, at the step's end where only that is. 1 where there is
    nothing to sweep (no preference)."""
    n, t = path.shape[:2]
    if points.shape[0] == 0 or float(weights.sum()) <= 0:
        return torch.ones((n, t))
    prev = torch.cat([e_t.expand(n, 1, 3), path[:, :-1]], dim=1)
    down = path[..., 2] <= contact_z_m
    start = torch.where((prev[..., 2] <= contact_z_m)[..., None], prev, path)[..., :2]
    seg = path[..., :2] - start  # [N, T, 2]
    rel = points[None, None] - start[:, :, None]  # [N, T, P, 2]
    length2 = (seg * seg).sum(-1, keepdim=True).clamp(min=1e-12)
    along = ((rel * seg[:, :, None]).sum(-1) / length2).clamp(0.0, 1.0)
    gap = rel - along[..., None] * seg[:, :, None]
    hit = (gap.pow(2).sum(-1) <= radius_m**2) & down[..., None]
    swept = torch.cummax(hit.to(torch.float32), dim=1).values  # once swept, it stays wiped
    return 1.0 - (swept * weights).sum(-1) / weights.sum()
