"""The response cache against the real Redis: hits, misses, TTL, no-store, single-flight, outage."""

from __future__ import annotations

import asyncio
import contextlib
import shutil
import subprocess
import time
import uuid
from collections.abc import AsyncIterator, Iterator
from typing import Any

import pytest
import redis

from services.common.gateway_api import GatewayClient, GatewayError, LocalizeRequest
from services.vlm_gateway.cache import LRUStore, SingleFlightCache
from services.vlm_gateway.settings import GatewaySettings
from tests.redis_keys import REDIS_URL, delete_keys, redis_up
from tests.vlm_gateway.conftest import gateway, metric, png, request, scene_image
from tests.vlm_gateway.fakes import FakeOpenAI, Reply, free_port, serve
from tests.vlm_gateway.test_upstream import KEY_ENV, SECRET, answer_for

IMAGE = png(scene_image())
OTHER = png(scene_image(parts={"cube": (30, 30, 40, 40), "gripper": (5, 5, 15, 15)}))


needs_redis = pytest.mark.skipif(not redis_up(REDIS_URL), reason=f"no Redis at {REDIS_URL}")


@pytest.fixture
def namespace() -> Iterator[str]:
    ns = f"vlmgw-test:{uuid.uuid4().hex}"
    yield ns
    delete_keys(f"{ns}:*")


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[FakeOpenAI, str]]:
    monkeypatch.setenv(KEY_ENV, SECRET)
    f = FakeOpenAI(answer_for)
    with serve(f.app) as url:
        yield f, url


def _settings(url: str, ns: str, **kw: Any) -> GatewaySettings:
    # a generous Redis timeout: on a loaded machine one slow reply would start a bypass
    # (the cache breaker) and turn these tests' hits into misses
    base: dict[str, Any] = {"redis_timeout_s": 2.0}
    return GatewaySettings(
        backend="openai", openai_base_url=f"{url}/v1", openai_key_env=KEY_ENV,
        cache_namespace=ns, upstream_backoff_s=0.01, **{**base, **kw},
    )  # fmt: skip


@needs_redis
async def test_second_call_hits_and_another_image_misses(
    fake: tuple[FakeOpenAI, str], namespace: str
) -> None:
    f, url = fake
    async with gateway(_settings(url, namespace), REDIS_URL) as (app, client):
        first = await client.post("/v1/direction", json=request(IMAGE))
        second = await client.post("/v1/direction", json=request(IMAGE))
        assert first.json()["cache"] == "miss" and second.json()["cache"] == "hit"
        assert f.calls == 1 and first.json()["result"] == second.json()["result"]
        # the same pixels sent as a data URL decode to the same bytes: still a hit
        r = await client.post("/v1/direction", json=request("data:image/png;base64," + IMAGE))
        assert r.json()["cache"] == "hit" and f.calls == 1
        r = await client.post("/v1/direction", json=request(OTHER))
        assert r.json()["cache"] == "miss" and f.calls == 2
        r = await client.post(
            "/v1/direction", json=request(IMAGE, instruction="push the red button")
        )
        assert r.json()["cache"] == "miss" and f.calls == 3
        assert metric(app, "gateway_cache_hits_total", endpoint="direction") == 2
        ready = (await client.get("/readyz")).json()
        assert ready["checks"] == {"cache_redis": "ok"}
    keys = list(redis.Redis.from_url(REDIS_URL).scan_iter(f"{namespace}:*"))
    assert len(keys) == 3


# The TTLs below are seconds, not tenths: on a loaded CI machine one request can take longer
# than a short TTL, and the hit these tests need first would already be a miss.
TTL_S = 2.0


