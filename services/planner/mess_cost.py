"""What is left of a mess in the predicted frames (``PLANNER_W_WIPE``; docs/planner.md).

Eq. 12 measures distances only. For a wipe the sub-goal (the spill) does not move, so
Σ_τ ‖e_τ − s_τ‖ rewards holding the towel over the spill's centre, not sweeping it: true
progress is the area wiped. The spill's own colour inside its box on O_t is what a camera sees
of it; where it is gone from a predicted frame, the towel has covered or wiped it.
"""

from __future__ import annotations

import torch

from services.planner.tracker import Colour, colour_mass

GROW_PX = 1.0  # the box on O_t, grown by this: a spill's edge pixels are mixed with the table


def remaining(
    o_t: torch.Tensor, frames: torch.Tensor, box: torch.Tensor, colour: Colour
) -> torch.Tensor:
    """Fraction of the mess's colour mass on O_t still inside its box in each frame → [N, T].

    ``o_t`` [H, W, 3] and ``frames`` [N, T, H, W, 3] uint8, ``box`` [4] in their pixels. 1 where
    O_t shows none of the colour (nothing to measure: no preference)."""
    h, w = o_t.shape[:2]
    x1, y1, x2, y2 = box.tolist()
    u0, u1 = int(max(0, x1 - GROW_PX)), int(min(w, x2 + GROW_PX + 1))
    v0, v1 = int(max(0, y1 - GROW_PX)), int(min(h, y2 + GROW_PX + 1))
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
