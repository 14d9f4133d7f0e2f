"""Episodes that outlive their sim env and their planner process, stepped exactly once.

In process: two sim apps form the planner's pool; an env deleted on its replica (what a restart
does) is restored on the other from the state kept after the last step; an env a dead planner
moved on without committing is put back; a retried step is answered again, not taken twice.
With Redis: two planner apps share the episodes, and a third (a restart) finds them.
"""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator
from contextlib import AsyncExitStack
from pathlib import Path
from typing import Any

import httpx
import pytest

from services.common.planner_api import EpisodeCreate, PlannerClient, PlannerError
from services.common.sim_api import SimClient
from services.planner.app import create_app
from services.planner.settings import PlannerSettings
from services.planner.sim_pool import SimPool
from services.sim.app import create_app as create_sim_app
from tests.planner.conftest import LocalStack
from tests.redis_keys import REDIS_URL, redis_up

CASES = [
    {"task": "push_button", "method": "vlmpc-oracle", "seed": 3, "max_steps": 6,
     "params": {"num_samples": 6, "horizon": 2}},
    {"task": "put_in_bowl", "method": "traj-straight", "seed": 4, "max_steps": 6},
]  # fmt: skip


@pytest.fixture
async def pool(local_stack: LocalStack) -> AsyncIterator[tuple[LocalStack, SimClient]]:
    """The planner of ``local_stack`` with a second sim replica "b" beside its own "a"."""
    other = create_sim_app()
    async with AsyncExitStack() as stack:
        await stack.enter_async_context(other.router.lifespan_context(other))
        sim_b = await stack.enter_async_context(
            SimClient("http://sim-b", transport=httpx.ASGITransport(other))
        )
        store = local_stack.app.state.store
        store.sims = SimPool({"a": local_stack.sim, "b": sim_b})
        yield local_stack, sim_b
        for ep in await store.episodes():  # while sim b still answers
            await store.delete(ep.id, local_stack.clients)
        store.sims = None


async def _run(pc: PlannerClient, ep_id: str, fault: Any = None) -> list[list[list[float]]]:
    """Step to the end; ``fault(step)`` runs before each step. Returns the actions per step."""
    actions, n = [], 0
    while True:
        if fault is not None:
            await fault(n)
        r = await pc.step(ep_id)
        assert r.step == n + 1  # no step lost or repeated
        actions.append(r.actions)
        n += 1
        if r.done:
            return actions


def _metric(text: str, why: str) -> float:
    line = f'planner_env_restores_total{{why="{why}"}}'
    return sum(float(x.split()[-1]) for x in text.splitlines() if x.startswith(line))


@pytest.mark.parametrize("case", CASES, ids=[c["method"] for c in CASES])
async def test_an_env_lost_with_its_replica_is_restored_on_another(
    pool: tuple[LocalStack, SimClient], case: dict[str, Any]
) -> None:
    stack, sim_b = pool
    pc = stack.planner
    ref = await pc.create_episode(EpisodeCreate(**case))  # on a
    want = await _run(pc, ref.id)
    want_status = await pc.status(ref.id)
    await pc.create_episode(EpisodeCreate(**case))  # b's turn: the next one is on a again
    ep = await pc.create_episode(EpisodeCreate(**case))
    assert (await stack.sim.status(ep.env_id)).step == 0

    async def lose(step: int) -> None:
        if step == 2:
            await stack.sim.delete(ep.env_id)  # what a restart of sim a does to it

    got = await _run(pc, ep.id, lose)
    status = await pc.status(ep.id)
    assert got == want
    assert (status.success, status.steps, status.status) == (
        want_status.success, want_status.steps, want_status.status
    )  # fmt: skip
    assert status.env_id != ep.env_id and (await sim_b.status(status.env_id)).step > 0
    trace = await pc.trace(ep.id)
    assert [s["step"] for s in trace.steps] == list(range(len(want)))
    metrics = (await pc.http.get("/metrics")).text
    assert _metric(metrics, "replica gone") >= 1


async def test_a_step_applied_but_never_committed_is_put_back(local_stack: LocalStack) -> None:
    """A planner killed between acting and committing leaves the env one action ahead."""
    pc, sim = local_stack.planner, local_stack.sim
    case = CASES[1]
    want = await _run(pc, (await pc.create_episode(EpisodeCreate(**case))).id)
    ep = await pc.create_episode(EpisodeCreate(**case))

    async def act_behind_its_back(step: int) -> None:
        if step in (1, 3):
            await sim.step(ep.env_id, [0.04, 0.03, -0.02, 0.0, 0.0, 0.0, 1.0])

    assert await _run(pc, ep.id, act_behind_its_back) == want
    assert _metric((await pc.http.get("/metrics")).text, "resync") >= 2