@needs_redis
async def test_ttl_expiry(fake: tuple[FakeOpenAI, str], namespace: str) -> None:
    f, url = fake
    async with gateway(_settings(url, namespace, cache_ttl_s=TTL_S), REDIS_URL) as (_, client):
        await client.post("/v1/direction", json=request(IMAGE))
        stored = time.monotonic()  # the entry was written before the reply came back
        assert (await client.post("/v1/direction", json=request(IMAGE))).json()["cache"] == "hit"
        await asyncio.sleep(stored + TTL_S + 0.3 - time.monotonic())
        assert (await client.post("/v1/direction", json=request(IMAGE))).json()["cache"] == "miss"
    assert f.calls == 2


@needs_redis
async def test_entries_copied_from_redis_keep_their_expiry(
    fake: tuple[FakeOpenAI, str], namespace: str
) -> None:
    f, url = fake
    s = _settings(url, namespace, cache_ttl_s=TTL_S)
    async with gateway(s, REDIS_URL) as (_, a), gateway(s, REDIS_URL) as (_, b):
        assert (await a.post("/v1/direction", json=request(IMAGE))).json()["cache"] == "miss"
        stored = time.monotonic()
        # b copies the entry half-way through its life: the copy must expire with Redis's
        # entry, not TTL_S after the copy (which would still be a hit below)
        await asyncio.sleep(TTL_S / 2)
        assert (await b.post("/v1/direction", json=request(IMAGE))).json()["cache"] == "hit"
        await asyncio.sleep(stored + TTL_S + 0.3 - time.monotonic())
        assert (await b.post("/v1/direction", json=request(IMAGE))).json()["cache"] == "miss"
    assert f.calls == 2


@needs_redis
async def test_no_store_and_no_cache(fake: tuple[FakeOpenAI, str], namespace: str) -> None:
    f, url = fake
    async with gateway(_settings(url, namespace), REDIS_URL) as (_, client):
        for _ in range(2):
            r = await client.post(
                "/v1/direction", json=request(IMAGE), headers={"Cache-Control": "no-store"}
            )
            assert r.json()["cache"] == "miss"
        assert f.calls == 2
        r = await client.post("/v1/direction", json=request(IMAGE))
        assert r.json()["cache"] == "miss" and f.calls == 3  # no-store left nothing behind
        r = await client.post(
            "/v1/direction", json=request(IMAGE), headers={"Cache-Control": "no-cache"}
        )
        assert r.json()["cache"] == "miss" and f.calls == 4  # no-cache skips the lookup
        r = await client.post("/v1/direction", json=request(IMAGE))
        assert r.json()["cache"] == "hit" and f.calls == 4


@needs_redis
async def test_twenty_concurrent_identical_calls_make_one_upstream_call(
    fake: tuple[FakeOpenAI, str], namespace: str
) -> None:
    f, url = fake
    slow = answer_for
    f.default = lambda body: Reply(body=slow(body).body, delay_s=0.3)
    async with gateway(_settings(url, namespace), REDIS_URL) as (_, client):
        rs = await asyncio.gather(
            *(client.post("/v1/direction", json=request(IMAGE)) for _ in range(20))
        )
    assert all(r.status_code == 200 for r in rs) and f.calls == 1
    assert sorted(r.json()["cache"] for r in rs).count("miss") == 1
    assert len({r.text.split('"cache"')[0] for r in rs}) == 1  # everyone got the same answer


@needs_redis
async def test_two_replicas_sharing_redis_make_one_upstream_call(
    fake: tuple[FakeOpenAI, str], namespace: str
) -> None:
    f, url = fake
    slow = answer_for
    f.default = lambda body: Reply(body=slow(body).body, delay_s=0.3)
    s = _settings(url, namespace)
    async with gateway(s, REDIS_URL) as (_, a), gateway(s, REDIS_URL) as (_, b):
        calls = [c.post("/v1/direction", json=request(IMAGE)) for c in (a, b) * 5]
        rs = await asyncio.gather(*calls)
    assert all(r.status_code == 200 for r in rs) and f.calls == 1
    assert [r.json()["cache"] for r in rs].count("miss") == 1
    keys = [k.decode() for k in redis.Redis.from_url(REDIS_URL).scan_iter(f"{namespace}:*")]
    assert len(keys) == 1 and not keys[0].endswith(":lock")  # the lock was released


