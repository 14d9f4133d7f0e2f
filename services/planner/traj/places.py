"""Where things go: named areas of a flat destination, the way off the table, sweep paths."""

from __future__ import annotations

import numpy as np

from services.planner.traj.grounding import GroundedObject

OFF_TABLE = "off_table"
PUSH_OVERSHOOT_M = 0.05  # off-table pushes end this far past the edge
MIN_TOOL_HALF_M = 0.025  # a half-seen tool would make the sweep needlessly dense


def region_point(d: GroundedObject, region: str) -> np.ndarray:
    """A named area of a flat destination ("board:top_left"), in the world frame.

    Areas are named as seen in the image of the sim's camera, which faces the robot from the
    far side of the table: "top" = the robot's side (−x), "left" = the robot's right (−y).
    """
    fx, fy = REGIONS[region]
    lo, hi = d.lo[:2], d.hi[:2]
    return np.asarray(lo + (hi - lo) * np.array([fx, fy]))


REGION_FRACTION = 0.18  # area points this far in from the board's edges (fraction of its side)
_LO, _MID, _HI = REGION_FRACTION, 0.5, 1.0 - REGION_FRACTION
REGIONS: dict[str, tuple[float, float]] = {
    "center": (_MID, _MID),
    "top": (_LO, _MID),
    "bottom": (_HI, _MID),
    "left": (_MID, _LO),
    "right": (_MID, _HI),
    "top_left": (_LO, _LO),
    "top_right": (_LO, _HI),
    "bottom_left": (_HI, _LO),
    "bottom_right": (_HI, _HI),
}


def off_table_goal(
    o: GroundedObject, table_lo: np.ndarray, table_hi: np.ndarray, avoid: list[GroundedObject]
) -> np.ndarray:
    """Past the nearest reachable table edge whose push corridor is clear of interference."""
    p = o.center[:2]
    r = float(np.max(o.half_extent[:2]))
    edges = np.array(
        [
            [p[0], table_hi[1] + r + PUSH_OVERSHOOT_M],
            [p[0], table_lo[1] - r - PUSH_OVERSHOOT_M],
        ]
    )  # (E, 2): the side edges (the near one is under the robot, the far one out of reach)
    dist = np.linalg.norm(edges - p, axis=1)
    penalty = np.zeros(len(edges))
    for a in avoid:  # how close each push line passes to each interference object
        q = a.center[:2]
        u = (edges - p) / dist[:, None]
        along = ((q - p) * u).sum(1)
        t = np.clip(along, 0.0, dist)
        gap = np.linalg.norm(p + t[:, None] * u - q, axis=1) - float(np.max(a.half_extent[:2]))
        penalty += np.where((gap < r + 0.05) & (along > 0), 10.0, 0.0)  # ahead and near
    return np.asarray(edges[int(np.argmin(dist + penalty))])


def sweep_points(s: GroundedObject, tool_half: np.ndarray) -> np.ndarray:
    """Passes along y across the surface, spaced by the tool's length along x: (2·passes, 2)."""
    tool_half = np.maximum(np.asarray(tool_half, float), MIN_TOOL_HALF_M)  # a half-seen tool
    span_x = float(s.hi[0] - s.lo[0])
    passes = max(1, int(np.ceil(span_x / (1.8 * float(tool_half[0])) - 1e-6)))
    xs = (
        np.linspace(s.lo[0] + tool_half[0] * 0.9, s.hi[0] - tool_half[0] * 0.9, passes)
        if passes > 1
        else np.array([s.center[0]])
    )
    reach = float(tool_half[1]) + 0.015
    y0, y1 = float(s.lo[1]) - reach, float(s.hi[1]) + reach
    ys = np.array([[y0, y1] if i % 2 == 0 else [y1, y0] for i in range(passes)])
    return np.stack([np.repeat(xs, 2), ys.reshape(-1)], axis=1)
