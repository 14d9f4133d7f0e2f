"""Input limits and bad input: 413/422 problem+json, never a 500."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from services.common.codecs import encode_npy_b64, encode_png_bytes
from services.vlm_gateway.settings import GatewaySettings
from tests.vlm_gateway.conftest import gateway, png, request, scene_image

PROBLEM = "application/problem+json"
IMAGE = png(scene_image())
TRUNCATED = base64.b64encode(encode_png_bytes(np.zeros((8, 8, 3), np.uint8))[:40]).decode()


def _bomb_header(w: int, h: int) -> str:
    """A PNG whose header claims a huge canvas (a decompression bomb's calling card)."""
    real = bytearray(encode_png_bytes(np.zeros((8, 8, 3), np.uint8)))
    real[16:20], real[20:24] = w.to_bytes(4, "big"), h.to_bytes(4, "big")
    return base64.b64encode(bytes(real)).decode()


@pytest.mark.parametrize(
    ("body", "status", "says"),
    [
        (request(_bomb_header(50000, 50000)), 413, "exceeds the limit"),
        (request(png(np.zeros((300, 10, 3), np.uint8))), 413, "per side"),
        (request("not base64!!"), 422, "base64"),
        (request(base64.b64encode(b"GIF89a not a png at all").decode()), 422, "not a PNG"),
        (request(TRUNCATED), 422, "corrupt"),
        (request(IMAGE, "x" * 301), 422, "longer than the limit"),
        (request(IMAGE, backend="gpt-9"), 422, "unknown backend"),
        (request(IMAGE, backend="dinox>local"), 422, "cannot reason"),
        (request(IMAGE, depth=encode_npy_b64(np.ones((4, 4), np.float32))), 422, "depth is"),
        (request(IMAGE, depth=encode_npy_b64(np.ones((128, 128), np.int32))), 422, "dtype"),
        (request(IMAGE, world_T_cam=np.eye(4).tolist()), 422, "go together"),
        (request(IMAGE, "dance a little"), 422, "no skill serves"),
        (request(IMAGE, "the sky is blue"), 422, "names no object"),
        (request(IMAGE, task="juggling"), 422, "unknown task"),
        ({"instruction": "push the red button"}, 422, "image"),
        ({**request(IMAGE), "colour": "red"}, 422, "colour"),
    ],
)  # fmt: skip
async def test_bad_input_is_a_problem(body: dict, status: int, says: str) -> None:
    s = GatewaySettings(max_image_side=256, max_text_chars=300, max_image_pixels=256 * 256)
    async with gateway(s) as (_, client):
        r = await client.post("/v1/localize", json=body)
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == PROBLEM and says in r.json()["detail"]


async def test_oversized_body_is_413() -> None:
    s = GatewaySettings(max_body_bytes=4096)
    async with gateway(s) as (_, client):
        r = await client.post(
            "/v1/localize",
            json=request(
                png(np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8))
            ),
        )
    assert r.status_code == 413 and r.headers["content-type"] == PROBLEM


async def test_detect_needs_phrases() -> None:
    async with gateway() as (_, client):
        r = await client.post("/v1/detect", json=request(IMAGE, prompt=" . . "))
    assert r.status_code == 422 and "no phrase" in r.json()["detail"]


def test_bad_backend_configuration_fails_at_start() -> None:
    from services.common.problems import ProblemError
    from services.common.service import ServiceMetrics
    from services.vlm_gateway.cache import LRUStore
    from services.vlm_gateway.gateway import Gateway

    with pytest.raises(ProblemError, match="unknown backend"):
        Gateway(GatewaySettings(localize_backend="nope"), LRUStore(), ServiceMetrics("t"))


ENDPOINTS = ["direction", "localize", "switch", "decompose", "detect"]
HUGE = 2**64


@pytest.mark.parametrize("endpoint", ENDPOINTS)
async def test_integers_beyond_64_bits_are_no_500(endpoint: str) -> None:
    extra = {"prompt": "cube . bowl"} if endpoint == "detect" else {}
    async with gateway() as (_, client):
        for body in (
            request(IMAGE, achieved=[{"grasped": HUGE}], **extra),
            request(IMAGE, achieved=["1" * 5000, "²"], **extra),
            request(IMAGE, subtask_index=HUGE, **extra),
        ):
            r = await client.post(f"/v1/{endpoint}", json=body)
            assert r.status_code in (200, 422), r.text
            assert r.status_code == 200 or r.headers["content-type"] == PROBLEM


def _camera(**change: object) -> dict[str, object]:
    from services.common.geometry import intrinsics_from_fov, look_at

    K = intrinsics_from_fov(128, 128, 60.0).tolist()
    T = look_at(np.array([1.0, 0.0, 0.8]), np.array([0.4, 0.0, 0.0])).tolist()
    depth = encode_npy_b64(np.full((128, 128), 1.0, np.float32))
    return {"intrinsics": K, "world_T_cam": T, "depth": depth, **change}


@pytest.mark.parametrize(
    ("camera", "says"),
    [
        (_camera(intrinsics=[[0.0] * 3] * 3), "focal"),
        (_camera(intrinsics=[[np.nan] * 3] * 3), "finite"),
        (_camera(world_T_cam=[[0.0] * 4] * 4), "rigid"),
        (_camera(world_T_cam=[[1e308] * 4] * 4), "rigid"),
    ],
)
async def test_garbage_cameras_are_422_not_nan_reasoning(camera: dict, says: str) -> None:
    async with gateway() as (_, client):
        for endpoint in ("localize", "direction"):
            body = json.dumps(request(IMAGE, **camera))  # NaN as JSON's NaN, as Python sends it
            r = await client.post(
                f"/v1/{endpoint}", content=body, headers={"content-type": "application/json"}
            )
            assert r.status_code == 422, r.text
            assert says in r.json()["detail"]
        r = await client.post("/v1/localize", json=request(IMAGE, **_camera()))
        assert r.status_code == 200 and "nan" not in r.text.lower()


async def test_subtask_index_beyond_the_plan_is_422() -> None:
    async with gateway() as (_, client):
        r = await client.post("/v1/localize", json=request(IMAGE, subtask_index=99))
        assert r.status_code == 422 and "subtask_index 99" in r.json()["detail"]
        r = await client.post("/v1/localize", json=request(IMAGE, subtask_index=1))
        assert r.status_code == 200, r.text
