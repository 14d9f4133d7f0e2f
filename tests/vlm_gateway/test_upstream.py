"""OpenAI, Qwen and DINO-X backends against loopback fakes of their real wire protocols."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from typing import Any

import pytest

from services.common.geometry import look_at
from services.vlm_gateway.settings import GatewaySettings
from tests.vlm_gateway.conftest import gateway, metric, png, request, scene_image
from tests.vlm_gateway.fakes import (
    FakeDinoX,
    FakeOpenAI,
    Reply,
    completion,
    insufficient_quota,
    rate_limited,
    serve,
)

KEY_ENV = "VLMGW_TEST_OPENAI_KEY"
SECRET = "sk-test-0123456789abcdef"
DIRECTION = {"target": "cube", "reasoning": "the cube is ahead", "dx": 1, "dy": -1, "dz": 0,
             "rx": 0, "ry": 0, "rz": 0, "g": 0}  # fmt: skip


def answer_for(body: dict[str, Any]) -> Reply:
    """What a well-behaved VLM says to each of the gateway's prompts."""
    text = json.dumps(body["messages"])
    if "Name, with short noun phrases" in text:
        names = {"current_subtask": "pick the cube", "sub_goal": "orange cube",
                 "interference": ["blue bowl"], "g": 0}  # fmt: skip
        return Reply(body=completion(json.dumps(names)))
    if "movement" in text:
        return Reply(body=completion(json.dumps(DIRECTION)))
    if "Choose the weight w_D" in text:
        return Reply(body=completion('{"w_D": 0.5, "reason": "both"}'))
    if "Split the instruction" in text:
        sub = {"subtasks": [{"verb": "pick", "target": "cube", "destination": None, "avoid": []}]}
        return Reply(body=completion(json.dumps(sub)))
    if "perception module" in text:
        box = {"current_subtask": "pick",
               "end_effector": {"label": "gripper", "bbox": [50, 20, 61, 39]},
               "sub_goal": {"label": "cube", "bbox": [20, 80, 35, 95]},
               "interference": []}  # fmt: skip
        return Reply(body=completion(json.dumps(box)))
    objs = {"objects": [{"label": "orange cube", "bbox": [20, 80, 35, 95], "score": 0.9}]}
    return Reply(body=completion(json.dumps(objs)))


@pytest.fixture
def fake() -> Iterator[tuple[FakeOpenAI, str]]:
    f = FakeOpenAI(answer_for)
    with serve(f.app) as url:
        yield f, url


def settings(url: str, **kw: Any) -> GatewaySettings:
    base: dict[str, Any] = {
        "backend": "openai",
        "openai_base_url": f"{url}/v1",
        "openai_key_env": KEY_ENV,
        "upstream_backoff_s": 0.01,
        "upstream_max_backoff_s": 0.05,
        "upstream_timeout_s": 5.0,
    }
    return GatewaySettings(**{**base, **kw})


