"""A hung Redis (SIGSTOP of a throwaway redis-server): one timeout per cool-down, hits from the
in-process tier, /readyz saying so, and Redis back in use after the cool-down."""

from __future__ import annotations

import os
import shutil
import signal
import time
from collections.abc import Iterator

import pytest
import redis

from services.vlm_gateway.redis_tier import CacheBreaker
from tests.vlm_gateway.conftest import gateway, metric, request
from tests.vlm_gateway.fakes import FakeOpenAI, serve
from tests.vlm_gateway.test_cache import IMAGE, _settings, throwaway_redis
from tests.vlm_gateway.test_upstream import KEY_ENV, SECRET, answer_for

OPS = ("get", "set", "lock", "unlock", "ping")


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[FakeOpenAI, str]]:
    monkeypatch.setenv(KEY_ENV, SECRET)
    f = FakeOpenAI(answer_for)
    with serve(f.app) as url:
        yield f, url


@pytest.mark.skipif(shutil.which("redis-server") is None, reason="no redis-server binary")
async def test_stalled_redis_costs_one_timeout_per_cooldown(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    s = _settings(url, "vlmgw-stall", redis_timeout_s=0.2, redis_cooldown_s=30.0)
    async with throwaway_redis() as (rurl, proc), gateway(s, rurl) as (app, client):
        assert (await client.post("/v1/direction", json=request(IMAGE))).json()["cache"] == "miss"
        os.kill(proc.pid, signal.SIGSTOP)
        try:
            for i in range(6):  # misses: each would wait on get, lock and set
                r = await client.post("/v1/direction", json=request(IMAGE, instruction=f"go {i}"))
                assert r.status_code == 200 and r.json()["cache"] == "miss"
            for _ in range(3):  # hits stay hits: the in-process tier answers
                r = await client.post("/v1/direction", json=request(IMAGE))
                assert r.status_code == 200 and r.json()["cache"] == "hit"
            r = await client.post("/v1/direction", json=request(IMAGE, instruction="go 0"))
            assert r.json()["cache"] == "hit" and f.calls == 7
            errors = sum(metric(app, "gateway_cache_errors_total", op=op) for op in OPS)
            assert errors == 1  # the one timeout that started the bypass
            assert metric(app, "gateway_cache_bypassed_total", op="set") == 6
            ready = await client.get("/readyz")
            assert ready.status_code == 200
            assert ready.json()["checks"] == {"cache_redis_bypassed_degraded": "ok"}
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        app.state.gateway.store.l2.breaker.opened_at -= 30.0  # the cool-down has passed
        r = await client.post("/v1/direction", json=request(IMAGE, instruction="after"))
        assert r.status_code == 200 and r.json()["cache"] == "miss"
        assert (await client.get("/readyz")).json()["checks"] == {"cache_redis": "ok"}
        keys = list(redis.Redis.from_url(rurl).scan_iter("vlmgw-stall:*"))
    assert len(keys) == 2  # the first answer and the one after recovery: Redis in use again


def test_cache_breaker_admits_one_trial_after_the_cooldown() -> None:
    b = CacheBreaker(cooldown_s=0.05)
    assert b.admit() and b.admit()  # closed: everything goes to Redis
    b.failed()
    assert not b.admit() and b.bypass_left_s() > 0
    time.sleep(0.06)
    assert b.admit()  # the trial
    assert not any(b.admit() for _ in range(5))  # the others bypass while it runs
    b.failed()
    assert not b.admit()
    time.sleep(0.06)
    assert b.admit()
    b.succeeded()
    assert b.admit() and b.admit() and b.bypass_left_s() == 0
