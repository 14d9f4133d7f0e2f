"""Voxel value map and trajectory cost (paper §4.2).

``V(x) = −exp(−‖x − s‖² / 2σ_s²) + Σ_j exp(−‖x − I_j‖² / 2σ_I²)`` (Eq. value map), where an
interference object is a box, not a point: ``‖x − I_j‖`` is the distance from ``x`` to the
object's axis-aligned extent (zero inside it). That distance is separable per axis, so each term
is an outer product of three 1-D profiles and a 100³ map costs a few outer products. Voxels under
the table (plus a clearance) and outside the workspace get ``forbidden_value``. The cost of a
trajectory is ``C_j = Σ_i V(P_i^j)`` (Eq. cost) by trilinear interpolation, and ``T* = argmin C_j``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from services.planner.traj.config import TrajConfig


@dataclass(frozen=True)
class VoxelGrid:
    """Voxel centres ``lo + i (hi − lo) / (n − 1)`` per axis, both ends included."""

    lo: torch.Tensor  # (3,)
    hi: torch.Tensor  # (3,)
    n: int

    @classmethod
    def around(cls, lo: Sequence[float], hi: Sequence[float], n: int, margin_m: float) -> VoxelGrid:
        lo_t = torch.as_tensor(lo, dtype=torch.float32) - margin_m
        hi_t = torch.as_tensor(hi, dtype=torch.float32) + margin_m
        return cls(lo_t, hi_t, n)

    def axes(self) -> list[torch.Tensor]:
        return [
            torch.linspace(float(a), float(b), self.n)
            for a, b in zip(self.lo, self.hi, strict=True)
        ]

    @property
    def voxel_m(self) -> torch.Tensor:
        return (self.hi - self.lo) / (self.n - 1)

    def normalise(self, points: torch.Tensor) -> torch.Tensor:
        """World points → grid_sample coordinates in [−1, 1] (align_corners=True)."""
        return 2.0 * (points.to(torch.float32) - self.lo) / (self.hi - self.lo) - 1.0


@dataclass(frozen=True)
class Scene:
    """What the value map is built from, in the world frame (metres)."""

    goal: np.ndarray  # (3,) the sub-goal point T c(s)
    obstacles_lo: np.ndarray  # (K, 3) interference extents
    obstacles_hi: np.ndarray  # (K, 3)
    table_z: float
    workspace_lo: np.ndarray  # (3,)
    workspace_hi: np.ndarray  # (3,)


@dataclass(frozen=True)
class Separable:
    """``Σ_k w_k · px_k(x) · py_k(y) · pz_k(z)``: K rank-one terms over the grid's axes."""

    w: torch.Tensor  # (K,)
    px: torch.Tensor  # (K, n)
    py: torch.Tensor
    pz: torch.Tensor

    def dense(self) -> torch.Tensor:
        """One (n, K) @ (K, n²) product: no (K, n, n, n) intermediate."""
        k, n = self.px.shape
        yz = (self.py[:, :, None] * self.pz[:, None, :]).reshape(k, n * n)
        return ((self.w[:, None] * self.px).T @ yz).reshape(n, n, n)

    @staticmethod
    def cat(terms: list[Separable]) -> Separable:
        fields = ("w", "px", "py", "pz")
        return Separable(*(torch.cat([getattr(t, f) for t in terms]) for f in fields))


def _box_profile(
    axis: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor, sigma: float
) -> torch.Tensor:
    """exp(−d²/2σ²) per axis, d = distance of each coordinate to [lo, hi]: (K, n)."""
    d = (lo[:, None] - axis[None, :]).clamp_min(0) + (axis[None, :] - hi[:, None]).clamp_min(0)
    return torch.exp(-(d**2) / (2 * sigma**2))


def gaussian_attraction(grid: VoxelGrid, goal: torch.Tensor, cfg: TrajConfig) -> Separable:
    """−exp(−‖x − s‖² / 2σ_s²): the paper's sub-goal term, separable per axis."""
    px, py, pz = (_box_profile(a, g[None], g[None], cfg.sigma_s_m) for a, g in
                  zip(grid.axes(), goal, strict=True))  # fmt: skip
    return Separable(torch.tensor([-1.0]), px, py, pz)


