"""Which action sequence a VLMPC step executes, given the N candidates and their total cost.

The paper executes the first action of n* = argmin_n C^n (Alg. 1). With a cost that ranks the
candidates only loosely (docs/planner.md, decision benchmark: Spearman ρ ≈ 0.3 against true
progress), the single argmin also executes whatever sampling noise made its predicted future
look best. The other rules here are measured alternatives, named by a spec ``rule[:param]``:

* ``argmin`` — the paper's n*.
* ``elite:k`` — the mean of the k lowest-cost sequences (CEM's elite mean): noise that the cost
  did not select for averages out, noise it did select for stays.
* ``softmin:λ`` — the exp(−C/λ)-weighted mean of all sequences (MPPI), C normalised to [0, 1].
* ``margin:δ`` — n*, unless μ_t (candidate 0) costs within δ of it (normalised units): leave the
  sampling mean only where the prediction says clearly why.

A cost that is the same for every candidate carries no preference: every rule then executes
candidate 0 (μ_t where the sampler includes it). The gripper command, binary, is always n*'s.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from services.planner.conditional_sampling import GRIPPER
from services.planner.switcher import normalise_over_candidates


@dataclass(frozen=True)
class Selection:
    sequence: torch.Tensor  # [T, 7], what is executed (its first action) and warm-starts t+1
    index: int | None  # the candidate executed as is; None for a blend of candidates
    best: int  # n* = argmin of the cost, whatever the rule


Rule = Callable[[torch.Tensor, torch.Tensor, int, float], Selection]
# (seq [N, T, 7], cost [N] normalised to [0, 1], n*, param) → Selection
RULES: dict[str, tuple[Rule, float | None]] = {}  # name → (rule, default param; None: takes none)


def register(name: str, default: float | None = None) -> Callable[[Rule], Rule]:
    def deco(fn: Rule) -> Rule:
        RULES[name] = (fn, default)
        return fn

    return deco


def _blend(seq: torch.Tensor, weights: torch.Tensor, best: int) -> Selection:
    w = weights / weights.sum()
    out = torch.einsum("n,ntd->td", w, seq)
    out[:, GRIPPER] = seq[best, :, GRIPPER]
    return Selection(out, None, best)


@register("argmin")
def _argmin(seq: torch.Tensor, cost: torch.Tensor, best: int, _: float) -> Selection:
    return Selection(seq[best], best, best)


@register("elite", default=8)
def _elite(seq: torch.Tensor, cost: torch.Tensor, best: int, k: float) -> Selection:
    n = max(1, min(int(k), len(cost)))
    idx = torch.argsort(cost, stable=True)[:n]
    weights = torch.zeros(len(cost))
    weights[idx] = 1.0
    return _blend(seq, weights, best)


@register("softmin", default=0.1)
def _softmin(seq: torch.Tensor, cost: torch.Tensor, best: int, lam: float) -> Selection:
    return _blend(seq, torch.exp(-(cost - cost.min()) / max(lam, 1e-6)), best)


@register("margin", default=0.2)
def _margin(seq: torch.Tensor, cost: torch.Tensor, best: int, delta: float) -> Selection:
    pick = 0 if float(cost[0] - cost[best]) <= delta else best
    return Selection(seq[pick], pick, best)


def parse_spec(spec: str) -> tuple[str, float | None]:
    """``rule[:param]`` → (rule, param); ValueError for an unknown rule or a bad parameter."""
    name, _, raw = spec.partition(":")
    if name not in RULES:
        raise ValueError(f"unknown selection rule {name!r}; known: {', '.join(sorted(RULES))}")
    default = RULES[name][1]
    if default is None:
        if raw:
            raise ValueError(f"selection rule {name!r} takes no parameter")
        return name, None
    try:
        param = float(raw) if raw else float(default)
    except ValueError:
        raise ValueError(f"selection {spec!r}: the parameter must be a number") from None
    if not (param > 0 and param < float("inf")):
        raise ValueError(f"selection {spec!r}: the parameter must be positive and finite")
    return name, param


def select(spec: str, seq: torch.Tensor, cost: torch.Tensor) -> Selection:
    """Apply the rule ``spec`` to candidates ``seq`` [N, T, 7] with total cost ``cost`` [N]."""
    name, param = parse_spec(spec)
    c = normalise_over_candidates(cost.to(torch.float32))
    best = int(torch.argmin(c))
    if float(c.max()) <= 0:  # no preference among the candidates
        return Selection(seq[0], 0, best)
    fn = RULES[name][0]
    return fn(seq, c, best, 0.0 if param is None else param)
