"""The pushed object's own path: straight to its goal, or through one via point around the others.

A push moves the object and the closed fingers behind it along a line; the hand's trajectory
search cannot bend that line (a bend loses the object), so the line itself is chosen here. The
others enter as their extents grown by what sweeps past them — the pushed object's half
diagonal, or the fingers' where they come down behind it — plus a margin (the grown obstacles
of §4.2's value map, applied to the object instead of the hand). The straight push is kept when
it is clear; otherwise the shortest clear two-leg route; when no route is clear, the straight one.
"""

from __future__ import annotations

import numpy as np

from services.planner.traj.clearance import box_distance

CLEAR_MARGIN_M = 0.008  # beyond touching: a pushed block turns a little and drifts off its line
MIN_LEG_M = 0.06  # shorter legs cannot be steered: the push stops within 2 cm, a block slides
MAX_DETOUR = 1.6  # a route at most this much longer than the straight push
VIA_STEP_M = 0.02  # via candidates on this grid over the table
VIA_INSET_M = 0.05  # ... this far inside its edges
SAMPLE_M = 0.01  # clearance checked this often along a leg


def _leg_points(a: np.ndarray, b: np.ndarray, behind_m: float) -> np.ndarray:
    """Points (V, S, 2) along legs a → b (V, 2 each), from ``behind_m`` behind ``a`` (where the
    fingers come down) to ``b``."""
    d = b - a
    length = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / np.maximum(length, 1e-9)
    start = a - u * behind_m
    n = int(np.ceil((float(length.max()) + behind_m) / SAMPLE_M)) + 1
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    pts: np.ndarray = start[:, None, :] + t * (b - start)[:, None, :]
    return pts


def shortfall(
    pts: np.ndarray, lo: np.ndarray, hi: np.ndarray, need_m: float | np.ndarray
) -> np.ndarray:
    """How far (V,) the points (V, S, 2) run into the obstacles grown by ``need_m`` (a scalar or
    one per obstacle, (M,)), summed."""
    if lo.shape[0] == 0:
        return np.zeros(pts.shape[0])
    short: np.ndarray = np.maximum(need_m - box_distance(pts, lo, hi), 0.0).sum(axis=(1, 2))
    return short


def push_route(
    start: np.ndarray,
    goal: np.ndarray,
    half_xy: np.ndarray,
    behind_m: float,
    others_lo: np.ndarray,
    others_hi: np.ndarray,
    table_lo: np.ndarray,
    table_hi: np.ndarray,
) -> list[np.ndarray]:
    """The object's route from ``start`` to ``goal`` (x, y): ``[goal]`` or ``[via, goal]``.

    ``half_xy``: the pushed object's half extent; ``behind_m``: how far behind its centre the
    fingers come down; ``others_*``: (M, 2) extents of everything else standing on the table."""
    lo, hi = others_lo.reshape(-1, 2), others_hi.reshape(-1, 2)
    # what the object already stands closer to than that only has to come no closer
    need = np.minimum(float(np.linalg.norm(half_xy)) + CLEAR_MARGIN_M, box_distance(start, lo, hi))
    if shortfall(_leg_points(start[None], goal[None], behind_m), lo, hi, need)[0] == 0.0:
        return [goal]
    g = [np.arange(a + VIA_INSET_M, b - VIA_INSET_M + 1e-9, VIA_STEP_M)
         for a, b in zip(table_lo, table_hi, strict=True)]  # fmt: skip
    via = np.stack(np.meshgrid(*g, indexing="ij"), axis=-1).reshape(-1, 2)
    first, second = np.linalg.norm(via - start, axis=1), np.linalg.norm(goal - via, axis=1)
    straight = float(np.linalg.norm(goal - start))
    # legs long enough to steer along, and a detour, not a tour of the table
    keep = (np.minimum(first, second) >= MIN_LEG_M) & (first + second <= MAX_DETOUR * straight)
    via, length = via[keep], (first + second)[keep]
    n = via.shape[0]
    if n == 0:
        return [goal]  # too short a push to go round anything
    bad = shortfall(_leg_points(np.repeat(start[None], n, 0), via, behind_m), lo, hi, need)
    bad += shortfall(_leg_points(via, np.repeat(goal[None], n, 0), behind_m), lo, hi, need)
    clear = np.flatnonzero(bad == 0.0)
    if clear.size == 0:
        return [goal]  # no clear detour: straight, as without a route
    return [via[clear[np.argmin(length[clear])]], goal]
