"""The planner's REST API on the real sim and gateway (in-process), with the oracle predictor."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import httpx
import imageio.v3 as iio
import numpy as np
import pytest
import torch

from services.common.codecs import encode_png
from services.common.gateway_api import GatewayClient
from services.common.planner_api import EpisodeCreate, PlannerError, PlanRequest
from services.common.sim_api import SimClient
from services.planner import conditional_sampling as cs
from services.planner.base import make_planner
from services.planner.settings import PlannerSettings
from tests.planner.conftest import LocalStack

SMALL = {"num_samples": 8, "horizon": 2}


def _episode(**kw: object) -> EpisodeCreate:
    base: dict[str, object] = {
        "task": "push_button", "method": "vlmpc-oracle", "seed": 3, "max_steps": 2, "params": SMALL
    }  # fmt: skip
    base.update(kw)
    return EpisodeCreate(**base)  # type: ignore[arg-type]


async def test_episode_steps_trace_warm_start_and_gif(local_stack: LocalStack) -> None:
    pc = local_stack.planner
    ep = await pc.create_episode(_episode(task_input="goal"))
    assert ep.status == "running" and ep.steps == 0 and ep.max_steps == 2
    first = await pc.step(ep.id)
    second = await pc.step(ep.id)
    assert second.step == 2 and second.done and second.status in ("success", "failed")
    trace = (await pc.trace(ep.id)).steps
    assert [t["step"] for t in trace] == [0, 1]
    for t in trace:
        total = np.asarray(t["costs"]["total"])
        assert total.shape == (8,) and t["chosen_index"] == int(np.argmin(total))
        assert len(t["costs"]["pixel"]) == 8 and t["w_D"] in (0.0, 0.5, 1.0)
        assert np.allclose(t["actions"][0], t["sequence"][0], atol=1e-5)
        assert set(t["vlm"]) == {"direction", "localize", "switch"}
        plan, whole = t["timings_ms"], t["step_timings_ms"]
        assert 0 < plan["total_ms"] <= whole["plan_ms"] <= whole["total_ms"]
        assert plan["sim_ms"] > 0 and plan["gateway_ms"] > 0  # oracle rollout, VLM calls
    # the warm start of step 1 is the mean of the rest of step 0's *chosen* sequence
    rest = np.asarray(trace[0]["sequence"])[1:]
    assert np.allclose(trace[1]["mu_sub"], rest.mean(axis=0), atol=1e-5)
    assert first.actions == trace[0]["actions"]
    gif = await pc.video(ep.id)
    frames = iio.imread(gif, index=None, extension=".gif")
    assert frames.shape[0] == 3 and frames.shape[1:] == (256, 256, 3)  # 2 steps + final frame
    status = await pc.status(ep.id)
    assert status.done and status.steps == 2
    metrics = local_stack.app.state.metrics.registry
    steps = metrics.get_sample_value(
        "planner_steps_total", {"method": "vlmpc-oracle", "status": status.status}
    )
    assert steps == 1.0  # the final step; the first one was counted as "running"
    with pytest.raises(PlannerError) as e:
        await pc.create_episode(_episode(task="no_such_task"))
    assert e.value.status == 422 and "no_such_task" in e.value.body["detail"]
    with pytest.raises(PlannerError) as e:
        await pc.step(ep.id)
    assert e.value.status == 409
    await pc.delete(ep.id)
    with pytest.raises(PlannerError) as e:
        await pc.status(ep.id)
    assert e.value.status == 404


async def _silent_server(port: int) -> asyncio.Server:
    """A TCP server that accepts and never answers: a dependency that hangs."""

    async def hold(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        await asyncio.sleep(30)

    return await asyncio.start_server(hold, "127.0.0.1", port)


@pytest.fixture
async def silent() -> AsyncIterator[int]:
    server = await _silent_server(18091)
    yield 18091
    server.close()


async def test_dependency_down_or_slow_is_503_504_and_the_step_can_be_retried(
    local_stack: LocalStack, silent: int
) -> None:
    pc, clients = local_stack.planner, local_stack.clients
    ep = await pc.create_episode(_episode())
    good = clients.gateway
    async with (
        GatewayClient("http://127.0.0.1:18090", retries=0) as down,
        GatewayClient(f"http://127.0.0.1:{silent}", timeout_s=0.3, retries=0) as slow,
    ):
        for bad, status in ((down, 503), (slow, 504)):
            clients.gateway = bad
            with pytest.raises(PlannerError) as e:
                await pc.step(ep.id)
            assert e.value.status == status and e.value.body["dependency"].startswith("gateway")
    clients.gateway = good
    assert (await pc.status(ep.id)).steps == 0
    assert (await local_stack.sim.status(ep.env_id)).step == 0  # nothing was applied
    ok = await pc.step(ep.id)
    assert ok.step == 1 and (await local_stack.sim.status(ep.env_id)).step == 1


async def test_plan_is_stateless_and_validates(local_stack: LocalStack) -> None:
    pc, sim = local_stack.planner, local_stack.sim
    env = await sim.create("push_button", seed=5)
    goal = await sim.goal(env.env_id)
    req = PlanRequest(
        observation=env.observation, task=goal, method="vlmpc-oracle", seed=1,
        env_id=env.env_id, params=SMALL,
    )  # fmt: skip
    a = await pc.plan(req)
    b = await pc.plan(req)
    assert a.actions == b.actions and a.chosen_index == b.chosen_index  # same seed, same plan
    assert a.costs is not None and len(a.costs["total"]) == 8
    assert a.sequence is not None and len(a.sequence) == 2 and a.actions[0] == a.sequence[0]
    assert np.allclose(a.state["mu_sub"], a.sequence[1], atol=1e-5)
    assert (await sim.status(env.env_id)).step == 0  # planning does not act
    for bad, msg in (
        (req.model_copy(update={"method": "nope"}), "unknown method"),
        (req.model_copy(update={"params": {"num_samples": 0}}), "num_samples"),
        (req.model_copy(update={"params": {"port": 1}}), "not accepted"),
        (req.model_copy(update={"params": {"traj_nope": 1}}), "not accepted: traj_nope"),
        (req.model_copy(update={"params": {"traj_n_trajectories": 0}}), "n_trajectories"),
    ):
        with pytest.raises(PlannerError) as e:
            await pc.plan(bad)
        assert e.value.status == 422 and msg in e.value.body["detail"]
    # the pixel-only ablation cannot work without a goal image
    no_goal = req.model_copy(update={"method": "vlmpc-pd", "task": env.task})
    if env.task.goal_image is None:
        with pytest.raises(PlannerError) as e:
            await pc.plan(no_goal)
        assert e.value.status == 422


class LoseStepAnswers(httpx.AsyncBaseTransport):
    """Passes every request to the real sim, but drops the answer to ``/step`` after the sim
    applied it — the worst case for consistency: the action happened, the planner cannot know."""

    def __init__(self, inner: httpx.AsyncBaseTransport) -> None:
        self.inner = inner

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        response = await self.inner.handle_async_request(request)
        if request.url.path.endswith("/step"):
            await response.aread()
            raise httpx.ReadTimeout("answer lost", request=request)
        return response


async def test_a_lost_sim_answer_is_undone_so_the_step_can_be_retried(
    local_stack: LocalStack,
) -> None:
    pc, clients = local_stack.planner, local_stack.clients
    ep = await pc.create_episode(_episode())
    before = await local_stack.sim.observation(ep.env_id)
    good = clients.sim
    lossy_transport = LoseStepAnswers(httpx.ASGITransport(local_stack.sim_app))
    async with SimClient("http://sim", retries=0, transport=lossy_transport) as lossy:
        clients.sim = lossy
        with pytest.raises(PlannerError) as e:
            await pc.step(ep.id)
        assert e.value.status == 504 and e.value.body["dependency"] == "sim"
    clients.sim = good
    after = await local_stack.sim.observation(ep.env_id)
    assert after.step == before.step == 0  # the applied action was rolled back
    assert np.allclose(after.ee_pose.position_m, before.ee_pose.position_m, atol=1e-4)
    assert (await pc.status(ep.id)).steps == 0
    ok = await pc.step(ep.id)
    assert ok.step == 1 and (await local_stack.sim.status(ep.env_id)).step == 1


async def test_nothing_to_rank_by_follows_the_sampling_mean(local_stack: LocalStack) -> None:
    """A blank frame and no goal image: φC finds no gripper, so there is no cost at all; the
    planner executes candidate 0 (μ_t itself) instead of failing the step."""
    pc, sim = local_stack.planner, local_stack.sim
    env = await sim.create("push_button", seed=5)
    rgb = np.full_like(env.observation.rgb_array(), 90)
    blank = env.observation.model_copy(update={"rgb": encode_png(rgb)})
    req = PlanRequest(
        observation=blank, task=env.task.model_copy(update={"goal_image": None}),
        method="vlmpc-oracle", seed=1, env_id=env.env_id, params=SMALL,
    )  # fmt: skip
    r = await pc.plan(req)
    assert r.trace["no_cost"] is True and r.chosen_index == 0
    assert r.actions[0] == pytest.approx(r.trace["mu"], abs=1e-5)


async def test_the_sims_task_figures_reach_the_episode_status(local_stack: LocalStack) -> None:
    # move_blocks_to_areas reports Language-Table's area reward; the stored record keeps it
    pc = local_stack.planner
    ep = await pc.create_episode(
        _episode(task="move_blocks_to_areas", method="traj-straight", max_steps=3, params={})
    )
    assert ep.metrics == {}
    await pc.step(ep.id)
    status = await pc.status(ep.id)
    assert set(status.metrics) == {"area_reward"}
    assert 0.0 <= status.metrics["area_reward"] <= 100.0
    await pc.delete(ep.id)


async def test_the_status_says_which_settings_the_episode_plans_with(
    local_stack: LocalStack,
) -> None:
    # an episode's results must say what produced them: the defaults with its params applied,
    # the sim's step limits, and none of the service's plumbing
    pc = local_stack.planner
    ep = await pc.create_episode(_episode(params={**SMALL, "w_sub": 0.25}))
    got = (await pc.status(ep.id)).settings
    assert got["num_samples"] == 8 and got["horizon"] == 2 and got["w_sub"] == 0.25
    assert got["w_vlm"] == PlannerSettings().w_vlm and got["selection"] == "argmin"
    assert 0 < got["max_step_m"] <= PlannerSettings().max_step_m
    plumbing = {"port", "runs_dir", "instance", "torch_threads", "state_store", "http_retries"}
    assert not plumbing & set(got) and not [k for k in got if k.endswith("_timeout_s")]
    await pc.delete(ep.id)


async def test_an_elite_selection_executes_the_mean_of_the_cheapest_candidates(
    local_stack: LocalStack,
) -> None:
    """``selection: elite:3`` executes the mean of the three lowest-cost candidates (the same
    candidates and costs as the paper's argmin step) and warm-starts from it; a bad rule is 422."""
    pc, sim = local_stack.planner, local_stack.sim
    env = await sim.create("push_button", seed=4)
    traces = {}
    for spec in ("argmin", "elite:3"):
        req = PlanRequest(
            observation=env.observation, task=env.task, method="vlmpc-oracle", seed=2,
            env_id=env.env_id, params={**SMALL, "selection": spec},
        )  # fmt: skip
        traces[spec] = (await pc.plan(req)).trace
    a, e = traces["argmin"], traces["elite:3"]
    assert a["costs"]["total"] == e["costs"]["total"] and a["chosen_index"] == e["chosen_index"]
    assert a["executed_index"] == a["chosen_index"] and a["decision"]["blended"] is False
    assert e["executed_index"] is None and e["decision"]["blended"] is True
    settings = PlannerSettings(**SMALL)
    cfg = make_planner("vlmpc", settings).candidate_config()  # type: ignore[attr-defined]
    seq = cs.sample_sequences(torch.tensor(e["mu"]), cfg, torch.Generator().manual_seed(2))
    assert np.allclose(seq[a["chosen_index"]].numpy(), a["sequence"], atol=1e-5)
    cheapest = np.argsort(np.asarray(e["costs"]["total"]), kind="stable")[:3]
    want = seq[torch.from_numpy(cheapest)].mean(dim=0).numpy()
    assert np.allclose(e["sequence"], want, atol=1e-5) and len(set(cheapest)) == 3
    with pytest.raises(PlannerError) as err:
        bad = req.model_copy(update={"params": {**SMALL, "selection": "best"}})
        await pc.plan(bad)
    assert err.value.status == 422 and "unknown selection rule" in str(err.value.body)
