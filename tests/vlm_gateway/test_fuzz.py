"""Whatever arrives, the gateway answers 200 or a 4xx problem — never a 500 (property tests)."""

from __future__ import annotations

import base64
from collections.abc import Iterator

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.common.codecs import encode_png
from services.vlm_gateway.app import create_app

ENDPOINTS = ["direction", "localize", "switch", "decompose", "detect"]
WORDS = [
    "put",
    "the",
    "cube",
    "in",
    "bowl",
    "push",
    "red",
    "button",
    "then",
    "wipe",
    "spill",
    "towel",
    "avoid",
    "bottle",
    "peach",
    "plate",
    "top",
    "left",
    "corner",
    "board",
    "it",
    ",",
    "and",
]


@st.composite
def images(draw: st.DrawFn) -> str:
    kind = draw(st.sampled_from(["pixels", "bytes", "text"]))
    if kind == "pixels":
        h, w = draw(st.integers(1, 24)), draw(st.integers(1, 24))
        seed = draw(st.integers(0, 2**16))
        img = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
        return encode_png(img)
    if kind == "bytes":
        return base64.b64encode(draw(st.binary(max_size=64))).decode()
    return draw(st.text(max_size=16)) or "x"


@pytest.fixture(scope="module", name="client")
def _client() -> Iterator[TestClient]:
    with TestClient(create_app(redis_url=None)) as c:
        yield c


@settings(
    max_examples=80,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(
    endpoint=st.sampled_from(ENDPOINTS),
    image=images(),
    words=st.lists(st.sampled_from(WORDS), max_size=12),
    achieved=st.lists(st.one_of(st.text(max_size=8), st.just({"grasped": True})), max_size=3),
    prompt=st.text(min_size=1, max_size=20),
)
def test_no_input_makes_a_500(
    client: TestClient, endpoint: str, image: str, words: list[str], achieved: list, prompt: str
) -> None:
    body = {"image": image, "instruction": " ".join(words) or "push", "achieved": achieved}
    if endpoint == "detect":
        body["prompt"] = prompt
    r = client.post(f"/v1/{endpoint}", json=body, headers={"Cache-Control": "no-store"})
    assert r.status_code == 200 or 400 <= r.status_code < 500, (r.status_code, r.text)
    if r.status_code != 200:
        assert r.headers["content-type"] == "application/problem+json"
