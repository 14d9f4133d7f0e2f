"""traj-vlmpc through the planner service: /plan and episodes, with the real sim and gateway apps
in-process (the ``local_stack`` fixture of tests/planner/conftest.py)."""

from __future__ import annotations

import base64

import httpx
import numpy as np

from services.common import codecs
from services.common.gateway_api import GatewayClient
from services.common.planner_api import EpisodeCreate, PlanRequest
from services.common.schemas import TaskSpec
from services.planner.app import create_app
from services.planner.base import Clients
from services.planner.traj.config import TrajConfig
from tests.planner.conftest import LocalStack


async def test_episode_presses_the_named_button(local_stack: LocalStack) -> None:
    pc = local_stack.planner
    ep = await pc.create_episode(
        EpisodeCreate(task="push_button", method="traj-vlmpc", seed=1, max_steps=12)
    )
    while not (res := await pc.step(ep.id)).done:
        pass
    assert res.status == "success"
    steps = (await pc.trace(ep.id)).steps
    planned = [t for t in steps if "costs" in t]
    cfg = TrajConfig()
    n = cfg.n_trajectories * (1 + cfg.refine_passes)  # the first pass and its refinement
    assert planned and steps[0]["subtasks"][0]["verb"] == "push"
    for t in planned:
        total = np.asarray(t["costs"]["total"])
        # T* = argmin C_j (the trace rounds costs to 1e-3, so near-ties compare within that)
        assert total.shape == (n,) and total[t["chosen_index"]] <= total.min() + 1e-3
        assert np.asarray(t["candidates"]).shape == (n, 10, 3)
        # candidates run from the end effector to the sub-goal
        assert np.allclose(np.asarray(t["candidates"])[:, 0], t["p_init"], atol=2e-3)
        assert np.allclose(np.asarray(t["candidates"])[:, -1], t["p_end"], atol=2e-3)
        png = base64.b64decode(t["value_map_png"])
        assert codecs.decode_png_bytes(png, channels=3).shape[0] >= 256
        # the prefix stays within the sim's per-step translation limit
        moves = np.linalg.norm(np.asarray(t["actions"])[:, :3], axis=1)
        assert (moves <= 0.05 + 1e-6).all()
    # press phases drive the closed gripper down onto the button
    phases = [t.get("phase") for t in steps]
    assert phases.index("hover") < phases.index("press")


async def test_plan_is_stateless_and_hands_back_the_progress(local_stack: LocalStack) -> None:
    sim, pc = local_stack.sim, local_stack.planner
    env = await sim.create("put_in_bowl", seed=2, width=96, height=96)
    task = TaskSpec(task="put_in_bowl", instruction=env.task.instruction)
    req = PlanRequest(observation=env.observation, task=task, method="traj-vlmpc", seed=4)
    a = await pc.plan(req)
    b = await pc.plan(req)
    assert a.actions == b.actions and a.chosen_index == b.chosen_index  # seeded, no hidden state
    assert a.state["subtasks"][0] == {
        "verb": "pick", "target": "cube", "destination": None, "avoid": []
    }  # fmt: skip
    assert a.trace["phase"] == "hover" and a.state["progress"]["plans"] == 1
    ee = np.asarray(env.observation.ee_pose.position_m)
    cube = np.asarray(a.trace["objects"]["cube"]["center_m"])
    first = np.asarray(a.actions[0][:3])
    assert float(first @ (cube - ee)) > 0  # the first move heads for the cube's side
    c = await pc.plan(req.model_copy(update={"state": a.state}))
    assert c.state["progress"]["plans"] == 2
    await sim.delete(env.env_id)


async def test_unknown_sub_goal_object_holds_still(local_stack: LocalStack) -> None:
    sim, pc = local_stack.sim, local_stack.planner
    env = await sim.create("push_button", seed=0, width=64, height=64)
    task = TaskSpec(task="push_button", instruction=env.task.instruction)
    state = {"subtasks": [{"verb": "pick", "target": "peach", "destination": None, "avoid": []}]}
    req = PlanRequest(observation=env.observation, task=task, method="traj-vlmpc", state=state)
    r = await pc.plan(req)
    assert r.trace["event"] == "peach not seen"
    assert r.actions == [[0.0] * 7] and not r.done
    await sim.delete(env.env_id)


async def test_gateway_down_is_a_503(local_stack: LocalStack) -> None:
    sim = local_stack.sim
    env = await sim.create("push_button", seed=0, width=64, height=64)
    dead = GatewayClient("http://127.0.0.1:18431", timeout_s=2.0, retries=0)  # nobody listens
    app = create_app(clients=Clients(sim=sim, gateway=dead))
    task = TaskSpec(task="push_button", instruction=env.task.instruction)
    req = PlanRequest(observation=env.observation, task=task, method="traj-vlmpc")
    async with (
        app.router.lifespan_context(app),
        httpx.AsyncClient(transport=httpx.ASGITransport(app), base_url="http://p") as client,
    ):
        r = await client.post("/plan", json=req.model_dump(mode="json"))
    assert r.status_code == 503, r.text
    assert r.headers["content-type"] == "application/problem+json"
    assert "gateway" in r.json()["detail"]
    await dead.aclose()
    await sim.delete(env.env_id)
