"""VLM-assisted cost (paper Eqs. 12-13) from box centres tracked through the predicted frames."""

from __future__ import annotations

import math

import torch


def vlm_cost(
    ee: torch.Tensor,
    subgoal: torch.Tensor,
    interference: torch.Tensor | None = None,
    interference_weight: float = 1.0,
    interference_radius_px: float = math.inf,
) -> torch.Tensor:
    """Eq. 12: C_VLM^n = Σ_τ (‖c(e^n_τ) − c(s^n_τ)‖₂ − Σ_j ‖c(e^n_τ) − c(I^n_{j,τ})‖₂) → [N].

    ``ee`` and ``subgoal`` are centres [N, T, 2] (pixels), ``interference`` [N, T, J, 2] with any
    J ≥ 0 (several interference objects are summed over j). Each interference distance is counted
    only up to ``interference_radius_px``: the paper's unbounded term would reward running away
    from every object rather than keeping clear of it (``inf`` gives the paper's literal form).
    """
    attract = torch.linalg.vector_norm(ee - subgoal, dim=-1)
    cost = attract
    if interference is not None and interference.shape[2] > 0:
        d = torch.linalg.vector_norm(ee[:, :, None] - interference, dim=-1)
        cost = cost - interference_weight * d.clamp(max=interference_radius_px).sum(dim=2)
    out: torch.Tensor = cost.sum(dim=1)  # Eq. 13: one cost per candidate
    return out
