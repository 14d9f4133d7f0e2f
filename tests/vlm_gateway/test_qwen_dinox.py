"""Qwen-VL box formats (through an OpenAI-compatible fake, as vLLM serves them) and DINO-X."""

from __future__ import annotations

import json
from typing import Any

import pytest

from services.vlm_gateway.backends.qwen import smart_resize
from services.vlm_gateway.settings import GatewaySettings
from tests.vlm_gateway.conftest import gateway, png, request, scene_image
from tests.vlm_gateway.fakes import FakeDinoX, FakeOpenAI, Reply, completion, serve

W, H = 100, 60  # not multiples of 28: the Qwen2.5 resize rule matters
IMAGE = png(scene_image(W, H, {"cube": (10, 10, 20, 20)}))
# a cube at x 25..50, y 15..30 of the 100×60 image, in each version's coordinates
ANSWERS = {
    "qwen_vl": "<ref>orange cube</ref><box>(250,250),(500,500)</box>".replace(
        "(250,250),(500,500)", f"({round(25 / W * 1000)},{round(15 / H * 1000)}),"
        f"({round(50 / W * 1000)},{round(30 / H * 1000)})"
    ),
    "qwen2_vl": "<|object_ref_start|>orange cube<|object_ref_end|>"
    "<|box_start|>(250,250),(500,500)<|box_end|>",
    "qwen2_5_vl": '```json\n[{"bbox_2d": [28, 14, 56, 28], "label": "orange cube"}]\n```',
    "qwen3_vl": '[{"bbox_2d": [250, 250, 500, 500], "label": "orange cube"}]',
}  # fmt: skip


def test_smart_resize_snaps_to_multiples_of_28_within_the_budget() -> None:
    assert smart_resize(60, 100) == (56, 112)
    h, w = smart_resize(1080, 1920, max_pixels=1280 * 28 * 28)
    assert h % 28 == 0 and w % 28 == 0 and h * w <= 1280 * 28 * 28
    h, w = smart_resize(20, 20, min_pixels=56 * 56)
    assert h * w >= 56 * 56


@pytest.mark.parametrize("fmt", list(ANSWERS))
async def test_qwen_box_formats_map_to_original_pixels(fmt: str) -> None:
    fake = FakeOpenAI(lambda body: Reply(body=completion(ANSWERS[fmt], model="qwen")))
    with serve(fake.app) as url:
        s = GatewaySettings(backend="qwen", qwen_base_url=f"{url}/v1", qwen_format=fmt)  # type: ignore[arg-type]
        async with gateway(s) as (_, client):
            r = await client.post("/v1/detect", json=request(IMAGE, prompt="orange cube"))
    assert r.status_code == 200, r.text
    (box,) = r.json()["result"]["boxes"]
    want = {
        "qwen_vl": (25, 15, 50, 30),
        "qwen2_vl": (25, 15, 50, 30),
        "qwen2_5_vl": (28 * W / 112, 14 * H / 56, 56 * W / 112, 28 * H / 56),
        "qwen3_vl": (25, 15, 50, 30),
    }[fmt]
    got = (box["x1"], box["y1"], box["x2"], box["y2"])
    assert got == pytest.approx(want, abs=0.1), (fmt, got)
    assert box["label"] == "orange cube" and r.json()["prompt_id"] == f"ground_{fmt}"
    assert "authorization" not in fake.headers[0]  # vLLM needs no key unless configured


async def test_qwen_answers_the_json_prompts_in_its_grid() -> None:
    answer = json.dumps({
        "current_subtask": "pick",
        "end_effector": {"label": "gripper", "bbox": [0, 0, 500, 500]},
        "sub_goal": {"label": "cube", "bbox": [500, 500, 1000, 1000]},
        "interference": [],
    })  # fmt: skip
    fake = FakeOpenAI(lambda body: Reply(body=completion(answer)))
    with serve(fake.app) as url:
        s = GatewaySettings(backend="qwen", qwen_base_url=f"{url}/v1", qwen_format="qwen2_vl")
        async with gateway(s) as (_, client):
            r = await client.post("/v1/localize", json=request(IMAGE))
    res = r.json()["result"]
    assert (res["sub_goal"]["x1"], res["sub_goal"]["y2"]) == (
        pytest.approx(W / 2),
        pytest.approx(H),
    )
    assert "0-1000 grid" in fake.requests[0]["messages"][-1]["content"][0]["text"]
    assert "response_format" not in fake.requests[0]


