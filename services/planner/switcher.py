"""VLM switcher (paper Eqs. 14-15): w_D mixes the pixel and the VLM-assisted cost."""

from __future__ import annotations

import torch

W_D_VALUES = (0.0, 0.5, 1.0)  # Eq. 14: the answers φD may give


def normalise_over_candidates(cost: torch.Tensor) -> torch.Tensor:
    """Min-max normalisation of one cost over the N candidates → [0, 1] (0 = best candidate).

    C_P is a sum of frame norms and C_VLM a sum of pixel distances: their scales differ by orders
    of magnitude, so Eq. 15 would let one of them decide alone. Ranking is all the argmin needs,
    so each cost is mapped affinely onto [0, 1] across the candidates of this step (this keeps
    the order within each cost and makes a unit of one cost worth a unit of the other); a cost
    that is the same for every candidate carries no preference and becomes all zeros.
    """
    lo, hi = cost.min(), cost.max()
    span = hi - lo
    if not torch.isfinite(span) or span <= 0:
        return torch.zeros_like(cost)
    return (cost - lo) / span


def switch_costs(
    pixel: torch.Tensor | None, vlm: torch.Tensor | None, w_d: float
) -> tuple[torch.Tensor, float]:
    """Eq. 15: C = w_D·C_P + (1 − w_D)·C_VLM on the normalised costs → ([N], the w_D used).

    A missing cost (no goal image → no C_P; no boxes → no C_VLM) forces w_D to the other one.
    """
    if pixel is None and vlm is None:
        raise ValueError("the switcher needs at least one cost")
    if pixel is None:
        w_d = 0.0
    elif vlm is None:
        w_d = 1.0
    p = normalise_over_candidates(pixel) if pixel is not None else 0.0
    v = normalise_over_candidates(vlm) if vlm is not None else 0.0
    out = w_d * p + (1.0 - w_d) * v
    assert isinstance(out, torch.Tensor)
    return out, w_d
