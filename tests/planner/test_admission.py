"""What could never step is refused at creation; a lost sim env ends its episode; a planner
shutting down frees its sim envs, and one restarted after a kill frees those it lost."""

from __future__ import annotations

import json
import logging
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from services.common.planner_api import EpisodeCreate, PlannerClient, PlannerError
from services.common.predictor_api import PredictorClient
from services.common.sim_api import SimClient
from services.planner.app import create_app
from services.planner.base import Clients
from services.planner.settings import PlannerSettings
from services.predictor import checkpoint
from services.predictor.app import create_app as create_predictor_app
from services.predictor.settings import PredictorSettings
from tests.planner.conftest import LocalStack
from tests.predictor.conftest import randomised

SMALL = {"num_samples": 4, "horizon": 2, "image_size": 32}  # the served test model is 32×32


@pytest.fixture
async def stack(local_stack: LocalStack, tmp_path: Path) -> AsyncIterator[LocalStack]:
    """The local stack with a real predictor serving a small 32×32 DMVFN-Act."""
    weights = tmp_path / "small.pt"
    checkpoint.save(weights, randomised(), training={"steps": 0})
    app = create_predictor_app(PredictorSettings(weights=weights, shards=1))
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app)
        async with PredictorClient("http://predictor", transport=transport) as predictor:
            local_stack.clients.predictor = predictor
            yield local_stack


async def _create(stack: LocalStack, body: str) -> httpx.Response:
    transport = httpx.ASGITransport(stack.app)
    async with httpx.AsyncClient(transport=transport, base_url="http://planner") as c:
        return await c.post("/episodes", content=body, headers={"content-type": "application/json"})


def _body(params: str, **kw: Any) -> str:
    head = {"task": "put_in_bowl", "method": "vlmpc", "seed": 2, "max_steps": 2, **kw}
    return json.dumps(head)[:-1] + f', "params": {params}}}'


@pytest.mark.parametrize(
    ("params", "extra", "says"),
    [
        ('{"w_m": Infinity, "image_size": 32}', {}, "finite numbers: w_m"),
        ('{"sigma_m": 1e400, "image_size": 32}', {}, "finite numbers: sigma_m"),
        ('{"w_vlm": 1e308, "w_sub": 1e308, "image_size": 32}', {}, "NaN or inf"),
        ('{"num_samples": 1024, "horizon": 5, "image_size": 32}', {}, "limit of 2048 frames"),
        ('{"image_size": 128}', {}, "serves 32×32"),
        (json.dumps(SMALL), {"instruction": "make me a sandwich"}, "names no object"),
    ],
)
async def test_what_could_never_step_is_422_at_creation(
    stack: LocalStack, params: str, extra: dict[str, Any], says: str
) -> None:
    envs = len(stack.sim_app.state.store)
    r = await _create(stack, _body(params, **extra))
    assert r.status_code == 422, r.text
    assert r.headers["content-type"] == "application/problem+json" and says in r.json()["detail"]
    assert len(stack.sim_app.state.store) == envs  # its sim env was given back


async def test_an_admissible_episode_steps(stack: LocalStack) -> None:
    r = await _create(stack, _body(json.dumps(SMALL)))
    assert r.status_code == 201, r.text
    step = await stack.planner.step(r.json()["id"])
    assert step.step == 1 and np.isfinite(step.actions).all()


async def test_a_lost_sim_env_ends_the_episode_as_failed(
    local_stack: LocalStack, tmp_path: Path
) -> None:
    """Without the env's kept state (PLANNER_RESTORE_ENVS=false) a lost env cannot come back."""
    settings = PlannerSettings(runs_dir=tmp_path / "norestore", restore_envs=False)
    app = create_app(settings, local_stack.clients)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app)
        async with PlannerClient("http://planner", transport=transport) as pc:
            await _lost_env_fails(pc, local_stack.sim)


async def _lost_env_fails(pc: PlannerClient, sim: SimClient) -> None:
    ep = await pc.create_episode(
        EpisodeCreate(task="push_button", method="vlmpc-oracle", seed=3, max_steps=5,
                      params={"num_samples": 4, "horizon": 2})
    )  # fmt: skip
    await pc.step(ep.id)
    await sim.delete(ep.env_id)  # what a sim restart does to it
    with pytest.raises(PlannerError) as e:
        await pc.step(ep.id)
    assert e.value.status == 502
    status = await pc.status(ep.id)
    assert status.status == "failed" and status.done
    assert status.reason and "sim environment was lost" in status.reason
    out = Path(status.outputs)
    assert json.loads((out / "trace.json").read_text())["status"] == "failed"
    assert (out / "video.gif").stat().st_size > 0
    with pytest.raises(PlannerError) as e:
        await pc.step(ep.id)
    assert e.value.status == 409