async def test_a_retried_step_is_answered_again_not_taken_twice(local_stack: LocalStack) -> None:
    pc = local_stack.planner
    ep = await pc.create_episode(EpisodeCreate(**CASES[1]))
    first = await pc.http.post(f"/episodes/{ep.id}/step", params={"expect": 0})
    again = await pc.http.post(f"/episodes/{ep.id}/step", params={"expect": 0})
    assert first.status_code == again.status_code == 200
    a, b = first.json(), again.json()
    assert a["step"] == b["step"] == 1 and a["actions"] == b["actions"] and a["trace"] == b["trace"]
    assert (await pc.status(ep.id)).steps == 1
    ahead = await pc.http.post(f"/episodes/{ep.id}/step", params={"expect": 3})
    assert ahead.status_code == 409 and "not 3" in ahead.json()["detail"]
    nxt = await pc.http.post(f"/episodes/{ep.id}/step", params={"expect": 1})
    assert nxt.status_code == 200 and nxt.json()["step"] == 2


async def test_a_busy_episode_answers_409_with_retry_after(local_stack: LocalStack) -> None:
    pc, states = local_stack.planner, local_stack.app.state.store.states
    ep = await pc.create_episode(EpisodeCreate(**CASES[1]))
    token = await states.acquire(ep.id)  # another replica is taking a step
    assert token is not None
    r = await pc.http.post(f"/episodes/{ep.id}/step")
    assert r.status_code == 409 and r.headers["retry-after"] == "1" and r.json()["busy"] is True
    await states.release(ep.id, token)
    assert (await pc.step(ep.id)).step == 1


@contextlib.asynccontextmanager
async def _replica(
    stack: LocalStack, settings: PlannerSettings
) -> AsyncIterator[tuple[PlannerClient, Any]]:
    app = create_app(settings, stack.clients)
    transport = httpx.ASGITransport(app)
    async with (
        app.router.lifespan_context(app),
        PlannerClient("http://planner", transport=transport) as pc,
    ):
        yield pc, app


@pytest.mark.skipif(not redis_up(), reason=f"no Redis at {REDIS_URL}")
async def test_replicas_share_episodes_through_redis(
    local_stack: LocalStack, tmp_path: Path, prefix: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("REDIS_URL", REDIS_URL)
    s = PlannerSettings(runs_dir=tmp_path / "runs", state_store="redis", redis_prefix=prefix)
    case = CASES[0]
    want = await _run(local_stack.planner, (await local_stack.planner.create_episode(
        EpisodeCreate(**case))).id)  # fmt: skip
    async with _replica(local_stack, s) as (a, app_a), _replica(local_stack, s) as (b, _):
        ep = await a.create_episode(EpisodeCreate(**case))
        got = []
        for i in range(len(want)):
            r = await (a if i % 2 else b).step(ep.id)  # alternate replicas
            assert r.step == i + 1
            got.append(r.actions)
        assert got == want  # the decisions do not depend on where the state lived
        sa, sb = await a.status(ep.id), await b.status(ep.id)
        assert sa == sb and sa.done and sa.steps == len(want)
        assert (await a.trace(ep.id)) == (await b.trace(ep.id))
        with pytest.raises(PlannerError) as e:
            await b.step(ep.id)
        assert e.value.status == 409
        states = app_a.state.store.states
        version, _ = await states.load(ep.id)
        token = await states.acquire(ep.id)
        assert not await states.commit(ep.id, version - 1, token, {}, [], [], True)  # stale
        assert not await states.commit(ep.id, version, "not-the-holder", {}, [], [], True)
        await states.release(ep.id, token)
        assert [x["id"] for x in (await b.http.get("/episodes")).json()] == [ep.id]
    async with _replica(local_stack, s) as (restarted, _):
        assert (await restarted.status(ep.id)).steps == len(want)
        assert len(await restarted.video(ep.id)) > 0
        await restarted.delete(ep.id)
        with pytest.raises(PlannerError) as e:
            await restarted.status(ep.id)
        assert e.value.status == 404


async def test_an_unreachable_redis_is_a_503_and_not_ready(
    local_stack: LocalStack, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("REDIS_URL", "redis://127.0.0.1:18699/0")  # nobody listens
    s = PlannerSettings(runs_dir=tmp_path / "runs", state_store="redis", redis_timeout_s=1.0)
    async with _replica(local_stack, s) as (pc, _):
        r = await pc.http.post("/episodes", json=CASES[1])
        assert r.status_code == 503 and r.json()["dependency"] == "redis", r.text
        ready = await pc.http.get("/readyz")
        assert ready.status_code == 503 and "redis" in ready.text
        assert (await pc.http.get("/episodes/abc")).status_code == 503
