"""Wire contracts of the planner service (VLMPC, Traj-VLMPC) and its typed async client.

``POST /plan`` — one planning iteration on a supplied observation (stateless: the caller passes
the history and the planner state back in); ``/episodes`` — closed-loop episodes on the sim as
resources: create, ``POST /episodes/{id}/step``, status, trace, GIF, delete.
"""

from __future__ import annotations

from typing import Any, Literal

import httpx
from pydantic import Field

from services.common.http import ServiceClient
from services.common.schemas import Action, Box, Observation, PngB64, Strict, TaskSpec

EpisodeState = Literal["running", "success", "failed"]
"""``failed`` = step limit reached (or the planner gave up) without success."""
Param = bool | int | float | str
TaskInput = Literal["language", "goal"]
"""What an episode's planner is given (paper Table 2): the instruction L and no goal image, or
the goal image G and neither the instruction nor the task family's name."""

METHOD_INPUTS: dict[str, tuple[TaskInput, ...]] = {
    "vlmpc": ("language", "goal"),
    "vlmpc-prior": ("language", "goal"),  # μ_t executed as is: VLMPC without looking ahead
    "vlmpc-rs": ("language", "goal"),
    "vlmpc-pd": ("goal",),  # the pixel cost alone needs a goal image
    "vlmpc-vs": ("language", "goal"),
    "vlmpc-oracle": ("language", "goal"),
    "traj-vlmpc": ("language", "goal"),  # sub-tasks: the instruction's, or O_t against G
    "traj-straight": ("language", "goal"),  # Traj-VLMPC with only the straight segment
}
"""The task inputs each registered method accepts (episode creation refuses the others)."""


class PlanRequest(Strict):
    observation: Observation
    task: TaskSpec
    method: str = Field(default="vlmpc", max_length=64, description="a registered planner")
    seed: int = Field(default=0, ge=0, le=2**31 - 1)
    previous_rgb: PngB64 | None = Field(
        default=None, description="O_{t-1} for the predictor (O_t when omitted)"
    )
    past_actions: list[Action] = Field(
        default_factory=list, max_length=2, description="a_{t-1}, a_t (zeros when omitted)"
    )
    state: dict[str, Any] = Field(
        default_factory=dict, description="planner state from the previous response (warm start)"
    )
    env_id: str | None = Field(default=None, description="sim env, needed by vlmpc-oracle")
    params: dict[str, Param] = Field(
        default_factory=dict, description="planner settings overrides, e.g. num_samples"
    )


class PlanResponse(Strict):
    method: str
    actions: list[list[float]] = Field(description="what to execute now (VLMPC: one action)")
    done: bool = False
    chosen_index: int | None = Field(default=None, description="n* = argmin_n C^n(t)")
    sequence: list[list[float]] | None = Field(default=None, description="S^{n*}, T×7")
    costs: dict[str, list[float]] | None = Field(
        default=None, description="per-candidate costs: pixel, vlm, total (normalised)"
    )
    state: dict[str, Any] = Field(description="pass back as PlanRequest.state next time")
    overlays: list[Box] = Field(default_factory=list)
    trace: dict[str, Any]


class EpisodeCreate(Strict):
    task: str = Field(min_length=1, max_length=64, description="sim task family")
    method: str = Field(default="vlmpc", max_length=64)
    seed: int = Field(default=0, ge=0, le=2**31 - 1)
    max_steps: int | None = Field(default=None, ge=1, le=1000)
    instruction: str | None = Field(
        default=None, max_length=2000, description="override of the sim's instruction (language)"
    )
    task_input: TaskInput = Field(
        default="language",
        description="language: the planner gets the instruction and no goal image; goal: the "
        "sim's goal image and neither the instruction nor the task name",
    )
    params: dict[str, Param] = Field(default_factory=dict, description="settings overrides")


class Timings(Strict):
    observe_ms: float = 0.0
    plan_ms: float = 0.0
    act_ms: float = 0.0
    total_ms: float = 0.0
    planner: dict[str, float] = Field(default_factory=dict, description="the planner's breakdown")