def _dinox(url: str, **kw: Any) -> GatewaySettings:
    return GatewaySettings(
        backend="dinox", dinox_base_url=url, dinox_key_env="VLMGW_TEST_DINOX", dinox_poll_s=0.01,
        upstream_backoff_s=0.01, **kw,
    )  # fmt: skip


@pytest.fixture(autouse=True)
def token(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VLMGW_TEST_DINOX", "dx-secret")


async def test_dinox_submits_polls_and_returns_pixel_boxes() -> None:
    dino = FakeDinoX([
        {"category": "orange cube", "score": 0.8, "bbox": [25, 15, 50, 30]},
        {"category": "blue bowl", "score": 0.1, "bbox": [1, 1, 5, 5]},
    ], polls_before_done=3)  # fmt: skip
    with serve(dino.app) as url:
        async with gateway(_dinox(url)) as (_, client):
            r = await client.post(
                "/v1/detect", json=request(IMAGE, prompt="orange cube . blue bowl")
            )
    assert r.status_code == 200, r.text
    boxes = r.json()["result"]["boxes"]
    assert [(b["label"], b["x2"], b["score"]) for b in boxes] == [("orange cube", 50, 0.8)]
    sent = dino.submits[0]
    assert sent["model"] == "DINO-X-1.0" and sent["prompt"] == {
        "type": "text",
        "text": "orange cube.blue bowl",
    }
    assert sent["image"].startswith("data:image/png;base64,") and sent["targets"] == ["bbox"]
    assert list(dino.polls.values()) == [4]


async def test_garbage_boxes_are_dropped_not_500() -> None:
    junk = (
        '[{"bbox_2d": ["a", 1, 2, 3], "label": "x"}, {"bbox_2d": [1, 2]}, "nope",'
        ' {"bbox_2d": [NaN, 1, 2, 3]}]'
    )
    fake = FakeOpenAI(lambda body: Reply(body=completion(junk)))
    objects = [
        {"category": "cube", "score": "high", "bbox": [1, 2, 3, 4]},
        "junk",
        {"category": "cube", "score": 0.9, "bbox": None},
    ]
    dino = FakeDinoX(objects, polls_before_done=0)  # type: ignore[arg-type]
    with serve(fake.app) as url, serve(dino.app) as durl:
        s = GatewaySettings(backend="qwen", qwen_base_url=f"{url}/v1", dinox_base_url=durl,
                            dinox_key_env="VLMGW_TEST_DINOX", dinox_poll_s=0.01)  # fmt: skip
        async with gateway(s) as (_, client):
            r = await client.post("/v1/detect", json=request(IMAGE, prompt="cube"))
            assert r.status_code == 200 and r.json()["result"]["boxes"] == []
            body = request(IMAGE, prompt="cube", backend="dinox")
            r = await client.post("/v1/detect", json=body)
            assert r.status_code == 200 and r.json()["result"]["boxes"] == []


async def test_dinox_failed_task_deadline_and_missing_token(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    dino = FakeDinoX([], polls_before_done=1)
    dino.fail = True
    with serve(dino.app) as url:
        async with gateway(_dinox(url)) as (_, client):
            r = await client.post("/v1/detect", json=request(IMAGE, prompt="cube"))
            assert r.status_code == 502 and "task failed" in r.json()["detail"]
        dino.polls_before_done = 10**6
        async with gateway(_dinox(url, dinox_deadline_s=0.1)) as (_, client):
            r = await client.post("/v1/detect", json=request(IMAGE, prompt="cube"))
            assert r.status_code == 504 and "not done" in r.json()["detail"]
        monkeypatch.delenv("VLMGW_TEST_DINOX")
        async with gateway(_dinox(url)) as (_, client):
            r = await client.post("/v1/detect", json=request(IMAGE, prompt="cube"))
            assert r.status_code == 503 and "VLMGW_TEST_DINOX" in r.json()["detail"]


async def test_dinox_alone_localizes_with_the_local_rules() -> None:
    dino = FakeDinoX([
        {"category": "orange cube", "score": 0.8, "bbox": [25, 15, 50, 30]},
        {"category": "gripper", "score": 0.9, "bbox": [60, 5, 70, 15]},
    ], polls_before_done=0)  # fmt: skip
    with serve(dino.app) as url:
        async with gateway(_dinox(url)) as (_, client):
            r = await client.post(
                "/v1/localize", json=request(IMAGE, "put the orange cube in the blue bowl")
            )
    res = r.json()["result"]
    assert res["sub_goal_name"] == "cube" and res["sub_goal"]["x1"] == 25
    assert res["end_effector"]["x1"] == 60 and res["missing"] == []
