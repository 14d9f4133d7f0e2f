"""The openai backend as a client of the real API: refusals, truncation, upstream reasons,
reasoning-model parameters, 503 with Retry-After, the SDK's retry headers, the half-open breaker."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Iterator
from typing import Any

import pytest

from tests.vlm_gateway.conftest import gateway, request
from tests.vlm_gateway.fakes import (
    FakeOpenAI,
    Reply,
    completion,
    invalid_request,
    overloaded,
    rate_limited,
    reasoning_rules,
    refusal,
    serve,
    truncated,
)
from tests.vlm_gateway.test_upstream import IMAGE, KEY_ENV, SECRET, answer_for, settings


@pytest.fixture(autouse=True)
def key(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(KEY_ENV, SECRET)


@pytest.fixture
def fake() -> Iterator[tuple[FakeOpenAI, str]]:
    f = FakeOpenAI(answer_for, rules=reasoning_rules)
    with serve(f.app) as url:
        yield f, url


async def test_refusal_is_a_502_with_its_reason_and_no_reask(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    f.script = [refusal("I'm sorry, I can't help with moving that object.")]
    async with gateway(settings(url)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
    assert r.status_code == 502 and r.headers["content-type"] == "application/problem+json"
    assert "refused: I'm sorry, I can't help with moving that object." in r.json()["detail"]
    assert r.json()["type"] == "urn:vlmgw:upstream:refusal" and f.calls == 1


async def test_truncated_answer_is_a_502_and_not_reasked(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    f.script = [truncated()]
    async with gateway(settings(url)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
    assert r.status_code == 502 and "finish_reason=length" in r.json()["detail"]
    assert "512 completion tokens" in r.json()["detail"] and f.calls == 1


async def test_upstream_4xx_message_reaches_the_caller(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    f.script = [
        invalid_request(
            "Invalid image: the image data you provided does not represent a valid image.",
            "messages", "invalid_image",
        )
    ]  # fmt: skip
    async with gateway(settings(url)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
    detail = r.json()["detail"]
    assert r.status_code == 502 and "400 invalid_image" in detail
    assert "does not represent a valid image" in detail and f.calls == 1


REASONING = ["o1", "o3-mini", "o4-mini", "gpt-5", "gpt-5-mini", "openai/o3"]
CHAT = ["gpt-4o", "gpt-4.1-mini", "gpt-5-chat-latest"]


@pytest.mark.parametrize("model", REASONING)
async def test_reasoning_models_get_max_completion_tokens_and_no_temperature(
    fake: tuple[FakeOpenAI, str], model: str
) -> None:
    f, url = fake
    async with gateway(settings(url, openai_model=model, reasoning_effort="low")) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
    assert r.status_code == 200, r.text
    sent = f.requests[0]
    assert sent["max_completion_tokens"] == 4096 and sent["reasoning_effort"] == "low"
    assert "max_tokens" not in sent and "temperature" not in sent and sent["model"] == model


@pytest.mark.parametrize("model", CHAT)
async def test_chat_models_keep_max_tokens_and_temperature(
    fake: tuple[FakeOpenAI, str], model: str
) -> None:
    f, url = fake
    async with gateway(settings(url, openai_model=model)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
    assert r.status_code == 200, r.text
    sent = f.requests[0]
    assert sent["max_tokens"] == 512 and sent["temperature"] == 0
    assert "max_completion_tokens" not in sent and "reasoning_effort" not in sent


async def test_reasoning_rules_by_configuration(fake: tuple[FakeOpenAI, str]) -> None:
    """A model name that says nothing (a fine-tune, a local server) follows the setting."""
    f, url = fake
    s = settings(url, openai_model="ft:my-distilled-r1", openai_reasoning=True)
    async with gateway(s) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
        assert r.status_code == 200 and "max_tokens" not in f.requests[0]
    s = settings(url, openai_model="o3", openai_reasoning=False)  # forced to chat: the API says no
    async with gateway(s) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
    assert r.status_code == 502 and "Use 'max_completion_tokens' instead" in r.json()["detail"]


async def test_upstream_503_is_a_503_with_its_retry_after(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    f.script = [overloaded(retry_after="45")]  # beyond upstream_max_retry_after_s: not waited
    async with gateway(settings(url)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
        assert r.status_code == 503 and r.headers["retry-after"] == "45" and f.calls == 1
        assert "overloaded" in r.json()["detail"]
        f.script = [overloaded("1"), Reply(body=completion(json.dumps(answer_body())))]
        r = await client.post("/v1/direction", json=request(IMAGE, instruction="push it"))
    assert r.status_code == 200 and f.calls == 3  # a short Retry-After is waited for, then ok
    assert f.times[2] - f.times[1] >= 0.95


def answer_body() -> dict[str, Any]:
    return {"target": "cube", "reasoning": "ahead", "dx": 1, "dy": 0, "dz": 0,
            "rx": 0, "ry": 0, "rz": 0, "g": 0}  # fmt: skip


async def test_sdk_retry_headers_are_obeyed(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    stop = Reply(500, {"error": {"message": "do not retry"}}, {"x-should-retry": "false"})
    f.script = [stop]
    async with gateway(settings(url)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
        assert r.status_code == 502 and f.calls == 1 and "do not retry" in r.json()["detail"]
        slow = rate_limited("0")
        slow.headers["retry-after-ms"] = "400"
        f.script = [slow]
        r = await client.post("/v1/direction", json=request(IMAGE, instruction="push it"))
    assert r.status_code == 200 and f.calls == 3 and f.times[2] - f.times[1] >= 0.38


async def test_half_open_breaker_admits_exactly_one_trial(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    s = settings(url, upstream_retries=0, breaker_threshold=1, breaker_reset_s=0.2)
    f.script = [Reply(500, {"error": {"message": "down"}})]
    slow = answer_for
    f.default = lambda body: Reply(body=slow(body).body, delay_s=0.5)
    async with gateway(s) as (_, client):
        r = await client.post("/v1/switch", json=request(IMAGE, goal_image=IMAGE))
        assert r.status_code == 502 and f.calls == 1  # the breaker is open now
        await asyncio.sleep(0.25)  # half-open
        bodies = [request(IMAGE, goal_image=IMAGE, instruction=f"push {i}") for i in range(10)]
        rs = await asyncio.gather(*(client.post("/v1/switch", json=b) for b in bodies))
        codes = sorted(r.status_code for r in rs)
        assert codes == [200] + [503] * 9 and f.calls == 2
        assert all(int(r.headers["retry-after"]) >= 1 for r in rs if r.status_code == 503)
        assert all("circuit open" in r.json()["detail"] for r in rs if r.status_code == 503)
        r = await client.post("/v1/switch", json=request(IMAGE, goal_image=IMAGE))
    assert r.status_code == 200 and f.calls == 3  # the trial succeeded: closed again


@pytest.mark.parametrize(
    "body",
    ["[]", "null", '{"choices": []}', '{"choices": [{"message": {}}]}', '{"id": 1}',
     '{"choices": [{"message": {"content": 7}, "finish_reason": "stop"}]}'],
)  # fmt: skip
@pytest.mark.filterwarnings("ignore:Pydantic serializer warnings")  # the SDK re-dumps the int
async def test_malformed_completions_are_a_502_never_a_500(
    fake: tuple[FakeOpenAI, str], body: str
) -> None:
    f, url = fake
    f.script = [Reply(200, body)]
    async with gateway(settings(url, upstream_retries=0)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
    assert r.status_code == 502 and r.headers["content-type"] == "application/problem+json"
    assert r.json()["detail"].startswith("openai: ")
