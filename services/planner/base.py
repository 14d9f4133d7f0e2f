"""The planner interface and registry: VLMPC, its ablations and Traj-VLMPC plug in here.

A planner is any object with a ``name`` and an ``async step(ctx) -> StepDecision``::

    from services.planner.base import EpisodeContext, StepDecision, register_planner

    @register_planner("traj-vlmpc")
    class TrajVLMPC:
        name = "traj-vlmpc"

        def __init__(self, settings: PlannerSettings) -> None: ...

        async def step(self, ctx: EpisodeContext) -> StepDecision:
            boxes = await ctx.clients.gateway.localize(...)
            ...
            return StepDecision(actions=[[dx, dy, dz, 0, 0, 0, g], ...], trace={...})

``PLANNERS`` maps a method name to a factory ``(PlannerSettings) -> Planner``; the episode runner
and ``POST /plan`` look the method up there. The app imports ``services.planner.traj`` when it
exists, so registering is all a new planner has to do.

What a planner gets (:class:`EpisodeContext`): the current observation, decoded (``rgb``,
``depth``, ``camera``), the task, the decoded goal image if one was given, the history the
predictor needs (previous frame and the last two executed actions), the async clients of the sim,
gateway and predictor, the sim environment id (``None`` in a stateless ``/plan``), a seed for this
step, and ``state``: a per-episode dict the planner may read and write (warm start, sub-task
index, ...). The runner commits ``state`` only after the sim accepted the actions, so a step that
fails half-way can be retried: a planner must therefore *not* keep episode state anywhere else.

What a planner returns (:class:`StepDecision`): ``actions``, one or more 7-D actions to execute
now, in order (VLMPC returns one; a trajectory planner may return a prefix of several);
``trace``, a JSON-able dict stored per step (μ, chosen index, costs, VLM answers, timings in ms);
``overlays``, boxes drawn on this step's GIF frame, in the order [end effector, sub-goal,
interference...] (drawn green, yellow, red as in the paper's Fig. 4); ``done``, set when the
planner itself knows the task is over (e.g. the last sub-task reached) — the sim's success check
ends it otherwise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

import numpy as np

from services.common.geometry import Camera
from services.common.schemas import Box, Observation, TaskSpec
from services.planner.settings import PlannerSettings


@dataclass
class Clients:
    """Async clients of the other services (``None`` where a planner call does not need one)."""

    sim: Any = None
    gateway: Any = None
    predictor: Any = None


@dataclass
class History:
    """What the predictor conditions on besides O_t (paper Eq. 5): O_{t-1}, a_{t-1}, a_t."""

    prev_rgb: np.ndarray
    """O_{t-1}, H×W×3 uint8 (equal to O_t at the first step)."""
    past_actions: np.ndarray
    """[2, 7] float32: a_{t-1}, a_t (zeros before the first steps)."""

    @classmethod
    def initial(cls, rgb: np.ndarray) -> History:
        return cls(prev_rgb=rgb.copy(), past_actions=np.zeros((2, 7), np.float32))

    def advanced(self, rgb_before: np.ndarray, executed: np.ndarray) -> History:
        """History after executing ``executed`` [K, 7] from the frame ``rgb_before``."""
        acts = np.concatenate([self.past_actions, np.asarray(executed, np.float32).reshape(-1, 7)])
        return History(prev_rgb=rgb_before.copy(), past_actions=acts[-2:].copy())


@dataclass
class EpisodeContext:
    observation: Observation
    rgb: np.ndarray
    depth: np.ndarray
    camera: Camera
    task: TaskSpec
    goal: np.ndarray | None
    history: History
    clients: Clients
    settings: PlannerSettings
    seed: int
    env_id: str | None = None
    state: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_observation(
        cls,
        observation: Observation,
        task: TaskSpec,
        clients: Clients,
        settings: PlannerSettings,
        seed: int,
        history: History | None = None,
        env_id: str | None = None,
        state: dict[str, Any] | None = None,
    ) -> EpisodeContext:
        from services.common.codecs import decode_png

        rgb = observation.rgb_array()
        goal = decode_png(task.goal_image, channels=3) if task.goal_image else None
        return cls(
            observation=observation,
            rgb=rgb,
            depth=observation.depth_array(),
            camera=observation.camera(),
            task=task,
            goal=goal,
            history=history or History.initial(rgb),
            clients=clients,
            settings=settings,
            seed=seed,
            env_id=env_id,
            state=state if state is not None else {},
        )


@dataclass
class StepDecision:
    actions: list[list[float]]
    trace: dict[str, Any] = field(default_factory=dict)
    overlays: list[Box] = field(default_factory=list)
    done: bool = False


class Planner(Protocol):
    name: str

    async def step(self, ctx: EpisodeContext) -> StepDecision: ...


PlannerFactory = Callable[[PlannerSettings], Planner]
PLANNERS: dict[str, PlannerFactory] = {}
F = TypeVar("F", bound=Callable[..., Any])


def register_planner(name: str) -> Callable[[F], F]:
    """Register a planner factory (a class taking ``PlannerSettings`` works) under ``name``."""

    def deco(factory: F) -> F:
        if name in PLANNERS:
            raise ValueError(f"planner {name!r} is already registered")
        PLANNERS[name] = factory
        return factory

    return deco


def make_planner(name: str, settings: PlannerSettings) -> Planner:
    """Look up and build the planner ``name`` (KeyError lists what exists)."""
    try:
        factory = PLANNERS[name]
    except KeyError:
        raise KeyError(f"unknown method {name!r}; known: {', '.join(sorted(PLANNERS))}") from None
    return factory(settings)
