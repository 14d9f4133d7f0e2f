"""Interference objects grown by what the end-effector point takes with it (a departure from §4.2).

The paper's value map scores the end-effector *point*: an object costs only where the point
comes near it. The hand is not a point. Tool down, with the fingers along the world y axis, the
Panda's hand and wrist reach ±11 cm along y and ±4.5 cm along x from the fingertip point, from
3.6 cm above it upward; the fingers ±7 cm along y, from 1.1 cm below it; a held object hangs
below the fingertips by what was measured when it was picked. So a tall object is in the way of
the end-effector point wherever one of these parts would overlap it: each object becomes up to
three boxes (the Minkowski sum of its extent with each part's footprint, cut at the height below
which that part would touch it), and the value map's interference term is summed over them.
Only the free moves (hover, carry) are planned with the grown boxes: the contact phases (descend,
push, press, sweep, lower, lift) go where the skill puts them, next to what they touch, and a
margin the size of the hand would push them off their line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HAND_HALF_M = np.array([0.045, 0.11])  # hand and wrist around the fingertip point (x, y)
HAND_ABOVE_M = 0.036  # the hand's underside above the fingertip point
FINGERS_HALF_M = np.array([0.015, 0.07])  # the open fingers (x, y)
FINGERS_BELOW_M = 0.011  # the fingertips' lowest point below the fingertip point
TRANSIT_PHASES = frozenset({"hover", "carry"})


def box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance (..., M) of points (..., D) from M axis-aligned boxes (M, D) (0 inside)."""
    gap = np.maximum(np.maximum(lo - p[..., None, :], p[..., None, :] - hi), 0.0)
    dist: np.ndarray = np.linalg.norm(gap, axis=-1)
    return dist


@dataclass(frozen=True)
class Held:
    """What the closed hand carries: its half extent and how far its bottom hangs below the
    fingertip point (the skills' ``tool_half_m`` and ``hang_m``)."""

    half_m: np.ndarray  # (3,)
    hang_m: float


def grown(
    lo: np.ndarray, hi: np.ndarray, held: Held | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Objects' extents (K, 3) → the end-effector point's keep-out boxes (≤ 3K, 3)."""
    lo, hi = np.asarray(lo, float).reshape(-1, 3), np.asarray(hi, float).reshape(-1, 3)
    parts = [(HAND_HALF_M, -HAND_ABOVE_M), (FINGERS_HALF_M, FINGERS_BELOW_M)]
    if held is not None:
        parts.append((np.asarray(held.half_m, float)[:2], float(held.hang_m)))
    out_lo, out_hi = [], []
    for half, below in parts:
        top = hi[:, 2] + below  # the point lower than this puts the part into the object
        keep = top > lo[:, 2]
        glo = np.column_stack([lo[:, :2] - half, lo[:, 2]])[keep]
        ghi = np.column_stack([hi[:, :2] + half, top])[keep]
        out_lo.append(glo)
        out_hi.append(ghi)
    return np.concatenate(out_lo).reshape(-1, 3), np.concatenate(out_hi).reshape(-1, 3)


def clear_of_goal(
    lo: np.ndarray, hi: np.ndarray, goal: np.ndarray, margin_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Grown boxes pulled back to ``margin_m`` from the sub-goal, each on its cheapest side.

    A grown box's tail must not cover the sub-goal itself: the hand has to get there (the skill
    put the goal where the fingers work), and with a fixed number of points per candidate a
    costly neighbourhood of the goal is cheapest when the candidate is long — the loitering
    that ΣV rewards. Boxes that cannot give way on any side keep their extent."""
    lo, hi = np.array(lo, float).reshape(-1, 3), np.array(hi, float).reshape(-1, 3)
    g = np.asarray(goal, float)
    dist = box_distance(g, lo, hi)
    for k in range(len(lo)):
        if float(dist[k]) >= margin_m:
            continue
        # moving the face toward the goal on axis a, from below (lo) or from above (hi)
        need_lo = g + margin_m - lo[k]  # lo' = g + margin (box beyond the goal)
        need_hi = hi[k] - (g - margin_m)  # hi' = g − margin (box before the goal)
        cost = np.concatenate([need_lo, need_hi])
        ok = np.concatenate([g + margin_m < hi[k], g - margin_m > lo[k]])
        if not ok.any():
            continue
        j = int(np.argmin(np.where(ok, cost, np.inf)))
        a = j % 3
        if j < 3:
            lo[k, a] = g[a] + margin_m
        else:
            hi[k, a] = g[a] - margin_m
    return lo, hi
