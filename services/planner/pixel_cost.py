"""Pixel distance cost (paper Eqs. 8-9), batched over the N×T predicted frames."""

from __future__ import annotations

import torch


def pixel_cost(frames: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """Eq. 8: C_P^n = Σ_τ ‖Ô^n_τ − G‖₂ ; Eq. 9: the N of them → [N].

    ``frames`` [N, T, H, W, 3] and ``goal`` [H, W, 3], uint8 or float; both are scaled to [0, 1]
    when uint8 so the cost does not depend on the image dtype. The norm is the l2 norm of the
    whole frame difference (pixels × channels), summed over the T steps.
    """
    f = _unit(frames)
    g = _unit(goal)
    diff = (f - g[None, None]).flatten(start_dim=2)
    cost: torch.Tensor = torch.linalg.vector_norm(diff, dim=2).sum(dim=1)
    return cost


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x.to(torch.float32) / 255.0 if x.dtype == torch.uint8 else x.to(torch.float32)
