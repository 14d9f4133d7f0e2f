"""The evaluation protocol at the gateway boundary: what each method sends for each task input,
and the two baselines (``vlmpc-prior``, ``traj-straight``)."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import AsyncExitStack
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import orjson
import pytest

from services.common.gateway_api import GatewayClient
from services.common.planner_api import METHOD_INPUTS, EpisodeCreate, PlannerClient, PlannerError
from services.common.predictor_api import PredictorClient
from services.common.sim_api import SimClient
from services.planner.app import create_app
from services.planner.base import PLANNERS, Clients
from services.planner.settings import PlannerSettings
from services.predictor.app import create_app as create_predictor_app
from services.sim.app import create_app as create_sim_app
from services.vlm_gateway.app import create_app as create_gateway_app

SMALL = {"num_samples": 8, "horizon": 2}


class Recording(httpx.ASGITransport):
    """The gateway app in-process, keeping every request body the planner sent it."""

    def __init__(self, app: Any) -> None:
        super().__init__(app)
        self.sent: list[tuple[str, dict[str, Any]]] = []

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        body = await request.aread()
        if body:
            self.sent.append((request.url.path, orjson.loads(body)))
        return await super().handle_async_request(request)


@pytest.fixture
async def stack(tmp_path: Path) -> AsyncIterator[tuple[PlannerClient, Recording, SimClient]]:
    sim_app, gw_app = create_sim_app(), create_gateway_app(redis_url=None)
    pred_app = create_predictor_app()  # the trained weights
    rec = Recording(gw_app)
    async with AsyncExitStack() as s:
        for a in (sim_app, gw_app, pred_app):
            await s.enter_async_context(a.router.lifespan_context(a))
        sim = await s.enter_async_context(
            SimClient("http://sim", transport=httpx.ASGITransport(sim_app))
        )
        gw = await s.enter_async_context(GatewayClient("http://gateway", transport=rec))
        pred = await s.enter_async_context(
            PredictorClient("http://predictor", transport=httpx.ASGITransport(pred_app))
        )
        clients = Clients(sim=sim, gateway=gw, predictor=pred)
        app = create_app(PlannerSettings(runs_dir=tmp_path / "runs"), clients)
        await s.enter_async_context(app.router.lifespan_context(app))
        pc = await s.enter_async_context(
            PlannerClient("http://planner", transport=httpx.ASGITransport(app))
        )
        yield pc, rec, sim


def test_every_registered_method_declares_its_task_inputs() -> None:
    assert set(METHOD_INPUTS) == set(PLANNERS)


CASES = [(m, i) for m, inputs in METHOD_INPUTS.items() for i in inputs]


@pytest.mark.parametrize(("method", "task_input"), CASES)
async def test_goal_episodes_send_no_instruction_or_task_and_language_no_goal_image(
    stack: tuple[PlannerClient, Recording, SimClient], method: str, task_input: str
) -> None:
    pc, rec, _ = stack
    ep = await pc.create_episode(
        EpisodeCreate(task="put_in_bowl", method=method, seed=2, max_steps=2, params=SMALL,
                      task_input=task_input)  # type: ignore[arg-type]
    )  # fmt: skip
    assert ep.task_input == task_input
    for _ in range(2):
        await pc.step(ep.id)
    assert rec.sent, "the planner asked the gateway nothing"
    for path, body in rec.sent:
        if task_input == "goal":
            assert not body.get("instruction") and body.get("task") is None, path
            assert body.get("goal_image") or path == "/v1/detect", path
        else:
            assert body.get("goal_image") is None, path
            assert body.get("instruction"), path


async def test_inputs_a_method_does_not_take_are_refused_at_creation(
    stack: tuple[PlannerClient, Recording, SimClient],
) -> None:
    pc, _, _ = stack
    for method, task_input in (("vlmpc-pd", "language"),):
        with pytest.raises(PlannerError) as e:
            await pc.create_episode(
                EpisodeCreate(task="push_button", method=method, task_input=task_input)  # type: ignore[arg-type]
            )
        assert e.value.status == 422 and "input" in e.value.body["detail"]
    with pytest.raises(PlannerError) as e:
        await pc.create_episode(
            EpisodeCreate(task="push_button", task_input="goal", instruction="press the red button")
        )
    assert e.value.status == 422


async def test_vlmpc_prior_executes_the_sampling_mean_without_predicting(
    stack: tuple[PlannerClient, Recording, SimClient],
) -> None:
    pc, rec, sim = stack
    ep = await pc.create_episode(
        EpisodeCreate(task="push_button", method="vlmpc-prior", seed=4, max_steps=3)
    )
    rec.sent.clear()  # creation asks /v1/decompose whether the instruction can be grounded
    for _ in range(3):
        await pc.step(ep.id)
    steps = (await pc.trace(ep.id)).steps
    for t in steps:
        d = t["decision"]
        assert d["candidates"] == 1 and d["chosen"] == 0 and d["baseline_chosen"] is True
        assert t["costs"]["pixel"] is None and t["costs"]["vlm"] is None
        mu = np.asarray(t["mu"])
        a = np.asarray(t["actions"][0])
        # the executed action is μ_t (translation clipped to the step limit), gripper held
        move = mu[:3] * min(1.0, 0.05 / max(np.linalg.norm(mu[:3]), 1e-12))
        assert np.allclose(a[:3], move, atol=1e-5) and a[6] == float(mu[6] >= 0.5)
    assert {p for p, _ in rec.sent} == {"/v1/direction", "/v1/localize"}
    assert (await sim.status(ep.env_id)).step == 3


async def test_traj_straight_plans_only_the_straight_segment(
    stack: tuple[PlannerClient, Recording, SimClient],
) -> None:
    pc, _, _ = stack
    ep = await pc.create_episode(
        EpisodeCreate(task="push_button", method="traj-straight", seed=1, max_steps=12)
    )
    while not (res := await pc.step(ep.id)).done:
        pass
    planned = [t for t in (await pc.trace(ep.id)).steps if "candidates" in t]
    assert planned
    for t in planned:
        assert t["decision"]["candidates"] == 1 and t["decision"]["baseline_chosen"] is True
        pts = np.asarray(t["candidates"])[0]
        p0, p1 = np.asarray(t["p_init"]), np.asarray(t["p_end"])
        # every point lies on the segment p_init → p_end
        u = (p1 - p0) / np.linalg.norm(p1 - p0)
        off = (pts - p0) - np.outer((pts - p0) @ u, u)
        assert np.abs(off).max() < 2e-3
    assert res.status in ("success", "failed")


@pytest.mark.parametrize("search", [False, True])
async def test_traj_vlmpc_pushes_along_the_line_and_searches_the_free_moves(
    stack: tuple[PlannerClient, Recording, SimClient], search: bool
) -> None:
    pc, _, _ = stack
    params = {"traj_contact_search": True} if search else {}
    ep = await pc.create_episode(
        EpisodeCreate(task="move_to_area", method="traj-vlmpc", seed=2, max_steps=18, params=params)
    )
    while not (await pc.step(ep.id)).done:
        pass
    planned = [t for t in (await pc.trace(ep.id)).steps if "candidates" in t]
    count = {t["phase"]: t["decision"]["candidates"] for t in planned}
    assert count["hover"] > 1 and "push" in count
    # the contact phases take the skill's straight line unless the search is asked for
    assert all(
        (t["decision"]["candidates"] > 1) == search
        for t in planned
        if t["phase"] in ("push", "back")
    )
