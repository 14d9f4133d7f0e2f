"""Admission of a new episode: refuse at creation (422 with the reason) what could never step.

Each check is something the planner would otherwise find out only on the first step, as a 502
on every step: hyperparameters that make the sampled actions NaN or inf, a batch the predictor
refuses, frames of another size than the served model's, an instruction the gateway cannot ground.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Awaitable, Callable
from typing import Any

import torch

from services.common.gateway_api import DecomposeRequest
from services.planner import conditional_sampling as cs
from services.planner.base import Clients, Planner
from services.planner.deps import DependencyError, call
from services.planner.settings import PlannerSettings

Check = Callable[[PlannerSettings, Planner, Any, Clients], Awaitable[None]]


def _uses_model(planner: Planner) -> bool:
    """VLMPC variants that predict with DMVFN-Act (the oracle asks the sim instead)."""
    return getattr(getattr(planner, "variant", None), "predictor", None) == "model"


async def finite_hyperparameters(
    settings: PlannerSettings, planner: Planner, task: Any, clients: Clients
) -> None:
    """Every float setting finite (JSON's Infinity and 1e400 arrive as inf)."""
    bad = [
        k for k, v in settings.model_dump().items() if isinstance(v, float) and not math.isfinite(v)
    ]
    if bad:
        raise ValueError(f"params must be finite numbers: {', '.join(sorted(bad))}")


async def finite_samples(
    settings: PlannerSettings, planner: Planner, task: Any, clients: Clients
) -> None:
    """A dry run of Eqs. 2-4 (float32, as the planner samples): the candidates must be finite."""
    sampling = getattr(planner, "sampling_config", None)
    if sampling is None:
        return
    s = settings
    direction = torch.ones(7, dtype=torch.float32)
    mu = cs.blend_mean(cs.mu_vlm(direction, s.w_m, s.w_r), direction, s.w_vlm, s.w_sub)
    cfg = sampling()
    seqs = cs.sample_sequences(mu, cfg, torch.Generator().manual_seed(0))
    if not torch.isfinite(mu).all() or not torch.isfinite(seqs).all():
        raise ValueError(
            "these weights and noise scales make the sampled actions NaN or inf "
            "(w_m, w_r, w_vlm, w_sub, sigma_m, rs_sigma_m, sigma_r overflow float32)"
        )


async def predictor_limits(
    settings: PlannerSettings, planner: Planner, task: Any, clients: Clients
) -> None:
    """N × T within the predictor's frame limit; ``image_size`` the served model's."""
    if not _uses_model(planner) or clients.predictor is None:
        return
    try:
        info = await call("predictor", clients.predictor.model())
    except DependencyError:
        return  # down now: a step will say so with a 503 the caller can retry
    frames = settings.num_samples * settings.horizon
    if frames > info.max_frames:
        raise ValueError(
            f"num_samples × horizon = {frames} exceeds the predictor's limit of "
            f"{info.max_frames} frames"
        )
    side = [settings.image_size, settings.image_size]
    if list(info.image_size) != side:
        raise ValueError(
            f"image_size {settings.image_size}: the predictor serves {info.image_size[0]}×"
            f"{info.image_size[1]} frames"
        )


async def groundable_instruction(
    settings: PlannerSettings, planner: Planner, task: Any, clients: Clients
) -> None:
    """The gateway can decompose the instruction into sub-tasks of the scene's vocabulary."""
    if not task.instruction:
        return  # a goal-image task: nothing to ground
    req = DecomposeRequest(instruction=task.instruction, task=task.task)
    try:
        await call("gateway", clients.gateway.decompose(req))
    except DependencyError as e:
        if e.status == 502:  # the gateway refused the instruction (4xx): the caller's mistake
            raise ValueError(f"instruction {task.instruction!r}: {e.detail}") from e


CHECKS: list[Check] = [
    finite_hyperparameters,
    finite_samples,
    predictor_limits,
    groundable_instruction,
]


async def admit(
    settings: PlannerSettings, planner: Planner, task: Any, clients: Clients, env_id: str
) -> None:
    """Raise ValueError (a 422) for an episode that could never take a step, after giving back
    the sim environment its creation made."""
    try:
        for check in CHECKS:
            await check(settings, planner, task, clients)
    except ValueError:
        with contextlib.suppress(DependencyError):  # the sim evicts abandoned envs itself
            await call("sim", clients.sim.delete(env_id))
        raise
