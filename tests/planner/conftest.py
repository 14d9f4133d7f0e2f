"""The real sim and gateway apps in-process (ASGI transport), for planner tests without sockets."""

from __future__ import annotations

import uuid
from collections.abc import AsyncIterator, Iterator
from contextlib import AsyncExitStack
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from fastapi import FastAPI

from services.common.gateway_api import GatewayClient
from services.common.planner_api import PlannerClient
from services.common.sim_api import SimClient
from services.planner.app import create_app
from services.planner.base import Clients
from services.planner.settings import PlannerSettings
from services.sim.app import create_app as create_sim_app
from services.vlm_gateway.app import create_app as create_gateway_app
from tests.redis_keys import delete_keys


@dataclass
class LocalStack:
    app: FastAPI
    planner: PlannerClient
    clients: Clients
    sim: SimClient
    gateway: GatewayClient
    sim_app: FastAPI


@pytest.fixture
async def local_stack(tmp_path: Path) -> AsyncIterator[LocalStack]:
    sim_app, gw_app = create_sim_app(), create_gateway_app(redis_url=None)
    async with AsyncExitStack() as stack:
        await stack.enter_async_context(sim_app.router.lifespan_context(sim_app))
        await stack.enter_async_context(gw_app.router.lifespan_context(gw_app))
        sim = await stack.enter_async_context(
            SimClient("http://sim", transport=httpx.ASGITransport(sim_app))
        )
        gw = await stack.enter_async_context(
            GatewayClient("http://gateway", transport=httpx.ASGITransport(gw_app))
        )
        clients = Clients(sim=sim, gateway=gw)
        app = create_app(PlannerSettings(runs_dir=tmp_path / "runs"), clients)
        await stack.enter_async_context(app.router.lifespan_context(app))
        planner = await stack.enter_async_context(
            PlannerClient("http://planner", transport=httpx.ASGITransport(app))
        )
        yield LocalStack(
            app=app, planner=planner, clients=clients, sim=sim, gateway=gw, sim_app=sim_app
        )


@pytest.fixture
def prefix() -> Iterator[str]:
    """A Redis key prefix of its own, its keys deleted afterwards."""
    p = f"vlmpc-test:planner:{uuid.uuid4().hex[:8]}:"
    yield p
    delete_keys(f"{p}*")
