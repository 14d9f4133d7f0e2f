"""Interference grown by the hand, the fingers and the held object; the planner routes around."""

from __future__ import annotations

import numpy as np

from services.planner.traj.clearance import (
    FINGERS_BELOW_M,
    FINGERS_HALF_M,
    HAND_ABOVE_M,
    HAND_HALF_M,
    Held,
    clear_of_goal,
    grown,
)
from services.planner.traj.config import TrajConfig
from services.planner.traj.plan import plan_trajectory

VASE_LO, VASE_HI = np.array([[0.52, -0.03, 0.0]]), np.array([[0.58, 0.03, 0.22]])


def _inside(pts: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    return bool(np.any(np.all((pts[:, None] > lo[None]) & (pts[:, None] < hi[None]), axis=2)))


def test_a_tall_object_grows_by_each_part_cut_where_it_would_touch() -> None:
    lo, hi = grown(VASE_LO, VASE_HI)
    assert lo.shape == hi.shape == (2, 3)
    hand, fingers = 0, 1
    assert np.allclose(hi[hand, :2], VASE_HI[0, :2] + HAND_HALF_M)
    assert hi[hand, 2] == VASE_HI[0, 2] - HAND_ABOVE_M  # the hand's underside is above the tips
    assert np.allclose(lo[fingers, :2], VASE_LO[0, :2] - FINGERS_HALF_M)
    assert hi[fingers, 2] == VASE_HI[0, 2] + FINGERS_BELOW_M
    lo3, hi3 = grown(VASE_LO, VASE_HI, Held(np.array([0.02, 0.02, 0.02]), 0.04))
    assert lo3.shape == (3, 3) and hi3[2, 2] == VASE_HI[0, 2] + 0.04  # the held cube hangs


def test_a_flat_object_keeps_only_the_fingers_box() -> None:
    lo, hi = grown(np.array([[0.4, -0.05, 0.0]]), np.array([[0.5, 0.05, 0.002]]))
    assert lo.shape == (1, 3) and hi[0, 2] == 0.002 + FINGERS_BELOW_M


def test_the_search_clears_what_the_straight_segment_runs_into() -> None:
    cfg = TrajConfig(n_trajectories=256, n_points=50, voxels=64)
    p0, p1 = np.array([0.4, 0.0, 0.19]), np.array([0.7, 0.0, 0.15])
    lo, hi = grown(VASE_LO, VASE_HI)
    straight = np.linspace(p0, p1, 50)
    assert _inside(straight, lo, hi)
    r = plan_trajectory(p0, p1, lo, hi, cfg, seed=3)
    assert r.best != 0  # not the straight candidate
    assert not _inside(r.best_points, lo, hi)


def test_grown_boxes_give_way_to_the_sub_goal_on_their_cheapest_side() -> None:
    lo, hi = grown(VASE_LO, VASE_HI)  # hand box reaches y 0.14, up to z 0.184
    goal = np.array([0.55, 0.16, 0.14])  # 2 cm beyond it in y, below its top
    clo, chi = clear_of_goal(lo, hi, goal, 0.06)
    assert chi[0, 1] == goal[1] - 0.06  # pulled back along y (cheaper than lowering its top)
    assert chi[0, 2] == hi[0, 2] and np.array_equal(clo[0], lo[0])
    far = np.array([0.9, 0.4, 0.3])
    assert np.array_equal(clear_of_goal(lo, hi, far, 0.06)[1], hi)  # far goals change nothing