class EpisodeStatus(Strict):
    id: str
    task: str
    method: str
    seed: int
    instruction: str = Field(description="the sim's instruction (not sent with goal input)")
    task_input: TaskInput
    env_id: str
    status: EpisodeState
    done: bool
    success: bool = Field(description="task_success and no interference object disturbed")
    task_success: bool = Field(default=False, description="the task predicate held at the end")
    steps: int
    max_steps: int
    interference_moved: bool | None = None
    metrics: dict[str, float] = Field(
        default_factory=dict, description="the sim's task figures at the last step (area_reward)"
    )
    last_timings: Timings | None = None
    settings: dict[str, Any] = Field(
        default_factory=dict,
        description="the hyperparameters this episode plans with: defaults, PLANNER_* env, params",
    )
    reason: str | None = Field(
        default=None, description="why a failed episode ended early (e.g. its sim env was lost)"
    )
    outputs: str = Field(description="folder of this episode's trace.json and video.gif")


class StepResult(Strict):
    episode_id: str
    step: int = Field(description="steps done after this one")
    actions: list[list[float]] = Field(description="what the sim executed, as commanded")
    success: bool
    done: bool
    status: EpisodeState
    timings: Timings
    trace: dict[str, Any]


class EpisodeTrace(Strict):
    episode_id: str
    method: str
    steps: list[dict[str, Any]]


class PlannerError(Exception):
    """A problem+json answer from the planner."""

    def __init__(self, status: int, body: dict[str, Any]) -> None:
        super().__init__(f"{status}: {body.get('detail') or body.get('title')}")
        self.status = status
        self.body = body


class PlannerClient(ServiceClient):
    """Typed async client of the planner; use as ``async with PlannerClient(url) as planner``."""

    error = PlannerError

    def __init__(
        self,
        base_url: str,
        timeout_s: float = 300.0,
        retries: int = 0,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        # A step POST acts on the robot: never retried by the transport (retry_post stays False).
        super().__init__(base_url, timeout_s=timeout_s, retries=retries, transport=transport)

    async def plan(self, req: PlanRequest) -> PlanResponse:
        """One stateless planning iteration."""
        body = req.model_dump(mode="json", exclude_none=True)
        r = await self._call("POST", "/plan", json=body)
        return PlanResponse.model_validate_json(r.content)

    async def create_episode(
        self, req: EpisodeCreate, idempotency_key: str | None = None
    ) -> EpisodeStatus:
        """A new episode. With ``idempotency_key``, a retry of a create whose answer was lost
        gets the episode the first request made instead of a second one."""
        body = req.model_dump(mode="json", exclude_none=True)
        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else None
        r = await self._call("POST", "/episodes", json=body, headers=headers)
        return EpisodeStatus.model_validate_json(r.content)

    async def step(self, episode_id: str, expect: int | None = None) -> StepResult:
        """One closed-loop step: observe → plan → act. ``expect``: the steps seen so far, so a
        retry of a step whose answer was lost gets that answer instead of a second step."""
        params = {} if expect is None else {"expect": expect}
        raw = (await self._call("POST", f"/episodes/{episode_id}/step", params=params)).content
        return StepResult.model_validate_json(raw)

    async def status(self, episode_id: str) -> EpisodeStatus:
        r = await self._call("GET", f"/episodes/{episode_id}")
        return EpisodeStatus.model_validate_json(r.content)

    async def trace(self, episode_id: str) -> EpisodeTrace:
        raw = (await self._call("GET", f"/episodes/{episode_id}/trace")).content
        return EpisodeTrace.model_validate_json(raw)

    async def video(self, episode_id: str) -> bytes:
        """The episode's GIF with the boxes drawn."""
        return (await self._call("GET", f"/episodes/{episode_id}/video.gif")).content

    async def delete(self, episode_id: str) -> None:
        await self._call("DELETE", f"/episodes/{episode_id}")
