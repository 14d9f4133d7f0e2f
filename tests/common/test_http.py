"""The shared HTTP client: bounded retries on connect errors and 5xx, none on 4xx, request ids."""

from __future__ import annotations

import httpx
import pytest

from services.common.context import request_id_var
from services.common.http import make_client


def _flaky(fail_times: int, status: int = 503) -> tuple[httpx.MockTransport, list[httpx.Request]]:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        if len(seen) <= fail_times:
            return httpx.Response(status, json={"detail": "busy"})
        return httpx.Response(200, json={"ok": True})

    return httpx.MockTransport(handler), seen


async def test_get_is_retried_on_5xx_until_success() -> None:
    transport, seen = _flaky(2)
    async with make_client("http://svc", retries=3, transport=transport) as client:
        r = await client.get("/x")
    assert r.status_code == 200 and len(seen) == 3


async def test_retries_are_bounded_and_last_5xx_is_returned() -> None:
    transport, seen = _flaky(10)
    async with make_client("http://svc", retries=2, transport=transport) as client:
        r = await client.get("/x")
    assert r.status_code == 503 and len(seen) == 3


async def test_post_is_not_retried_on_5xx_but_4xx_never() -> None:
    transport, seen = _flaky(1)
    async with make_client("http://svc", retries=3, transport=transport) as client:
        r = await client.post("/step", json={})
    assert r.status_code == 503 and len(seen) == 1
    transport, seen = _flaky(5, status=404)
    async with make_client("http://svc", retries=3, transport=transport) as client:
        r = await client.get("/x")
    assert r.status_code == 404 and len(seen) == 1


async def test_connection_errors_are_retried_then_raised() -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(1)
        raise httpx.ConnectError("refused", request=request)

    async with make_client("http://svc", retries=2, transport=httpx.MockTransport(handler)) as c:
        with pytest.raises(httpx.ConnectError):
            await c.post("/x")
    assert len(calls) == 3


async def test_request_id_is_propagated() -> None:
    transport, seen = _flaky(0)
    token = request_id_var.set("rid-42")
    try:
        async with make_client("http://svc", transport=transport) as client:
            await client.get("/x")
    finally:
        request_id_var.reset(token)
    assert seen[0].headers["X-Request-ID"] == "rid-42"
