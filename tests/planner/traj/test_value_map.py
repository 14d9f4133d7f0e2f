"""Voxel value map and trajectory cost (paper §4.2)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.planner.traj.config import TrajConfig
from services.planner.traj.gmm import gmm_trajectories
from services.planner.traj.value_map import (
    Scene,
    VoxelGrid,
    sample_map,
    trajectory_costs,
    value_map,
)

WS_LO, WS_HI = np.array([0.2, -0.4, 0.0]), np.array([0.8, 0.4, 0.5])
GOAL = np.array([0.7, 0.2, 0.1])
OBST_LO, OBST_HI = np.array([0.48, -0.03, 0.0]), np.array([0.52, 0.03, 0.2])
CFG = TrajConfig(voxels=48, sigma_i_m=0.03, table_clearance_m=0.01)


def make_scene(obstacles: bool = True) -> Scene:
    k = 1 if obstacles else 0
    return Scene(
        goal=GOAL,
        obstacles_lo=OBST_LO[None].repeat(k, 0),
        obstacles_hi=OBST_HI[None].repeat(k, 0),
        table_z=0.0,
        workspace_lo=WS_LO,
        workspace_hi=WS_HI,
    )


def build(cfg: TrajConfig = CFG, obstacles: bool = True) -> tuple[torch.Tensor, VoxelGrid]:
    grid = VoxelGrid.around(WS_LO, WS_HI, cfg.voxels, cfg.margin_m)
    return value_map(grid, make_scene(obstacles), cfg), grid


def at(v: torch.Tensor, grid: VoxelGrid, p: list[float]) -> float:
    return float(sample_map(v, grid, torch.tensor([p]), 99.0)[0])


def test_sign_and_peaks() -> None:
    v, grid = build()
    assert v.shape == (48, 48, 48)
    g = at(v, grid, list(GOAL))
    assert g < -0.9  # the sub-goal is the minimum of the free space, about −1
    free = v < CFG.forbidden_value
    assert g <= float(v[free].min()) + 0.05
    o = at(v, grid, [0.5, 0.0, 0.1])
    assert o > 0.5 * CFG.interference_weight  # positive peak on the interference object
    # the obstacle term falls off with distance from its extent
    assert at(v, grid, [0.5, 0.1, 0.1]) < at(v, grid, [0.5, 0.05, 0.1]) < o
    # the location of the minimum voxel is the goal voxel (within one voxel)
    idx = torch.nonzero(v == v.min())[0]
    where = grid.lo + idx * grid.voxel_m
    assert torch.allclose(
        where, torch.tensor(GOAL, dtype=torch.float32), atol=float(grid.voxel_m.max())
    )


def test_forbidden_regions() -> None:
    v, grid = build()
    dz = float(grid.voxel_m[2])
    assert at(v, grid, [0.5, 0.3, -0.03]) == pytest.approx(CFG.forbidden_value)  # under the table
    # just above table + clearance nothing of the table leaks in through the interpolation
    assert at(v, grid, [0.5, 0.3, CFG.table_clearance_m + 0.001]) < 0.0
    assert at(v, grid, [0.5, 0.3, CFG.table_clearance_m - 2.5 * dz]) > 0.5 * CFG.forbidden_value
    dx = float(grid.voxel_m[0])
    assert at(v, grid, [0.8 + 2.5 * dx, 0.0, 0.2]) == pytest.approx(CFG.forbidden_value)  # beyond x
    assert at(v, grid, [0.79, 0.0, 0.2]) < 0.0
    assert at(v, grid, [3.0, 0.0, 0.2]) == 99.0  # off the map: the caller's outside value


def test_trajectory_through_obstacle_costs_more_than_around() -> None:
    v, grid = build()
    t = torch.linspace(0, 1, 50)[:, None]
    start, end = torch.tensor([0.3, 0.0, 0.1]), torch.tensor([0.7, 0.0, 0.1])
    straight = start + t * (end - start)
    bend = torch.tensor([0.5, -0.12, 0.1])  # away from the goal's side
    half = torch.linspace(0, 1, 25)[:, None]
    around = torch.cat([start + half * (bend - start), bend + half * (end - bend)])
    costs = trajectory_costs(v, grid, torch.stack([straight, around]), CFG.forbidden_value)
    assert costs[0] > costs[1] + 1.0
    # without the obstacle the straight line is the cheaper one
    v0, _ = build(obstacles=False)
    costs0 = trajectory_costs(v0, grid, torch.stack([straight, around]), CFG.forbidden_value)
    assert costs0[0] < costs0[1]


def test_argmin_over_gmm_candidates_avoids_the_obstacle() -> None:
    v, grid = build()
    ts = gmm_trajectories(
        torch.tensor([0.3, 0.0, 0.1]),
        torch.tensor([0.7, 0.0, 0.1]),
        n_kernels=2,
        sigma_r=0.08,
        n_trajectories=128,
        n_sub=3,
        n_points=50,
        seed=1,
    )
    costs = trajectory_costs(v, grid, ts.points, CFG.forbidden_value)
    best = ts.points[int(costs.argmin())].to(torch.float32)
    lo, hi = torch.tensor(OBST_LO, dtype=torch.float32), torch.tensor(OBST_HI, dtype=torch.float32)
    inside = ((best > lo - 0.01) & (best < hi + 0.01)).all(dim=-1)
    assert not inside.any()
    assert float(costs[0]) > float(costs.min())  # the straight candidate 0 is not chosen


def test_trilinear_matches_the_voxels_and_is_linear_between() -> None:
    cfg = TrajConfig(voxels=16, attraction="linear", interference_weight=0, forbidden_value=0.0)
    v, grid = build(cfg, obstacles=False)
    i, j, k = 5, 7, 9
    p = grid.lo + torch.tensor([i, j, k]) * grid.voxel_m
    assert abs(at(v, grid, p.tolist()) - float(v[i, j, k])) < 1e-5
    q = p + torch.tensor([0.5, 0.0, 0.0]) * grid.voxel_m
    assert abs(at(v, grid, q.tolist()) - 0.5 * float(v[i, j, k] + v[i + 1, j, k])) < 1e-5


def test_linear_attraction_grows_with_distance() -> None:
    cfg = TrajConfig(voxels=32, attraction="linear")
    v, grid = build(cfg, obstacles=False)
    near, far = at(v, grid, [0.68, 0.2, 0.1]), at(v, grid, [0.3, -0.3, 0.3])
    lo_v, hi_v = cfg.linear_range
    assert lo_v <= near < far <= hi_v
    assert near < lo_v + 0.3
