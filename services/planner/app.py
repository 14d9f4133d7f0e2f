"""FastAPI app of the planner service."""

from __future__ import annotations

import importlib
import importlib.util
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import torch
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from services.common.gateway_api import GatewayClient
from services.common.problems import problem_response
from services.common.service import create_service_app
from services.common.settings import ServiceURLs
from services.common.sim_api import SimClient
from services.planner import vlmpc  # noqa: F401 - registers vlmpc and its ablations
from services.planner.base import PLANNERS, Clients
from services.planner.deps import DependencyError
from services.planner.episodes import EpisodeConflict, EpisodeStore
from services.planner.routes import router
from services.planner.settings import PlannerSettings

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


def create_app(settings: PlannerSettings | None = None, clients: Clients | None = None) -> FastAPI:
    settings = settings or PlannerSettings()
    # small tensors: OpenMP threads only spin against the predictor and sim on a shared CPU
    torch.set_num_threads(settings.torch_threads)
    _load_plugins()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        own = clients is None
        if clients is None:
            urls = ServiceURLs()
            app.state.clients = Clients(
                sim=SimClient(urls.sim_url, timeout_s=settings.sim_timeout_s),
                gateway=GatewayClient(urls.gateway_url, timeout_s=settings.gateway_timeout_s),
                predictor=_predictor_client(urls.predictor_url, settings),
            )
        else:
            app.state.clients = clients
        try:
            yield
        finally:
            await app.state.store.close(app.state.clients)
            if own:
                for c in (app.state.clients.sim, app.state.clients.gateway):
                    await c.aclose()
                pred = app.state.clients.predictor
                if pred is not None and hasattr(pred, "aclose"):
                    await pred.aclose()

    async def planners(app: FastAPI) -> str | None:
        return None if PLANNERS else "no planner registered"

    app = create_service_app(
        "planner",
        settings,
        routers=[router],
        readiness=[planners],
        lifespan=lifespan,
        description=DESCRIPTION,
    )
    app.state.store = EpisodeStore(settings)
    m = app.state.metrics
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

    @app.exception_handler(EpisodeConflict)
    async def _conflict(request: Request, exc: EpisodeConflict) -> JSONResponse:
        return problem_response(409, str(exc), instance=request.url.path)

    @app.exception_handler(ValueError)
    async def _invalid(request: Request, exc: ValueError) -> JSONResponse:
        # planners raise ValueError for requests they cannot serve (e.g. -PD without a goal)
        return problem_response(422, str(exc), instance=request.url.path)

    return app
