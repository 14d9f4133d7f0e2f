"""FastAPI app of the planner service."""

from __future__ import annotations

import asyncio
import importlib
import importlib.util
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import torch
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from redis.exceptions import RedisError

from services.common.gateway_api import GatewayClient
from services.common.problems import problem_response
from services.common.service import create_service_app
from services.common.settings import ServiceURLs
from services.common.sim_api import SimClient
from services.planner import vlmpc  # noqa: F401 - registers vlmpc and its ablations
from services.planner.base import PLANNERS, Clients
from services.planner.deps import DependencyError, call
from services.planner.episodes import EpisodeStore
from services.planner.leases import EpisodeConflict
from services.planner.routes import router
from services.planner.settings import PlannerSettings
from services.planner.sim_pool import SimPool
from services.planner.state_store import make_state_store

DESCRIPTION = "VLMPC and Traj-VLMPC planning, episodes and traces."
log = logging.getLogger(__name__)


def _load_plugins() -> None:
    """Planners living in sub-packages register themselves on import (Traj-VLMPC)."""
    if importlib.util.find_spec("services.planner.traj") is not None:
        importlib.import_module("services.planner.traj")


def _predictor_client(url: str, settings: PlannerSettings) -> object | None:
    try:
        from services.common.predictor_api import PredictorClient
    except ImportError:
        log.error("services.common.predictor_api is missing: model-based methods will 503")
        return None
    client: object = PredictorClient(url, timeout_s=settings.predictor_timeout_s)
    return client


async def free_lost_envs(sim: SimClient, owner: str, timeout_s: float) -> None:
    """Delete the sim envs of ``owner`` that a killed predecessor left: this process holds none.

    Called before serving; a sim that is down, slow or refuses only costs a log line (its idle
    eviction remains), never the planner's start, and delays it by ``timeout_s`` at most.
    """
    try:
        async with asyncio.timeout(timeout_s):  # the client's retries could wait longer
            freed = await call("sim", sim.delete_owned(owner))
    except (DependencyError, ValueError, TimeoutError) as e:  # ValueError: not an EnvsFreed
        log.warning("could not free the sim envs of %s: %r", owner, e)
        return
    if freed.freed:
        log.info("freed %d sim envs left by %s", freed.freed, owner, extra={"envs": freed.env_ids})


def create_app(settings: PlannerSettings | None = None, clients: Clients | None = None) -> FastAPI:
    settings = settings or PlannerSettings()
    # small tensors: OpenMP threads only spin against the predictor and sim on a shared CPU
    torch.set_num_threads(settings.torch_threads)
    _load_plugins()

    urls = ServiceURLs()

    def sim_client(url: str) -> SimClient:
        return SimClient(url, timeout_s=settings.sim_timeout_s)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        own = clients is None
        store: EpisodeStore = app.state.store
        if clients is None:
            pool = SimPool({u: sim_client(u) for u in urls.sims()}, make=sim_client)
            app.state.clients = Clients(
                sim=pool.client(pool.urls[0]),
                gateway=GatewayClient(urls.gateway_url, timeout_s=settings.gateway_timeout_s),
                predictor=_predictor_client(urls.predictor_url, settings),
            )
            store.sims = pool
        else:  # given clients (tests): the store reads clients.sim at each call
            app.state.clients = clients
            pool = SimPool({"sim": clients.sim})
        if not store.states.shared:  # shared episodes outlive this process, and their envs too
            for url in pool.urls:
                await free_lost_envs(pool.client(url), settings.instance, settings.sim_timeout_s)
        try:
            yield
        finally:
            await store.close(app.state.clients)
            await store.states.aclose()
            if own:
                await pool.aclose()
                await app.state.clients.gateway.aclose()
                pred = app.state.clients.predictor
                if pred is not None and hasattr(pred, "aclose"):
                    await pred.aclose()

    async def planners(app: FastAPI) -> str | None:
        return None if PLANNERS else "no planner registered"

    async def state_store(app: FastAPI) -> str | None:
        problem: str | None = await app.state.store.states.problem()
        return problem

    app = create_service_app(
        "planner",
        settings,
        routers=[router],
        readiness=[planners, state_store],
        lifespan=lifespan,
        description=DESCRIPTION,
    )
    m = app.state.metrics
    app.state.store = EpisodeStore(
        settings,
        make_state_store(settings, urls.redis_url),
        restores=m.counter(
            "planner_env_restores", "sim envs put back from their kept state", ["why"]
        ),
    )
    app.state.planner_metrics = {
        "steps": m.counter("planner_steps", "episode steps taken", ["method", "status"]),
        "plan_seconds": m.histogram(
            "planner_plan_seconds", "planning time per step", ["method"],
            buckets=(0.05, 0.1, 0.3, 1, 3, 10, 30),
        ),
    }  # fmt: skip

    @app.exception_handler(DependencyError)
    async def _dependency(request: Request, exc: DependencyError) -> JSONResponse:
        return problem_response(
            exc.status, exc.detail, instance=request.url.path, dependency=exc.service
        )

    @app.exception_handler(RedisError)
    async def _state_store(request: Request, exc: RedisError) -> JSONResponse:
        # the shared state store is down: an outage the caller retries, like a dependency's
        return problem_response(
            503, f"the episode store is unreachable ({exc!r})", instance=request.url.path,
            dependency="redis",
        )  # fmt: skip

    @app.exception_handler(EpisodeConflict)
    async def _conflict(request: Request, exc: EpisodeConflict) -> JSONResponse:
        if exc.busy:  # another step holds the episode: it is worth asking again shortly
            return problem_response(
                409, str(exc), instance=request.url.path, headers={"Retry-After": "1"}, busy=True
            )
        return problem_response(409, str(exc), instance=request.url.path)

    @app.exception_handler(ValueError)
    async def _invalid(request: Request, exc: ValueError) -> JSONResponse:
        # planners raise ValueError for requests they cannot serve (e.g. -PD without a goal)
        return problem_response(422, str(exc), instance=request.url.path)

    return app
