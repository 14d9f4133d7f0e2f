"""The compact per-step decision record every planner puts in its trace (``trace["decision"]``).

It lets a claim about selection be checked from saved results alone: which candidate was
chosen, whether it was the planner's own baseline candidate (VLMPC: the sampling mean μ_t,
candidate 0; Traj-VLMPC: the straight segment, candidate 0), how many candidates there were, and
min / median / max of each cost term over the candidates.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np


def spread(values: Any) -> list[float] | None:
    """[min, median, max] of one cost term over the candidates (4 significant digits)."""
    if values is None:
        return None
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return None
    return [float(f"{x:.4g}") for x in (v.min(), np.median(v), v.max())]


def decision_record(
    chosen: int,
    candidates: int,
    baseline: int | None,
    costs: Mapping[str, Any],
    **extra: Any,
) -> dict[str, Any]:
    """``baseline``: the index of the planner's own baseline candidate (``None``: there is none)."""
    return {
        "chosen": int(chosen),
        "candidates": int(candidates),
        "baseline_chosen": None if baseline is None else bool(chosen == baseline),
        "costs": {k: s for k, v in costs.items() if (s := spread(v)) is not None},
        **extra,
    }
