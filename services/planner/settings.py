"""Settings of the planner service (environment prefix ``PLANNER_``).

Every VLMPC hyperparameter lives here, with the paper's (or its reference's) value as the default
where one is given and a CPU-sized value otherwise (N = 64, T = 5 instead of the paper's 200/20).
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any, Literal, Self

from pydantic import Field, field_validator, model_validator
from pydantic_settings import SettingsConfigDict

from services.common.settings import ServiceSettings
from services.common.sim_api import OWNER_CHARS
from services.planner.selection import parse_spec


class PlannerSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="PLANNER_", extra="ignore")

    port: int = 8000
    instance: str = Field(
        default="",
        pattern=rf"^[{OWNER_CHARS}]{{0,128}}$",
        description="owner name of this planner's sim envs, stable across restarts; "
        "empty: <hostname>:<port>",
    )
    runs_dir: Path = Field(default=Path("runs"), description="episode outputs (trace, GIF)")
    default_method: str = "vlmpc"
    max_episodes: int = Field(default=64, ge=1, description="live episodes kept in memory")
    max_steps: int = Field(default=200, ge=1, description="cap on the task's own step limit")
    predictor_timeout_s: float = Field(default=60.0, gt=0, description="batched prediction")
    gateway_timeout_s: float = Field(default=30.0, gt=0)
    sim_timeout_s: float = Field(default=30.0, gt=0)

    # where episodes live (docs/deploy.md): memory (one process) or redis (every replica)
    state_store: Literal["memory", "redis"] = Field(
        default="memory", description="memory: this process only; redis: shared, at REDIS_URL"
    )
    redis_prefix: str = Field(default="vlmpc:planner:", max_length=64, description="key prefix")
    redis_timeout_s: float = Field(default=5.0, gt=0)
    episode_ttl_s: float = Field(
        default=86400.0,
        ge=0,
        description="redis: an episode untouched this long is dropped (0: never)",
    )
    lock_ttl_s: float = Field(
        default=30.0, gt=0, description="lease of a step's lock, renewed while the step runs"
    )
    restore_envs: bool = Field(
        default=True,
        description="keep each env's state after every step; restore it on a sim replica "
        "when the env's replica is gone",
    )

    torch_threads: int = Field(
        default=1, ge=1, le=64, description="intra-op threads: the planner's tensors are small"
    )

    # conditional action sampling (Eqs. 1-3)
    num_samples: int = Field(default=64, ge=1, le=4096, description="N candidate sequences")
    horizon: int = Field(default=5, ge=1, le=50, description="T actions per sequence")
    w_m: float = Field(default=0.02, ge=0, description="Eq. 2: metres per step per VLM direction")
    w_r: float = Field(default=0.05, ge=0, description="Eq. 2: radians per step per direction")
    w_vlm: float = Field(default=1.0, ge=0, description="Eq. 3: weight of μ_VLM")
    w_sub: float = Field(
        default=0.0,
        ge=0,
        description="Eq. 3: weight of μ_sub (warm start); 0: the paper's 0.5 dragged the mean "
        "back along last step's plan (docs/planner.md, Eq. 3 history term)",
    )
    sigma_m: float = Field(
        default=0.005,
        ge=0,
        description="Σ: translation noise std, metres (w_m / 4: the VLM's direction leads)",
    )
    rs_sigma_m: float | None = Field(
        default=None,
        ge=0,
        description="Σ translation std of vlmpc-rs (μ = 0: no direction to spread around); "
        "None: w_m, the step a direction would take",
    )
    sigma_r: float = Field(
        default=0.005,
        ge=0,
        description="Σ: rotation noise std, radians (no cost ranks rotations: noise is drift)",
    )
    noise_beta: float = Field(
        default=0.5, ge=0, lt=1, description="time correlation n_t = β n_{t-1} + (1-β) ε (VP²)"
    )
    noise: Literal["correlated", "independent"] = "correlated"
    gripper_sampling: Literal["hold", "bernoulli"] = Field(
        default="hold",
        description="hold: g = [μ_g ≥ 0.5] for every candidate; bernoulli: per-sequence draw",
    )
    gripper_flip_p: float = Field(default=0.1, ge=0, le=0.5, description="bernoulli: p floor")
    include_mean_candidate: bool = Field(default=True, description="candidate 0 = μ_t itself")
    max_step_m: float = Field(default=0.05, gt=0, description="per-step translation limit")
    max_rot_rad: float = Field(default=0.25, gt=0, description="per-step rotation limit")

    # prediction and costs (Eqs. 7-15)
    image_size: int = Field(default=64, ge=16, le=256, description="predictor frame side, px")
    tracker_max_px_per_step: float = Field(
        default=6.0, gt=0, description="search-window growth per predicted step, pixels"
    )
    tracker_window_px: float = Field(default=4.0, ge=0, description="search-window base radius")
    tracker: Literal["colour", "ncc"] = "colour"
    tracker_stride: int = Field(default=2, ge=1, le=4, description="colour tracker pixel stride")
    tracker_colour_weight: float = Field(
        default=0.5, ge=0, description="weight of the vocabulary colour prior in the tracker score"
    )
    tracker_lost: Literal["origin", "last_seen", "moved"] = Field(
        default="origin",
        description="where the colour tracker puts a box whose colour a predicted frame no "
        "longer shows: back at O_t's box (origin), where that rollout last showed it "
        "(last_seen), or last_seen for the object the sub-task moves (φC's moved) and origin "
        "for every other box (moved)",
    )
    vlm_cost_target: Literal["sub_goal", "aim", "reach_aim"] = Field(
        default="sub_goal",
        description="Eq. 12's attraction: to the tracked sub-goal's centre (the paper), to "
        "φC's aim point where it gives one (where φs's direction heads; docs/planner.md), or "
        "to the aim in reach sub-tasks only (the approach behind an object before a push); "
        "in world space the aim is φC's 3-D aim_m (the sub-goal where none is given)",
    )
    vlm_cost_space: Literal["image", "world"] = Field(
        default="world",
        description="where Eq. 12's distances are measured: in the world, the fingertips' "
        "commanded path against the tracked objects lifted to their surface height "
        "(services/planner/world_cost.py; ranks candidates better on the decision benchmark), "
        "or between tracked box centres on the image (the paper)",
    )
    w_moved: float = Field(
        default=0.0,
        ge=0,
        description="weight of a moved-object term in Eq. 12: Σ_τ ‖c(X_τ) − c(s_τ)‖ for the "
        "object φC says the sub-task moves (a push to an area, a place); 0: the paper's Eq. 12",
    )
    w_wipe: float = Field(
        default=0.0,
        ge=0,
        description="weight of a mess term in wipe sub-tasks: Σ_τ (fraction of the sub-goal's "
        "colour left in its box on the predicted frame) × its extent "
        "(services/planner/mess_cost.py); 0: the paper's Eq. 12",
    )
    w_sweep: float = Field(
        default=0.0,
        ge=0,
        description="weight of a sweep term in wipe sub-tasks (world space): Σ_τ (fraction of "
        "the spill O_t shows that the fingertips' commanded path has not yet passed over with "
        "the tool down) × the spill's extent (services/planner/mess_cost.py); 0: the paper's "
        "Eq. 12",
    )
    sweep_radius_m: float = Field(
        default=0.05,
        gt=0,
        description="sweep term: a spill point within this of the fingertips' path "
        "(horizontally) is swept by the tool they hold",
    )
    sweep_contact_m: float = Field(
        default=0.01,
        ge=0,
        description="sweep term: the tool is down (sweeps) with the fingertips at most this "
        "far above the wipe's height (φC's 3-D aim; the spill's surface without one)",
    )
    w_grip: float = Field(
        default=0.05,
        ge=0,
        description="weight of a gripper term in Eq. 12 (world space): per step, the cost of a "
        "candidate whose gripper command is not the one φC's sub-task wants on O_t (closed at "
        "what a pick takes, while carrying what a place moves, in a wipe; "
        "services/planner/grip_cost.py); no effect where all candidates share one command "
        "(gripper_sampling hold, VLMPC's); 0: the paper's Eq. 12, where vlmpc-rs never holds "
        "what it grasps (docs/planner.md)",
    )
    mess_fixed: bool = Field(
        default=False,
        description="in wipe sub-tasks, measure Eq. 12 to the sub-goal's centre on O_t instead "
        "of its tracked centre: a spill is wiped, not moved, and the tracked centre drifts to "
        "what is left of it, away from the towel that wipes it",
    )
    aim_height_verbs: tuple[str, ...] = Field(
        default=("wipe", "place"),
        description="sub-task verbs in which Eq. 12 in world space draws the fingertips to the "
        "height of φC's 3-D aim (where it gives one) instead of the sub-goal's surface: in a "
        "wipe, the height the towel is held at (on the spill's surface the fingers press into "
        "the table and the hand stalls); in a place, the carry's height over the destination "
        "(on its surface the carried object is pushed against a bowl's rim; docs/planner.md); "
        'JSON list, e.g. ["pick","wipe"]',
    )
    mean_height_verbs: tuple[str, ...] = Field(
        default=("wipe",),
        description="sub-task verbs in which the sampling mean's height (Eq. 2's dz) goes to "
        "the height of φC's 3-D aim, at most w_m a step, and holds it over the T steps, instead "
        "of φs's sign of it at every step: in a wipe φs aims at the spill's surface, the first "
        "step takes the fingertips to the workspace floor, and a towel dragged there rolls onto "
        'its edge (docs/planner.md, "A towel rolled onto its edge", "The mean\'s height over '
        'the horizon"); JSON list, e.g. ["wipe"]; [] = Eq. 2 as written',
    )
    recall: bool = Field(
        default=False,
        description="send φs and φC the world points of the surveyed sub-goals (O_0's boxes "
        "lifted to their surface heights) as ``recalled``: an object to pick that O_t does not "
        "show, far from the gripper, is looked for there, not assumed under the gripper (needs "
        "``survey``)",
    )
    survey: bool = Field(
        default=True,
        description="on an episode's first step, ask φC for every sub-task's sub-goal on O_0 as "
        "well (one localize call each, subtask_index forced) and keep each box with its surface "
        "height: a sub-goal hidden when its sub-task begins (the arm over the plate it must "
        "place on) is then taken from O_0 instead of leaving every candidate without a cost "
        '(docs/planner.md, "A sub-goal hidden from the start")',
    )
    interference_weight: float = Field(default=1.0, ge=0, description="Eq. 12 second term")
    interference_radius_px: float = Field(
        default=12.0, gt=0, description="Eq. 12: distance to interference counted up to this"
    )
    selection: str = Field(
        default="argmin",
        max_length=32,
        description="what a step executes: argmin (the paper's n*), elite:k, softmin:λ or "
        "margin:δ (services/planner/selection.py; measured in docs/planner.md)",
    )
    traj_params: dict[str, Any] = Field(
        default_factory=dict,
        description="Traj-VLMPC overrides of TrajConfig fields; per request as params traj_<field>",
    )

    @field_validator("selection")
    @classmethod
    def _known_selection(cls, v: str) -> str:
        parse_spec(v)  # ValueError → a validation error (422 for request params)
        return v

    @model_validator(mode="after")
    def _default_instance(self) -> Self:
        # the same name after a restart on the same host and port: its lost envs can be freed
        if not self.instance:
            self.instance = f"{socket.gethostname()[:100]}:{self.port}"
        return self
