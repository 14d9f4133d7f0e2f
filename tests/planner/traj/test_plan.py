"""One planning iteration and the prefix of actions it executes."""

from __future__ import annotations

import numpy as np

from services.planner.traj.config import TrajConfig
from services.planner.traj.plan import plan_trajectory, prefix_actions


def test_prefix_hand_checked() -> None:
    pts = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.1, 0.05, 0]])
    a = prefix_actions(pts, 0.04, 3, 1.0)
    assert a.shape == (3, 7)
    assert np.allclose(a[:, :3], [[0.04, 0, 0], [0.04, 0, 0], [0.02, 0.02, 0]], atol=1e-12)
    assert np.all(a[:, 6] == 1.0) and np.all(a[:, 3:6] == 0)
    # near the end it stops on the end point instead of overshooting
    b = prefix_actions(pts, 0.04, 10, 0.0)
    assert len(b) == 4 and np.allclose(b[:, :3].sum(0), pts[-1])
    assert np.linalg.norm(b[:, :3], axis=1).max() <= 0.04 + 1e-12


def test_plan_goes_around_an_obstacle_and_is_seeded() -> None:
    cfg = TrajConfig(n_trajectories=128, voxels=48)
    p0, p1 = np.array([0.35, 0.0, 0.06]), np.array([0.65, 0.0, 0.06])
    lo, hi = np.array([[0.48, -0.03, 0.0]]), np.array([[0.52, 0.03, 0.15]])
    r = plan_trajectory(p0, p1, lo, hi, cfg, seed=2)
    assert r.best == int(np.argmin(r.costs.numpy())) and r.best != 0
    best = r.best_points
    inside = np.all((best > lo[0] - 0.005) & (best < hi[0] + 0.005), axis=1)
    assert not inside.any()
    again = plan_trajectory(p0, p1, lo, hi, cfg, seed=2)
    assert again.best == r.best and np.allclose(again.best_points, best)
    free = plan_trajectory(p0, p1, lo[:0], hi[:0], cfg, seed=2)
    assert free.best == 0  # nothing in the way: the straight segment


def test_length_term_off_reproduces_the_paper_cost() -> None:
    cfg = TrajConfig(n_trajectories=16, voxels=24, length_weight=0.0)
    r = plan_trajectory(np.array([0.4, 0, 0.2]), np.array([0.6, 0, 0.1]), np.zeros((0, 3)),
                        np.zeros((0, 3)), cfg, seed=0)  # fmt: skip
    assert np.allclose(r.costs.numpy(), r.value_costs.numpy())


def test_refinement_pass_never_loses_the_first_best_and_shortens_detours() -> None:
    p0, p1 = np.array([0.35, -0.05, 0.08]), np.array([0.7, 0.05, 0.08])
    lo, hi = np.array([[0.5, -0.03, 0.0]]), np.array([[0.55, 0.03, 0.15]])
    base = TrajConfig(n_trajectories=48, voxels=40, refine_passes=0)
    one = plan_trajectory(p0, p1, lo, hi, base, seed=5)
    two = plan_trajectory(p0, p1, lo, hi, base.model_copy(update={"refine_passes": 1}), seed=5)
    assert two.costs.shape == (96,)
    # the first pass is the same draw; the second pass starts from its best (candidate 48)
    assert np.allclose(two.costs[:48].numpy(), one.costs.numpy())
    assert np.isclose(float(two.costs[48]), float(one.costs[one.best]))
    assert float(two.costs.min()) <= float(one.costs.min())
    ends = two.trajectories.points[48:]
    assert np.allclose(ends[:, 0].numpy(), p0) and np.allclose(ends[:, -1].numpy(), p1)