def linear_attraction(grid: VoxelGrid, goal: torch.Tensor, cfg: TrajConfig) -> torch.Tensor:
    """Authors' release: distance to the goal mapped linearly onto ``linear_range``."""
    ax, ay, az = grid.axes()
    d2 = (
        ((ax - goal[0]) ** 2)[:, None, None]
        + ((ay - goal[1]) ** 2)[None, :, None]
        + ((az - goal[2]) ** 2)[None, None, :]
    )
    d_max = float((grid.hi - grid.lo).norm())
    v0, v1 = cfg.linear_range
    return v0 + (v1 - v0) * d2.sqrt() / d_max


ATTRACTIONS: dict[str, Callable[[VoxelGrid, torch.Tensor, TrajConfig], Separable | torch.Tensor]]
ATTRACTIONS = {"gaussian": gaussian_attraction, "linear": linear_attraction}


def interference_term(grid: VoxelGrid, scene: Scene, cfg: TrajConfig) -> Separable:
    """Σ_j w · exp(−dist(x, I_j)² / 2σ_I²) over the objects' extents (separable per axis)."""
    lo = torch.as_tensor(scene.obstacles_lo, dtype=torch.float32).reshape(-1, 3)
    hi = torch.as_tensor(scene.obstacles_hi, dtype=torch.float32).reshape(-1, 3)
    px, py, pz = (
        _box_profile(a, lo[:, i], hi[:, i], cfg.sigma_i_m) for i, a in enumerate(grid.axes())
    )
    return Separable(torch.full((len(lo),), cfg.interference_weight), px, py, pz)


def forbidden_slices(grid: VoxelGrid, scene: Scene, cfg: TrajConfig) -> list[torch.Tensor]:
    """Per axis, the voxel slices under the table (+ clearance) or outside the workspace.

    A voxel is forbidden when its centre lies more than one voxel beyond a bound, so that
    trilinear lookups inside the bounds never blend in a forbidden neighbour (a sweep along the
    table at 1 cm must not pay for the table under it); points beyond it pay in proportion.
    """
    d = grid.voxel_m
    lo = torch.as_tensor(scene.workspace_lo, dtype=torch.float32).clone()
    hi = torch.as_tensor(scene.workspace_hi, dtype=torch.float32)
    lo[2] = max(float(lo[2]), scene.table_z + cfg.table_clearance_m)
    return [(a < lo[i] - d[i]) | (a > hi[i] + d[i]) for i, a in enumerate(grid.axes())]


def forbidden_mask(grid: VoxelGrid, scene: Scene, cfg: TrajConfig) -> torch.Tensor:
    """True where V is ``forbidden_value``: (n, n, n) bool."""
    fx, fy, fz = forbidden_slices(grid, scene, cfg)
    return fx[:, None, None] | fy[None, :, None] | fz[None, None, :]


def value_map(grid: VoxelGrid, scene: Scene, cfg: TrajConfig) -> torch.Tensor:
    """The voxel value map V: (n, n, n), indexed [ix, iy, iz]."""
    goal = torch.as_tensor(scene.goal, dtype=torch.float32)
    att = ATTRACTIONS[cfg.attraction](grid, goal, cfg)
    obstacles = interference_term(grid, scene, cfg)
    if isinstance(att, Separable):  # sub-goal and obstacles in one product
        v = Separable.cat([att, obstacles]).dense()
    else:
        v = att + obstacles.dense() if len(obstacles.w) else att
    fx, fy, fz = forbidden_slices(grid, scene, cfg)
    v[fx], v[:, fy], v[:, :, fz] = cfg.forbidden_value, cfg.forbidden_value, cfg.forbidden_value
    return v


def sample_map(
    v: torch.Tensor, grid: VoxelGrid, points: torch.Tensor, outside: float
) -> torch.Tensor:
    """Trilinear V at points (..., 3); points outside the grid get ``outside``."""
    shape = points.shape[:-1]
    g = grid.normalise(points.reshape(-1, 3))
    # grid_sample's (x, y, z) index (W, H, D); V is stored [ix, iy, iz] = (D, H, W)
    vals = F.grid_sample(
        v[None, None], g.flip(-1)[None, None, None], mode="bilinear", align_corners=True
    ).reshape(-1)
    vals = torch.where((g.abs() > 1.0 + 1e-6).any(dim=-1), torch.tensor(outside), vals)
    return vals.reshape(shape)


def trajectory_costs(
    v: torch.Tensor, grid: VoxelGrid, trajs: torch.Tensor, outside: float
) -> torch.Tensor:
    """``C_j = Σ_i V(P_i^j)`` for trajectories (J, N_T, 3) → (J,)."""
    return sample_map(v, grid, trajs, outside).sum(dim=-1)