@pytest.fixture(autouse=True)
def key(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(KEY_ENV, SECRET)


IMAGE = png(scene_image())


async def test_direction_prompt_carries_images_schema_axes_and_key(
    fake: tuple[FakeOpenAI, str],
) -> None:
    f, url = fake
    pose = look_at([1.25, 0.0, 0.72], [0.5, 0.0, 0.0]).tolist()
    intr = [[100.0, 0, 63.5], [0, 100.0, 63.5], [0, 0, 1]]
    body = request(IMAGE, goal_image=IMAGE, world_T_cam=pose, intrinsics=intr)
    async with gateway(settings(url)) as (_, client):
        r = await client.post("/v1/direction", json=body)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["result"]["dx"] == 1 and out["result"]["dy"] == -1 and out["backend"] == "openai"
    assert (
        out["prompt_id"] == "direction" and out["prompt_version"] == 1 and out["model"] == "gpt-4o"
    )
    sent = f.requests[0]
    assert f.headers[0]["authorization"] == f"Bearer {SECRET}"
    assert sent["response_format"]["type"] == "json_schema"
    assert sent["response_format"]["json_schema"]["strict"] is True
    parts = sent["messages"][-1]["content"]
    urls = [p["image_url"]["url"] for p in parts if p["type"] == "image_url"]
    assert len(urls) == 2 and all(u.startswith("data:image/png;base64,") for u in urls)
    text = parts[0]["text"]
    assert "x points forward (away from the robot base)" in text
    # the camera looks at the robot from the front: +x comes toward it, +y goes to the image right
    assert "+x (forward, away from the robot base) points " in text and "toward the camera" in text
    assert "+y (the robot's left) points to the image right" in text


async def test_fenced_json_with_trailing_text_is_parsed(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    f.script = [
        Reply(body=completion(f"Sure!\n```json\n{json.dumps(DIRECTION)}\n```\nHope it helps."))
    ]
    async with gateway(settings(url)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
    assert r.status_code == 200 and r.json()["result"]["dx"] == 1 and f.calls == 1


async def test_invalid_answer_gets_one_reask_then_502(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    f.script = [Reply(body=completion('{"dx": 7}'))]
    async with gateway(settings(url)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
        assert r.status_code == 200 and f.calls == 2
        reask = f.requests[1]["messages"]
        assert reask[-2] == {"role": "assistant", "content": '{"dx": 7}'}
        assert "invalid" in reask[-1]["content"]
        f.script = [Reply(body=completion("no json here")), Reply(body=completion('{"dx": 1}'))]
        r = await client.post(
            "/v1/direction", json=request(IMAGE, instruction="push the red button")
        )
    assert r.status_code == 502 and r.headers["content-type"] == "application/problem+json"
    assert "invalid answer after one re-ask" in r.json()["detail"] and f.calls == 4


async def test_rate_limit_is_retried_after_retry_after(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    f.script = [rate_limited("1")]
    async with gateway(settings(url)) as (app, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
        assert r.status_code == 200 and f.calls == 2
        assert f.times[1] - f.times[0] >= 0.95  # waited what the server asked for
        assert metric(app, "gateway_upstream_calls_total", backend="openai", outcome="error") == 1


async def test_quota_and_client_errors_are_not_retried(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    f.script = [insufficient_quota()]
    async with gateway(settings(url)) as (app, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
        assert r.status_code == 502 and "insufficient_quota" in r.json()["detail"] and f.calls == 1
        f.script = [Reply(400, {"error": {"message": "bad image", "code": "invalid_image"}})]
        r = await client.post(
            "/v1/direction", json=request(IMAGE, instruction="push the red button")
        )
        detail = r.json()["detail"]
        assert r.status_code == 502 and "(400 invalid_image): bad image" in detail and f.calls == 2
        assert metric(app, "gateway_errors_total", endpoint="direction", kind="quota") == 1


async def test_server_errors_are_retried_then_succeed(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    f.script = [Reply(500, {"error": {"message": "oops"}}), Reply(503, "upstream overloaded")]
    async with gateway(settings(url)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
    assert r.status_code == 200 and f.calls == 3


async def test_malformed_body_is_a_502(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    f.script = [Reply(200, "{not json")]
    async with gateway(settings(url, upstream_retries=0)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
    assert r.status_code == 502 and "malformed" in r.json()["detail"]


async def test_timeouts_are_retried_then_504(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    f.script = [Reply(body=completion("{}"), delay_s=1.0)] * 2
    async with gateway(settings(url, upstream_timeout_s=0.2, upstream_retries=1)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
    assert r.status_code == 504 and "timed out" in r.json()["detail"] and f.calls == 2


async def test_missing_key_is_503_naming_the_variable(
    fake: tuple[FakeOpenAI, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    f, url = fake
    monkeypatch.delenv(KEY_ENV)
    async with gateway(settings(url)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
    assert r.status_code == 503 and KEY_ENV in r.json()["detail"] and f.calls == 0


async def test_key_and_base64_never_reach_logs_or_answers(
    fake: tuple[FakeOpenAI, str], caplog: pytest.LogCaptureFixture
) -> None:
    f, url = fake
    f.script = [rate_limited("0"), Reply(body=completion("garbage"))]
    caplog.set_level(logging.DEBUG)
    async with gateway(settings(url)) as (_, client):
        r = await client.post("/v1/direction", json=request(IMAGE))
    assert r.status_code == 200
    logs = caplog.text + "".join(str(rec.__dict__) for rec in caplog.records)
    assert SECRET not in logs and SECRET not in r.text
    assert IMAGE[:40] not in logs and IMAGE[:40] not in r.text


async def test_circuit_breaker_opens_after_repeated_failures(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    f.default = lambda body: Reply(500, {"error": {"message": "down"}})
    s = settings(url, upstream_retries=0, breaker_threshold=2, breaker_reset_s=60)
    async with gateway(s) as (_, client):
        for i in range(2):
            r = await client.post("/v1/direction", json=request(IMAGE, instruction=f"push {i}"))
            assert r.status_code == 502
        r = await client.post("/v1/direction", json=request(IMAGE, instruction="push 3"))
    assert r.status_code == 503 and "circuit open" in r.json()["detail"] and f.calls == 2
    assert int(r.headers["retry-after"]) > 0


async def test_fallback_backend_answers_and_is_not_cached(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    f.default = lambda body: Reply(500, {"error": {"message": "down"}})
    s = settings(url, upstream_retries=0, fallback_backend="local")
    async with gateway(s) as (_, client):
        r = await client.post("/v1/localize", json=request(IMAGE))
        assert r.status_code == 200
        body = r.json()
        assert body["backend"] == "local" and body["fallback_from"].startswith("openai")
        assert body["result"]["sub_goal_name"] == "cube"
        f.default = answer_for
        r = await client.post("/v1/localize", json=request(IMAGE))
    assert r.json()["backend"] == "openai" and r.json()["cache"] == "miss" and f.calls == 2


async def test_every_endpoint_through_openai(fake: tuple[FakeOpenAI, str]) -> None:
    f, url = fake
    async with gateway(settings(url)) as (_, client):
        r = await client.post("/v1/localize", json=request(IMAGE))
        assert r.json()["result"]["sub_goal"]["x1"] == 20 and r.json()["prompt_id"] == "localize"
        said = {
            "current_subtask": "place the cube in the bowl",
            "end_effector": None,
            "sub_goal": {"label": "bowl", "bbox": [80, 60, 109, 89]},
            "interference": [],
        }
        f.script = [Reply(body=completion(json.dumps(said)))]
        r = await client.post("/v1/localize", json=request(IMAGE, achieved=["pick cube"]))
        res = r.json()["result"]
        assert res["subtask_index"] == 1 and res["subtask"]["verb"] == "place"
        assert res["num_subtasks"] == 2 and res["missing"] == ["end_effector"]
        r = await client.post("/v1/switch", json=request(IMAGE, goal_image=IMAGE))
        assert r.json()["result"]["w_D"] == 0.5
        r = await client.post("/v1/decompose", json={"instruction": "pick up the cube"})
        assert r.json()["result"]["subtasks"][0]["target"] == "cube"
        r = await client.post("/v1/detect", json=request(IMAGE, prompt="orange cube"))
        assert r.json()["result"]["boxes"][0]["score"] == 0.9


async def test_chain_reasoner_names_and_dinox_localises(
    fake: tuple[FakeOpenAI, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    _f, url = fake
    monkeypatch.setenv("VLMGW_TEST_DINOX", "dx-token")
    dino = FakeDinoX([
        {"category": "orange cube", "score": 0.8, "bbox": [20, 80, 35, 95]},
        {"category": "gripper", "score": 0.7, "bbox": [50, 20, 61, 39]},
        {"category": "blue bowl", "score": 0.9, "bbox": [80, 60, 109, 89]},
    ])  # fmt: skip
    with serve(dino.app) as durl:
        s = settings(url, localize_backend="openai>dinox", dinox_base_url=durl,
                     dinox_key_env="VLMGW_TEST_DINOX", dinox_poll_s=0.01)  # fmt: skip
        async with gateway(s) as (_, client):
            r = await client.post("/v1/localize", json=request(IMAGE))
    assert r.status_code == 200, r.text
    res = r.json()["result"]
    assert res["sub_goal_name"] == "orange cube" and res["sub_goal"]["x2"] == 35
    assert res["end_effector"]["x1"] == 50 and res["interference"][0]["label"] == "blue bowl"
    assert r.json()["backend"] == "openai>dinox" and r.json()["model"] == "gpt-4o>DINO-X-1.0"
    assert (
        dino.tokens == ["dx-token"]
        and dino.submits[0]["prompt"]["text"] == "gripper.orange cube.blue bowl"
    )
