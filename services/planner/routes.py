"""REST routes of the planner: ``POST /plan`` and the ``/episodes`` resources."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Depends, Header, Query, Request, Response
from pydantic import ValidationError

from services.common.codecs import decode_png
from services.common.planner_api import (
    EpisodeCreate,
    EpisodeStatus,
    EpisodeTrace,
    PlanRequest,
    PlanResponse,
    StepResult,
)
from services.common.problems import ProblemError
from services.planner.base import Clients, EpisodeContext, History, make_planner
from services.planner.episode_inputs import episode_settings, planning_settings
from services.planner.episode_record import Episode
from services.planner.episodes import EpisodeStore
from services.planner.settings import PlannerSettings

router = APIRouter(tags=["planner"])
ERRORS: dict[int | str, dict[str, Any]] = {
    s: {"description": d, "content": {"application/problem+json": {}}}
    for s, d in [
        (404, "no such episode"),
        (409, "episode finished or busy"),
        (422, "invalid request"),
        (502, "a dependency rejected the request"),
        (503, "a dependency is down"),
        (504, "a dependency is too slow"),
    ]
}


def _store(request: Request) -> EpisodeStore:
    store: EpisodeStore = request.app.state.store
    return store


def _clients(request: Request) -> Clients:
    clients: Clients = request.app.state.clients
    return clients


StoreDep = Annotated[EpisodeStore, Depends(_store)]
ClientsDep = Annotated[Clients, Depends(_clients)]


def _message(e: Exception) -> str:
    """A short reason: KeyError's message unquoted, pydantic's errors as ``field: why``."""
    if isinstance(e, ValidationError):
        return "; ".join(f"{'.'.join(map(str, x['loc']))}: {x['msg']}" for x in e.errors())
    if isinstance(e, KeyError) and e.args:
        return str(e.args[0])
    return str(e)


async def _episode(store: EpisodeStore, episode_id: str) -> Episode:
    try:
        return await store.get(episode_id)
    except KeyError as e:
        raise ProblemError(404, str(e.args[0])) from None


def _status(ep: Episode) -> EpisodeStatus:
    return EpisodeStatus(
        id=ep.id,
        task=ep.record.task or "",
        method=ep.method,
        seed=ep.seed,
        instruction=ep.task.instruction or ep.record.instruction,
        task_input=ep.task_input,
        env_id=ep.env_id,
        status=ep.status,
        done=ep.done,
        success=ep.success,
        task_success=ep.task_success,
        steps=ep.n_steps,
        max_steps=ep.max_steps,
        interference_moved=ep.interference_moved,
        metrics=ep.metrics,
        last_timings=ep.last_timings,
        settings=planning_settings(ep.settings),
        reason=ep.reason,
        outputs=str(ep.out_dir),
    )


@router.post("/plan", responses=ERRORS)
async def plan(req: PlanRequest, request: Request, clients: ClientsDep) -> PlanResponse:
    """One planning iteration on a supplied observation and task (stateless)."""
    base: PlannerSettings = request.app.state.settings
    try:
        settings = episode_settings(base, req.params)
        planner = make_planner(req.method, settings)
    except (KeyError, ValueError) as e:
        raise ProblemError(422, _message(e)) from None
    rgb = req.observation.rgb_array()
    prev = decode_png(req.previous_rgb, channels=3) if req.previous_rgb else rgb
    if prev.shape != rgb.shape:
        raise ProblemError(422, "previous_rgb must have the observation's size")
    past = np.zeros((2, 7), np.float32)  # a_{t-1}, a_t; missing ones are zeros
    for i, a in enumerate(reversed(req.past_actions)):
        past[1 - i] = a.as_array()
    history = History(prev_rgb=prev, past_actions=past)
    ctx = EpisodeContext.from_observation(
        req.observation, req.task, clients, settings, seed=req.seed, history=history,
        env_id=req.env_id, state=dict(req.state),
    )  # fmt: skip
    decision = await planner.step(ctx)
    trace = decision.trace
    costs = trace.get("costs")
    return PlanResponse(
        method=req.method,
        actions=decision.actions,
        done=decision.done,
        chosen_index=trace.get("chosen_index"),
        sequence=trace.get("sequence"),
        costs={k: v for k, v in costs.items() if v is not None} if costs else None,
        state=ctx.state,
        overlays=decision.overlays,
        trace=trace,
    )


IdempotencyKey = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=200,
        description="any unique string per intended episode: a retry with the same key and body "
        "answers the episode the first request made (200), instead of making another",
    ),
]


@router.post(
    "/episodes",
    status_code=201,
    responses={**ERRORS, 200: {"description": "the episode this Idempotency-Key already made"}},
)
async def create_episode(
    req: EpisodeCreate,
    store: StoreDep,
    clients: ClientsDep,
    response: Response,
    idempotency_key: IdempotencyKey = None,
) -> EpisodeStatus:
    """Create an episode: a fresh sim environment of ``task`` with ``seed``, run by ``method``."""
    try:
        ep, made = await store.create(req, clients, idempotency_key)
    except (KeyError, ValueError) as e:
        raise ProblemError(422, _message(e)) from None
    if not made:
        response.status_code = 200
    return _status(ep)


@router.get("/episodes")
async def list_episodes(store: StoreDep) -> list[EpisodeStatus]:
    """Every episode held (this process's, or every replica's with Redis), oldest first."""
    return [_status(ep) for ep in await store.episodes()]


Expect = Annotated[
    int | None,
    Query(
        ge=0,
        description="steps the caller has seen: a retry of a step that was committed gets that "
        "step's answer again instead of a second step",
    ),
]


@router.post("/episodes/{episode_id}/step", responses=ERRORS)
async def step_episode(
    episode_id: str, request: Request, store: StoreDep, clients: ClientsDep, expect: Expect = None
) -> StepResult:
    """One closed-loop MPC step: observe → plan → act; retry it after a 503/504."""
    try:
        ep, actions, entry = await store.step(episode_id, clients, expect)
    except KeyError as e:
        raise ProblemError(404, str(e.args[0])) from None
    assert ep.last_timings is not None
    metrics = request.app.state.planner_metrics
    metrics["steps"].labels(ep.method, ep.status).inc()
    metrics["plan_seconds"].labels(ep.method).observe(ep.last_timings.plan_ms / 1000.0)
    return StepResult(
        episode_id=ep.id,
        step=entry["step"] + 1,
        actions=actions,
        success=ep.success,
        done=ep.done,
        status=ep.status,
        timings=ep.last_timings,
        trace=entry,
    )


@router.get("/episodes/{episode_id}", responses=ERRORS)
async def get_episode(episode_id: str, store: StoreDep) -> EpisodeStatus:
    """Episode status."""
    return _status(await _episode(store, episode_id))


@router.get("/episodes/{episode_id}/trace", responses=ERRORS)
async def get_trace(episode_id: str, store: StoreDep) -> EpisodeTrace:
    """Per step: μ, the chosen index, per-candidate costs, VLM answers, timings."""
    ep = await _episode(store, episode_id)
    return EpisodeTrace(episode_id=ep.id, method=ep.method, steps=await store.trace(episode_id))


@router.get(
    "/episodes/{episode_id}/video.gif",
    responses={**ERRORS, 200: {"content": {"image/gif": {}}}},
    response_class=Response,
)
async def get_video(episode_id: str, store: StoreDep) -> Response:
    """The observed frames with the end-effector, sub-goal and interference boxes drawn."""
    await _episode(store, episode_id)
    video = await store.video(episode_id)
    if video is None:
        raise ProblemError(404, f"episode {episode_id} has no steps yet")
    return Response(video, media_type="image/gif")


@router.delete("/episodes/{episode_id}", status_code=204, responses=ERRORS)
async def delete_episode(episode_id: str, store: StoreDep, clients: ClientsDep) -> Response:
    """Forget the episode and delete its sim environment (its outputs on disk are kept)."""
    await _episode(store, episode_id)
    try:
        await store.delete(episode_id, clients)
    except KeyError as e:  # deleted meanwhile
        raise ProblemError(404, str(e.args[0])) from None
    return Response(status_code=204)