@contextlib.asynccontextmanager
async def throwaway_redis() -> AsyncIterator[tuple[str, subprocess.Popen[bytes]]]:
    port = free_port()
    proc = subprocess.Popen(
        ["redis-server", "--port", str(port), "--bind", "127.0.0.1",
         "--save", "", "--appendonly", "no"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    url = f"redis://127.0.0.1:{port}/0"
    try:
        deadline = time.monotonic() + 10
        while not redis_up(url):
            if time.monotonic() > deadline:
                raise RuntimeError("throwaway redis did not start")
            await asyncio.sleep(0.05)
        yield url, proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=5)


@pytest.mark.skipif(shutil.which("redis-server") is None, reason="no redis-server binary")
async def test_redis_killed_mid_run_keeps_answering(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    async with (
        throwaway_redis() as (rurl, proc),
        gateway(_settings(url, "vlmgw-kill"), rurl) as (app, client),
    ):
        assert (await client.post("/v1/direction", json=request(IMAGE))).json()["cache"] == "miss"
        assert (await client.post("/v1/direction", json=request(IMAGE))).json()["cache"] == "hit"
        proc.kill()
        proc.wait(timeout=5)
        r = await client.post("/v1/direction", json=request(IMAGE))
        assert r.status_code == 200 and r.json()["cache"] == "hit"  # this replica's L1
        r = await client.post("/v1/direction", json=request(OTHER))
        assert r.status_code == 200 and r.json()["cache"] == "miss" and f.calls == 2
        r = await client.post("/v1/direction", json=request(OTHER))  # degraded to in-process
        assert r.status_code == 200 and r.json()["cache"] == "hit" and f.calls == 2
        # the first failure starts a bypass: the rest never wait on the dead Redis
        assert metric(app, "gateway_cache_errors_total", op="get") == 1
        assert metric(app, "gateway_cache_bypassed_total", op="set") >= 1
        ready = await client.get("/readyz")
        assert ready.status_code == 200
        assert ready.json()["checks"] == {"cache_redis_bypassed_degraded": "ok"}


async def test_in_process_cache_and_typed_client(image_b64: str) -> None:
    """No REDIS_URL: the LRU serves, and GatewayClient speaks the same contract."""
    import httpx

    async with gateway(GatewaySettings(), None) as (app, _):
        transport = httpx.ASGITransport(app=app)
        async with GatewayClient("http://gateway", transport=transport) as gw:
            req = LocalizeRequest(image=image_b64, instruction="put the cube in the bowl")
            a = await gw.localize(req)
            b = await gw.localize(req)
            c = await gw.localize(req, cache="no-store")
            with pytest.raises(GatewayError) as err:
                await gw.localize(req.model_copy(update={"image": "bm90IGEgcG5n"}))
        assert err.value.status == 422 and "not a PNG" in err.value.body["detail"]
        assert (a.cache, b.cache, c.cache) == ("miss", "hit", "miss")
        assert a.result == b.result and a.result.sub_goal_name == "cube"
        assert app.state.gateway.store.kind == "in-process"


async def test_lru_evicts_and_expires() -> None:
    store = LRUStore(max_entries=2)
    cache = SingleFlightCache(store, ttl_s=0.05)
    calls: list[int] = []

    async def compute() -> tuple[bytes, bool]:
        calls.append(1)
        return b"v", True

    for key in ("a", "b", "c", "a"):
        await cache.get_or_compute(key, compute)
    assert len(calls) == 4  # "a" was evicted by "c"
    await asyncio.sleep(0.08)
    _, hit = await cache.get_or_compute("a", compute)
    assert not hit and len(calls) == 5
