"""One Traj-VLMPC planning iteration (no VLM calls): value map → GMM candidates → cost → argmin,
and the chosen trajectory's prefix as 7-D actions within the per-step limits."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from services.planner.traj.config import TrajConfig
from services.planner.traj.gmm import TrajectorySet, gmm_trajectories, refine_trajectories
from services.planner.traj.value_map import Scene, VoxelGrid, trajectory_costs, value_map


@dataclass
class PlanResult:
    trajectories: TrajectorySet
    costs: torch.Tensor  # (J,) C_j (+ the path-length term when configured)
    value_costs: torch.Tensor  # (J,) C_j = Σ_i V(P_i^j) alone
    best: int  # argmin_j C_j
    value: torch.Tensor  # (n, n, n) V
    grid: VoxelGrid
    sigma_r_m: float
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def best_points(self) -> np.ndarray:
        return np.asarray(self.trajectories.points[self.best].numpy())


def make_grid(cfg: TrajConfig) -> VoxelGrid:
    return VoxelGrid.around(cfg.workspace_lo_m, cfg.workspace_hi_m, cfg.voxels, cfg.margin_m)


def plan_trajectory(
    p_init: np.ndarray,
    p_end: np.ndarray,
    obstacles_lo: np.ndarray,
    obstacles_hi: np.ndarray,
    cfg: TrajConfig,
    seed: int,
    grid: VoxelGrid | None = None,
    sigma_scale: float = 1.0,
) -> PlanResult:
    """T*(t_k) = argmin_j C_j over J GMM candidates from ``p_init`` to ``p_end`` (paper §4)."""
    t0 = time.perf_counter()
    grid = grid or make_grid(cfg)
    scene = Scene(
        goal=np.asarray(p_end, float),
        obstacles_lo=np.asarray(obstacles_lo, float).reshape(-1, 3),
        obstacles_hi=np.asarray(obstacles_hi, float).reshape(-1, 3),
        table_z=cfg.table_z_m,
        workspace_lo=np.asarray(cfg.workspace_lo_m),
        workspace_hi=np.asarray(cfg.workspace_hi_m),
    )
    v = value_map(grid, scene, cfg)
    t1 = time.perf_counter()
    length = float(np.linalg.norm(np.asarray(p_end) - np.asarray(p_init)))
    sigma = sigma_scale * min(
        cfg.sigma_r_m + cfg.sigma_r_per_m * length, cfg.sigma_r_max_frac * length + 1e-3
    )
    ts = gmm_trajectories(
        torch.as_tensor(np.asarray(p_init, float)),
        torch.as_tensor(np.asarray(p_end, float)),
        n_kernels=cfg.n_kernels,
        sigma_r=sigma,
        n_trajectories=cfg.n_trajectories,
        n_sub=cfg.n_sub,
        n_points=cfg.n_points,
        seed=seed,
        include_straight=cfg.include_straight,
    )
    t2 = time.perf_counter()
    value_costs, costs = _costs(v, grid, ts, cfg)
    best = int(torch.argmin(costs))  # T* = argmin_j C_j
    for k in range(cfg.refine_passes):  # narrower passes around T*, the map reused
        sigma_k = sigma * cfg.refine_shrink ** (k + 1)
        rs = refine_trajectories(
            ts.points.new_tensor(p_init), ts.points.new_tensor(p_end), ts.samples[best],
            sigma_r=sigma_k, n_trajectories=cfg.n_trajectories, n_points=cfg.n_points,
            seed=seed + 7919 * (k + 1),
        )  # fmt: skip
        rv, rc = _costs(v, grid, rs, cfg)
        ts = TrajectorySet(
            ts.centers, ts.lambdas, torch.cat([ts.samples, rs.samples]),
            torch.cat([ts.points, rs.points]),
        )  # fmt: skip
        value_costs, costs = torch.cat([value_costs, rv]), torch.cat([costs, rc])
        best = int(torch.argmin(costs))
    t3 = time.perf_counter()
    timings = {
        "value_map_ms": 1e3 * (t1 - t0),
        "sampling_ms": 1e3 * (t2 - t1),
        "cost_ms": 1e3 * (t3 - t2),
    }
    return PlanResult(ts, costs, value_costs, best, v, grid, sigma, timings)


def _costs(
    v: torch.Tensor, grid: VoxelGrid, ts: TrajectorySet, cfg: TrajConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """(C_j = Σ_i V(P_i^j), C_j + the path-length term) for every candidate."""
    value_costs = trajectory_costs(v, grid, ts.points, cfg.forbidden_value)  # C_j
    if cfg.length_weight == 0:
        return value_costs, value_costs
    path_m = (ts.points[:, 1:] - ts.points[:, :-1]).norm(dim=-1).sum(dim=-1)
    return value_costs, value_costs + cfg.length_weight * cfg.n_points * path_m.to(
        value_costs.dtype
    )


def prefix_actions(points: np.ndarray, step_m: float, n_actions: int, grip: float) -> np.ndarray:
    """The first ``n_actions`` moves along a trajectory (N_T, 3), ``step_m`` of arc each (the last
    one shorter, landing on the end point): (K ≤ n_actions, 7) end-effector deltas."""
    pts = np.asarray(points, float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(cum[-1])
    k = min(n_actions, max(1, int(np.ceil(total / step_m - 1e-9))))
    s = np.minimum(step_m * np.arange(1, k + 1), total)
    way = np.stack([np.interp(s, cum, pts[:, i]) for i in range(3)], axis=1)  # (K, 3)
    deltas = np.diff(np.concatenate([pts[:1], way]), axis=0)
    out = np.zeros((k, 7))
    out[:, :3] = deltas
    out[:, 6] = grip
    return out
