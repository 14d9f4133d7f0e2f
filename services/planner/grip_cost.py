"""A gripper term for Eq. 12 (``PLANNER_W_GRIP``; docs/planner.md, "vlmpc-rs and the gripper").

Eq. 12 measures where the end effector and the objects go, never whether the fingers are open or
closed. Where candidates differ in their gripper command (``vlmpc-rs`` draws it 50/50 per
sequence) no cost ranks a grasp above a pass-by, so a random sampler never holds anything. The
term is what a VLM judging O_t knows about the fingers: at what a pick takes, close; carrying
what a place moves and not yet over where it goes, keep closed; over it, open; a wipe's tool is
held. It is judged once, on O_t, for every candidate alike, and only where the command is a
choice: where all candidates share one (VLMPC's ``hold`` sampling) it would shift every cost by
the same amount, so it is left out and VLMPC's costs are the paper's.
"""

from __future__ import annotations

import numpy as np
import torch

from services.planner.conditional_sampling import GRIPPER

REACH_XY_M = 0.03  # fingertips this close (horizontally) to the sub-goal's centre are at it
REACH_Z_M = 0.02  # ... and at most this far above its surface


def at(ee_m: np.ndarray, goal_m: np.ndarray, z_tol: float | None = REACH_Z_M) -> bool:
    """Whether the fingertips ``ee_m`` are at ``goal_m`` (a surface point); ``z_tol`` None:
    horizontally only (over it)."""
    ee, goal = np.asarray(ee_m, np.float64), np.asarray(goal_m, np.float64)
    near = float(np.hypot(*(ee[:2] - goal[:2]))) < REACH_XY_M
    return near and (z_tol is None or float(ee[2] - goal[2]) < z_tol)


def wanted(verb: str | None, ee_m: np.ndarray, goal_m: np.ndarray, holding: bool) -> int | None:
    """g* for the sub-task ``verb`` (1 closed, 0 open); None where the fingers do not matter to
    it (a reach, a press, a push)."""
    if verb == "pick":
        return int(holding or at(ee_m, goal_m))
    if verb == "place":
        return int(holding and not at(ee_m, goal_m, z_tol=None))
    if verb == "wipe":
        return 1
    return None


def is_choice(seq: torch.Tensor) -> bool:
    """Whether candidates ``seq`` [N, T, 7] differ in their gripper command."""
    g = seq[:, 0, GRIPPER] >= 0.5
    return bool(g.any()) and not bool(g.all())


def gripper_cost(seq: torch.Tensor, target: int | None, weight: float) -> torch.Tensor:
    """weight · T · [g^n ≠ g*] → [N] for candidates ``seq`` [N, T, 7] (one gripper command per
    sequence: its first step's); zeros where g* is None. ``weight`` is in Eq. 12's units per
    step (metres in world space), so a wrong command costs as much as being that far off."""
    n, t = seq.shape[0], seq.shape[1]
    if target is None or weight == 0:
        return torch.zeros(n)
    g = (seq[:, 0, GRIPPER] >= 0.5).to(torch.float32)
    return weight * t * (g - float(target)).abs()
