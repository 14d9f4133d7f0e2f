"""Hyperparameters of Traj-VLMPC (paper §4), one object, paper/authors' values where they exist.

Read from the environment with the prefix ``PLANNER_TRAJ_`` (``PLANNER_TRAJ_N_TRAJECTORIES=256``);
tests and benchmarks build it directly (``TrajConfig(n_trajectories=256)``).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

Attraction = Literal["gaussian", "linear"]


class TrajConfig(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PLANNER_TRAJ_", extra="forbid")

    # --- §4.1 GMM trajectory sampling -------------------------------------------------------
    n_kernels: int = Field(default=2, ge=1, le=32, description="M kernels (authors: 2)")
    sigma_r_m: float = Field(
        default=0.05, gt=0, le=0.5, description="σ_r, isotropic kernel std (m), before scaling"
    )
    sigma_r_per_m: float = Field(
        default=0.25,
        ge=0,
        le=2,
        description="extra σ_r per metre of segment length, so long moves explore wider",
    )
    sigma_r_max_frac: float = Field(
        default=0.35, gt=0, le=2, description="σ_r at most this fraction of the segment length"
    )
    vertical_sigma_scale: float = Field(
        default=0.15, gt=0, le=1, description="σ_r factor for the straight up/down phases"
    )
    n_trajectories: int = Field(default=64, ge=1, le=4096, description="J candidates")
    n_sub: int = Field(
        default=1, ge=1, le=32, description="N_sub sampled points per candidate (authors: 1)"
    )
    n_points: int = Field(default=50, ge=4, le=1000, description="N_T points per candidate")
    refine_passes: int = Field(
        default=1, ge=0, le=4, description="narrower passes around T* (the authors sample twice)"
    )
    refine_shrink: float = Field(default=0.3, gt=0, le=1, description="σ_r factor per pass")
    include_straight: bool = Field(
        default=True, description="candidate 0 is the straight segment (an addition to the paper)"
    )
    contact_search: bool = Field(
        default=False,
        description="sample the contact phases (push, draw back) too; off: their straight line "
        "(a departure from the paper, docs/traj_vlmpc.md)",
    )

    # --- §4.2 voxel value map ----------------------------------------------------------------
    voxels: int = Field(default=64, ge=8, le=256, description="voxels per axis of the map")
    attraction: Attraction = Field(
        default="gaussian",
        description="'gaussian' = paper Eq. (value map); 'linear' = authors' release",
    )
    sigma_s_m: float = Field(default=0.25, gt=0, le=2, description="σ_s of the sub-goal (m)")
    sigma_i_m: float = Field(
        default=0.03, gt=0, le=1, description="σ_I of interference objects (m), beyond extent"
    )
    interference_weight: float = Field(default=4.0, ge=0, description="peak of each obstacle")
    linear_range: tuple[float, float] = Field(
        default=(-3.0, 3.0), description="linear attraction: value at goal and at the far corner"
    )
    length_weight: float = Field(
        default=1.0,
        ge=0,
        description="added cost per metre of path per point (0 = the paper's C_j exactly); "
        "without it ΣV rewards loitering near the sub-goal",
    )
    forbidden_value: float = Field(
        default=10.0, ge=0, description="value of voxels under the table or outside the workspace"
    )
    table_clearance_m: float = Field(
        default=0.01, ge=0, description="points below table + clearance are forbidden"
    )
    margin_m: float = Field(default=0.05, ge=0, description="map padding around the workspace")
    workspace_lo_m: tuple[float, float, float] = Field(
        default=(0.25, -0.45, 0.005), description="end-effector workspace (the sim's limits)"
    )
    workspace_hi_m: tuple[float, float, float] = (0.85, 0.45, 0.45)
    table_z_m: float = Field(default=0.0, description="table top height")
    table_lo_m: tuple[float, float] = Field(default=(0.15, -0.35), description="table top x, y")
    table_hi_m: tuple[float, float] = (0.85, 0.35)

    # --- execution ---------------------------------------------------------------------------
    replan_every: int = Field(
        default=4, ge=1, le=100, description="actions executed per plan (1/f in steps)"
    )
    step_m: float = Field(
        default=0.03, gt=0, le=0.2, description="translation per action (capped by the sim)"
    )
    arrive_tol_m: float = Field(default=0.012, gt=0, description="sub-goal arrival distance")
    approach_height_m: float = Field(
        default=0.10, ge=0, description="hover height above a grasp/place/press target"
    )
    max_plans_per_phase: int = Field(
        default=12, ge=1, description="re-plans before a sub-goal is given up and the next taken"
    )
    max_retries: int = Field(default=2, ge=0, description="retries of a sub-task that failed")
    trace_picture: bool = Field(default=True, description="value-map picture in every trace")
    seed: int = Field(default=0, description="base seed; each re-plan uses seed + step")


DEFAULT_CONFIG = TrajConfig()
