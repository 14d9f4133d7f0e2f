"""Host presets (DashScope, vLLM, Ollama, llama.cpp, LM Studio), Qwen's box frames, boxes off
the image, and DINO-X's downscale — against fakes that process images as those servers do."""

from __future__ import annotations

import pytest

from services.vlm_gateway.hosts import HOSTS
from services.vlm_gateway.settings import GatewaySettings
from tests.vlm_gateway.conftest import gateway, png, request, scene_image
from tests.vlm_gateway.fake_qwen import BUDGETS, FakeQwenHost
from tests.vlm_gateway.fakes import FakeDinoX, FakeOpenAI, Reply, completion, serve

CUBE = (820.0, 410.0, 1010.0, 590.0)  # in pixels of the 1280×960 frame
BIG = png(scene_image(1280, 960, {"cube": (820, 410, 1010, 590)}))


def _box(r: dict[str, object]) -> tuple[float, ...]:
    (b,) = r["result"]["boxes"]  # type: ignore[index]
    return (b["x1"], b["y1"], b["x2"], b["y2"])


@pytest.mark.parametrize(
    ("host", "budget"),
    [("vllm", "vllm"), ("dashscope-intl", "dashscope"), ("dashscope-cn", "dashscope"),
     ("ollama", "ollama"), ("llamacpp", "llamacpp"), ("lmstudio", "llamacpp")],
)  # fmt: skip
async def test_each_host_preset_maps_qwen2_5_boxes_back_to_pixels(
    host: str, budget: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    preset = HOSTS[host]
    key = "sk-dash-0123" if preset.key_env else None
    if preset.key_env:
        monkeypatch.setenv(preset.key_env, "sk-dash-0123")
    fake = FakeQwenHost({"orange cube": CUBE}, BUDGETS[budget], key=key, models=(preset.model,))
    with serve(fake.app) as url:
        path = "/compatible-mode/v1" if host.startswith("dashscope") else "/v1"
        s = GatewaySettings(backend="qwen", qwen_host=host, qwen_base_url=url + path)
        async with gateway(s) as (_, client):
            r = await client.post("/v1/detect", json=request(BIG, prompt="orange cube"))
    assert r.status_code == 200, r.text
    assert _box(r.json()) == pytest.approx(CUBE, abs=1.0)
    sent = fake.requests[0]
    assert sent["model"] == preset.model
    assert all("detail" not in p.get("image_url", {}) for p in sent["messages"][-1]["content"])


async def test_a_budget_that_differs_from_the_servers_moves_boxes() -> None:
    """Why the preset carries the budget: the vLLM default against DashScope's processor."""
    fake = FakeQwenHost({"orange cube": CUBE}, BUDGETS["dashscope"])
    with serve(fake.app) as url:
        s = GatewaySettings(backend="qwen", qwen_host="vllm", qwen_base_url=f"{url}/v1")
        async with gateway(s) as (_, client):
            r = await client.post("/v1/detect", json=request(BIG, prompt="orange cube"))
    got = _box(r.json())
    assert max(abs(a - b) for a, b in zip(got, CUBE, strict=True)) > 50


async def test_dashscope_preset_sends_its_key_and_names_the_variable_without_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    fake = FakeQwenHost({"orange cube": CUBE}, BUDGETS["dashscope"], key="sk-dash-0123")
    with serve(fake.app) as url:
        s = GatewaySettings(
            backend="qwen", qwen_host="dashscope-intl", qwen_base_url=f"{url}/compatible-mode/v1"
        )
        monkeypatch.delenv("DASHSCOPE_API_KEY", raising=False)
        async with gateway(s) as (_, client):
            r = await client.post("/v1/detect", json=request(BIG, prompt="orange cube"))
            assert r.status_code == 503 and r.json()["variable"] == "DASHSCOPE_API_KEY"
            monkeypatch.setenv("DASHSCOPE_API_KEY", "sk-wrong")
            r = await client.post("/v1/detect", json=request(BIG, prompt="orange cube"))
            assert r.status_code == 502 and "Incorrect API key provided" in r.json()["detail"]
            monkeypatch.setenv("DASHSCOPE_API_KEY", "sk-dash-0123")
            r = await client.post("/v1/detect", json=request(BIG, prompt="orange cube"))
    assert r.status_code == 200 and fake.headers[-1]["authorization"] == "Bearer sk-dash-0123"


async def test_detail_is_not_sent_to_qwen_hosts_unless_set() -> None:
    fake = FakeQwenHost({"orange cube": CUBE}, BUDGETS["vllm"])  # reads detail as 448×448
    with serve(fake.app) as url:
        s = GatewaySettings(backend="qwen", qwen_base_url=f"{url}/v1")
        async with gateway(s) as (_, client):
            r = await client.post("/v1/detect", json=request(BIG, prompt="orange cube"))
            assert _box(r.json()) == pytest.approx(CUBE, abs=1.0)
        s = GatewaySettings(backend="qwen", qwen_base_url=f"{url}/v1", qwen_image_detail="auto")
        async with gateway(s) as (_, client):
            r = await client.post("/v1/detect", json=request(BIG, prompt="orange cube"))
    assert fake.requests[-1]["messages"][-1]["content"][1]["image_url"]["detail"] == "auto"
    assert _box(r.json()) != pytest.approx(CUBE, abs=5.0)  # what sending it costs


async def test_qwen_vl_v1_boxes_are_on_a_1000_grid() -> None:
    wide = png(scene_image(2000, 400, {"cube": (10, 10, 20, 20)}))
    text = "<ref>orange cube</ref><box>(900,100),(950,900)</box>"
    fake = FakeOpenAI(lambda body: Reply(body=completion(text, model="qwen-vl")))
    with serve(fake.app) as url:
        s = GatewaySettings(backend="qwen", qwen_base_url=f"{url}/v1", qwen_format="qwen_vl")
        async with gateway(s) as (_, client):
            r = await client.post("/v1/detect", json=request(wide, prompt="orange cube"))
    assert _box(r.json()) == pytest.approx((1800, 40, 1900, 360), abs=0.01)


@pytest.mark.parametrize(
    ("backend", "fmt", "answer"),
    [
        ("qwen", "qwen3_vl", '[{"bbox_2d": [100, 100, 1250, 500], "label": "orange cube"}]'),
        ("openai", None, '{"objects": [{"label": "orange cube", "bbox": [20, 80, 300, 95]}]}'),
    ],
)
async def test_boxes_outside_the_image_are_a_502_not_clipped(
    backend: str, fmt: str | None, answer: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("VLMGW_TEST_KEY", "sk-x")
    fake = FakeOpenAI(lambda body: Reply(body=completion(answer)))
    small = png(scene_image())
    with serve(fake.app) as url:
        extra = {"qwen_format": fmt} if fmt else {"openai_key_env": "VLMGW_TEST_KEY"}
        s = GatewaySettings(
            backend=backend, qwen_base_url=f"{url}/v1", openai_base_url=f"{url}/v1", **extra
        )
        async with gateway(s) as (_, client):
            r = await client.post("/v1/detect", json=request(small, prompt="orange cube"))
    assert r.status_code == 502 and "outside the 128x128 image" in r.json()["detail"]
    assert "'orange cube'" in r.json()["detail"]


async def test_dinox_downscales_to_1536_and_maps_boxes_back(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("VLMGW_TEST_DINOX", "dx-secret")
    truth = (1000.0, 400.0, 1200.0, 600.0)  # in the 2000×1000 original

    def objects(w: int, h: int) -> list[dict[str, object]]:
        sx, sy = w / 2000, h / 1000  # the API answers in pixels of what it received
        x1, y1, x2, y2 = truth
        return [{"category": "orange cube", "score": 0.9,
                 "bbox": [x1 * sx, y1 * sy, x2 * sx, y2 * sy]}]  # fmt: skip

    dino = FakeDinoX(objects, polls_before_done=0)
    image = png(scene_image(2000, 1000, {"cube": (1000, 400, 1200, 600)}))
    with serve(dino.app) as url:
        s = GatewaySettings(backend="dinox", dinox_base_url=url, dinox_key_env="VLMGW_TEST_DINOX",
                            dinox_poll_s=0.01)  # fmt: skip
        async with gateway(s) as (_, client):
            r = await client.post("/v1/detect", json=request(image, prompt="orange cube"))
            assert r.status_code == 200, r.text
            assert list(dino.sizes.values()) == [(1536, 768)]
            assert _box(r.json()) == pytest.approx(truth, abs=0.01)
            small = png(scene_image(1536, 600, {"cube": (10, 10, 20, 20)}))
            await client.post("/v1/detect", json=request(small, prompt="orange cube"))
    assert list(dino.sizes.values())[-1] == (1536, 600)  # at the limit: sent as it is