async def test_shutdown_frees_the_sim_envs_of_running_episodes(
    local_stack: LocalStack, tmp_path: Path
) -> None:
    app = create_app(PlannerSettings(runs_dir=tmp_path / "other"), local_stack.clients)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app)
        async with httpx.AsyncClient(transport=transport, base_url="http://planner") as c:
            body = {"task": "push_button", "method": "vlmpc-oracle", "seed": 1,
                    "params": {"num_samples": 4, "horizon": 2}}  # fmt: skip
            r = await c.post("/episodes", json=body)
            assert r.status_code == 201, r.text
            env_id = r.json()["env_id"]
            assert (await local_stack.sim.status(env_id)).step == 0
    assert local_stack.sim_app.state.store.get_or_none(env_id) is None


async def test_a_restarted_planner_frees_the_envs_its_killed_predecessor_left(
    local_stack: LocalStack, tmp_path: Path
) -> None:
    sim, store = local_stack.sim, local_stack.sim_app.state.store
    settings = PlannerSettings(runs_dir=tmp_path / "a", instance="planner-x:8000")
    killed = create_app(settings, local_stack.clients)
    life = killed.router.lifespan_context(killed)
    await life.__aenter__()
    transport = httpx.ASGITransport(killed)
    async with httpx.AsyncClient(transport=transport, base_url="http://planner") as c:
        body = {"task": "push_button", "method": "vlmpc-oracle",
                "params": {"num_samples": 4, "horizon": 2}}  # fmt: skip
        lost = []
        for seed in (1, 2):
            r = await c.post("/episodes", json={**body, "seed": seed})
            assert r.status_code == 201, r.text
            lost.append(r.json()["env_id"])
    assert {(await sim.status(e)).owner for e in lost} == {"planner-x:8000"}
    kept = (await sim.create("push_button", seed=3, owner="planner-y:8000")).env_id
    # the first planner is killed: its lifespan never exits, so it never frees its envs
    restarted = create_app(
        settings.model_copy(update={"runs_dir": tmp_path / "b"}), local_stack.clients
    )
    async with restarted.router.lifespan_context(restarted):
        assert all(store.get_or_none(e) is None for e in lost)
        assert (await sim.status(kept)).owner == "planner-y:8000"
    await sim.delete(kept)
    killed.state.store.states.held.clear()  # a killed process remembers nothing: only tidy up
    await life.__aexit__(None, None, None)


async def test_a_planner_starts_when_the_sim_is_down(
    local_stack: LocalStack, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    dead = SimClient("http://127.0.0.1:18433", timeout_s=2.0, retries=0)  # nobody listens
    clients = Clients(sim=dead, gateway=local_stack.gateway)
    app = create_app(PlannerSettings(runs_dir=tmp_path / "runs", instance="planner-z:1"), clients)
    with caplog.at_level(logging.WARNING, logger="services.planner.app"):
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app)
            async with httpx.AsyncClient(transport=transport, base_url="http://planner") as c:
                assert (await c.get("/healthz")).status_code == 200
    assert any("could not free the sim envs of planner-z:1" in r.message for r in caplog.records)
    await dead.aclose()


async def test_plan_with_garbage_intrinsics_is_422(local_stack: LocalStack) -> None:
    env = await local_stack.sim.create("push_button", seed=5)
    obs = env.observation.model_dump(mode="json")
    transport = httpx.ASGITransport(local_stack.app)
    async with httpx.AsyncClient(transport=transport, base_url="http://planner") as c:
        for K in ([[float("nan")] * 3] * 3, [[0.0] * 3] * 3):
            body = {"observation": {**obs, "intrinsics": K}, "task": env.task.model_dump(),
                    "method": "vlmpc-oracle", "env_id": env.env_id}  # fmt: skip
            r = await c.post(
                "/plan", content=json.dumps(body), headers={"content-type": "application/json"}
            )
            assert r.status_code == 422 and "intrinsics" in r.json()["detail"], r.text
