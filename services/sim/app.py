"""FastAPI app of the sim service."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from services.common.service import create_service_app
from services.sim.env import make_env
from services.sim.routes import router
from services.sim.settings import SimSettings
from services.sim.store import EnvStore

DESCRIPTION = "PyBullet Franka Panda simulator: tasks, cameras, success checks, oracle rollouts."


async def pybullet_ready(app: FastAPI) -> str | None:
    """Ready when a physics client can be made (the engine loads in this process)."""
    return None if app.state.pybullet_ok else "pybullet failed to start"


def create_app(settings: SimSettings | None = None) -> FastAPI:
    settings = settings or SimSettings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        try:
            yield
        finally:
            await app.state.store.close_all()

    app = create_service_app(
        "sim",
        settings,
        routers=[router],
        readiness=[pybullet_ready],
        lifespan=lifespan,
        description=DESCRIPTION,
    )
    app.state.store = EnvStore(settings.max_envs, make_env, settings.env_idle_s)
    metrics = app.state.metrics
    app.state.steps_total = metrics.counter("sim_steps", "actions applied", ["task"])
    app.state.step_seconds = metrics.histogram(
        "sim_step_seconds", "step latency (IK + physics + render + encode)"
    )
    app.state.pybullet_ok = _pybullet_ok()
    return app


def _pybullet_ok() -> bool:
    import pybullet as pb

    cid = int(pb.connect(pb.DIRECT))
    ok = cid >= 0
    if ok:
        pb.disconnect(cid)
    return ok
