"""What an episode is given: validated per-request parameters, the task as its input shows it,
and the per-step sampling seeds."""

from __future__ import annotations

from typing import Any

from services.common.planner_api import METHOD_INPUTS, EpisodeCreate
from services.common.schemas import Box, TaskSpec
from services.planner.settings import PlannerSettings
from services.planner.traj.config import TrajConfig

PARAMS_FORBIDDEN = {
    "host", "port", "instance", "log_level", "runs_dir", "max_episodes", "default_method",
    "state_store", "redis_prefix", "redis_timeout_s", "episode_ttl_s", "lock_ttl_s",
    "restore_envs",
}  # fmt: skip


def episode_settings(base: PlannerSettings, params: dict[str, Any]) -> PlannerSettings:
    """``base`` with per-request overrides of planning hyperparameters, validated (ValueError).

    ``traj_<field>`` keys override Traj-VLMPC's :class:`TrajConfig` (``traj_n_trajectories``).
    """
    traj = {k.removeprefix("traj_"): v for k, v in params.items() if k.startswith("traj_")}
    flat = {k: v for k, v in params.items() if not k.startswith("traj_")}
    unknown = sorted(set(flat) - set(PlannerSettings.model_fields))
    unknown += sorted(f"traj_{k}" for k in set(traj) - set(TrajConfig.model_fields))
    forbidden = sorted(set(flat) & PARAMS_FORBIDDEN)
    if unknown or forbidden:
        raise ValueError(f"params not accepted: {', '.join(unknown + forbidden)}")
    traj_params = {**base.traj_params, **traj}
    if traj_params:
        TrajConfig(**traj_params)  # pydantic.ValidationError is a ValueError: a 422
    return PlannerSettings.model_validate({**base.model_dump(), **flat, "traj_params": traj_params})


PLUMBING = {"torch_threads", "max_body_bytes", "http_retries"}


def planning_settings(settings: PlannerSettings) -> dict[str, Any]:
    """The hyperparameters an episode decides with (defaults, ``PLANNER_*`` env and params),
    without the service's plumbing: what a result must carry to say what produced it."""
    dumped = settings.model_dump(mode="json")
    return {k: v for k, v in dumped.items()
            if k not in PARAMS_FORBIDDEN | PLUMBING and not k.endswith("_timeout_s")}  # fmt: skip


def step_seed(seed: int, step: int) -> int:
    """A distinct, reproducible sampling seed per (episode seed, step)."""
    return (seed * 1_000_003 + step * 7919) % (2**63 - 1)


def boxes_by_role(overlays: list[Box]) -> list[tuple[str, Box]]:
    """VLMPC's overlays are [e_t, s_t, I_t...]; the roles are read from that order."""
    roles = ["end_effector", "sub_goal"] + ["interference"] * max(0, len(overlays) - 2)
    return list(zip(roles, overlays, strict=False))


def task_view(record: TaskSpec, req: EpisodeCreate) -> TaskSpec:
    """What the planner (and so the gateway) is given: the instruction alone for ``language``,
    the goal image alone for ``goal`` — no instruction and no task family name."""
    if req.task_input == "goal":
        return TaskSpec(goal_image=record.goal_image)
    return TaskSpec(task=record.task, instruction=req.instruction or record.instruction)


def check_task_input(req: EpisodeCreate) -> None:
    """The method accepts this task input, and an instruction override comes with language."""
    accepted = METHOD_INPUTS.get(req.method, ("language", "goal"))
    if req.task_input not in accepted:
        raise ValueError(
            f"method {req.method} takes {' or '.join(accepted)} input, not {req.task_input}"
        )
    if req.task_input == "goal" and req.instruction:
        raise ValueError("an instruction override needs task_input 'language'")
