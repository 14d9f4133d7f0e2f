"""``Idempotency-Key`` on ``POST /episodes``: a retried create answers the episode it made.

Without a key each retry of a create whose answer was lost made another episode, and the first
one's sim env stayed held until its idle eviction.
"""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from services.common.planner_api import EpisodeCreate
from services.eval.pool import PlannerPool
from services.planner.idempotency import fingerprint
from services.planner.settings import PlannerSettings
from tests.planner.conftest import LocalStack
from tests.planner.test_failover import _replica
from tests.redis_keys import REDIS_URL, redis_up

CASE = {"task": "put_in_bowl", "method": "traj-straight", "seed": 4, "max_steps": 6}


def _envs(stack: LocalStack) -> int:
    return len(stack.sim_app.state.store)


async def test_a_retry_with_the_same_key_gets_the_same_episode(local_stack: LocalStack) -> None:
    pc, envs = local_stack.planner, _envs(local_stack)
    key = {"Idempotency-Key": "ep-1"}
    first = await pc.http.post("/episodes", json=CASE, headers=key)
    again = await pc.http.post("/episodes", json=CASE, headers=key)
    assert (first.status_code, again.status_code) == (201, 200)
    assert first.json()["id"] == again.json()["id"]
    assert _envs(local_stack) == envs + 1  # one env, not two
    other = await pc.http.post("/episodes", json=CASE, headers={"Idempotency-Key": "ep-2"})
    assert other.status_code == 201 and other.json()["id"] != first.json()["id"]
    plain = [await pc.http.post("/episodes", json=CASE) for _ in range(2)]  # no key: two
    assert [r.status_code for r in plain] == [201, 201] and plain[0].json() != plain[1].json()


async def test_a_key_reused_with_another_body_is_422(local_stack: LocalStack) -> None:
    pc = local_stack.planner
    key = {"Idempotency-Key": "ep-3"}
    assert (await pc.http.post("/episodes", json=CASE, headers=key)).status_code == 201
    r = await pc.http.post("/episodes", json={**CASE, "seed": 5}, headers=key)
    assert r.status_code == 422 and r.headers["content-type"] == "application/problem+json"
    assert "different request body" in r.json()["detail"]


async def test_a_key_still_creating_is_busy_and_a_failed_create_frees_it(
    local_stack: LocalStack,
) -> None:
    pc, keys = local_stack.planner, local_stack.app.state.store.states.create_keys
    assert await keys.claim("ep-4", fingerprint(EpisodeCreate(**CASE))) is None  # elsewhere
    r = await pc.http.post("/episodes", json=CASE, headers={"Idempotency-Key": "ep-4"})
    assert r.status_code == 409 and r.json()["busy"] is True and r.headers["retry-after"] == "1"
    bad = {**CASE, "task": "no_such_task"}  # the sim refuses it: a 422, and the key is free
    for _ in range(2):
        r = await pc.http.post("/episodes", json=bad, headers={"Idempotency-Key": "ep-5"})
        assert r.status_code == 422, r.text
    ok = await pc.http.post("/episodes", json=CASE, headers={"Idempotency-Key": "ep-6"})
    await pc.delete(ok.json()["id"])
    gone = await pc.http.post("/episodes", json=CASE, headers={"Idempotency-Key": "ep-6"})
    assert gone.status_code == 409 and "is gone" in gone.json()["detail"]
    assert not gone.json().get("busy")
    empty = await pc.http.post("/episodes", json=CASE, headers={"Idempotency-Key": ""})
    assert empty.status_code == 422


class DropsFirstCreateAnswer(httpx.AsyncBaseTransport):
    """Passes requests on, but loses the answer to the first create after the planner made it."""

    def __init__(self, inner: httpx.AsyncBaseTransport) -> None:
        self.inner, self.dropped = inner, 0

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        response = await self.inner.handle_async_request(request)
        if request.method == "POST" and request.url.path == "/episodes" and not self.dropped:
            self.dropped += 1
            await response.aread()
            raise httpx.ReadTimeout("timed out", request=request)
        return response


async def test_the_pool_retries_a_lost_create_without_an_orphan(local_stack: LocalStack) -> None:
    states, envs = local_stack.app.state.store.states, _envs(local_stack)
    lossy = DropsFirstCreateAnswer(httpx.ASGITransport(local_stack.app))
    async with PlannerPool(["http://p"], transports={"http://p": lossy}, backoff_s=0.01) as pool:
        ep = await pool.create_episode(EpisodeCreate(**CASE))
    assert lossy.dropped == 1 and pool.retries["unreachable"] == 1
    assert await states.ids() == [ep.id] and _envs(local_stack) == envs + 1


@pytest.mark.skipif(not redis_up(), reason=f"no Redis at {REDIS_URL}")
async def test_replicas_share_keys_through_redis(
    local_stack: LocalStack,
    tmp_path: Path,
    prefix: str,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("REDIS_URL", REDIS_URL)
    s = PlannerSettings(runs_dir=tmp_path / "runs", state_store="redis", redis_prefix=prefix)
    key = {"Idempotency-Key": "ep-7"}
    async with _replica(local_stack, s) as (a, _), _replica(local_stack, s) as (b, _):
        first = await a.http.post("/episodes", json=CASE, headers=key)
        again = await b.http.post("/episodes", json=CASE, headers=key)
        assert (first.status_code, again.status_code) == (201, 200)
        assert first.json()["id"] == again.json()["id"]
        assert [x["id"] for x in (await b.http.get("/episodes")).json()] == [first.json()["id"]]
        await a.delete(first.json()["id"])
