"""Shared helpers of the gateway tests: synthetic flat-colour scenes and an in-process gateway."""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi import FastAPI

from services.common.codecs import encode_png
from services.vlm_gateway.app import create_app
from services.vlm_gateway.settings import GatewaySettings

RGB = {
    "gripper": (230, 40, 230),
    "cube": (225, 110, 20),
    "bowl": (40, 80, 230),
    "table": (143, 114, 86),
}


def scene_image(
    w: int = 128, h: int = 128, parts: dict[str, tuple[int, int, int, int]] | None = None
) -> np.ndarray:
    """A table with flat-painted, shaded rectangles (x1, y1, x2, y2 inclusive) per class."""
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = RGB["table"]
    parts = parts or {
        "cube": (20, 80, 35, 95),
        "bowl": (80, 60, 109, 89),
        "gripper": (50, 20, 61, 39),
    }
    for i, (cls, (x1, y1, x2, y2)) in enumerate(parts.items()):
        shade = 0.7 + 0.1 * (i % 3)  # the renderer's ambient + diffuse scaling
        img[y1 : y2 + 1, x1 : x2 + 1] = (np.array(RGB[cls]) * shade).astype(np.uint8)
    return img


def png(img: np.ndarray) -> str:
    return encode_png(img)


@pytest.fixture
def image_b64() -> str:
    return png(scene_image())


@contextlib.asynccontextmanager
async def gateway(
    settings: GatewaySettings | None = None, redis_url: str | None = None
) -> AsyncIterator[tuple[FastAPI, httpx.AsyncClient]]:
    """The gateway app with its lifespan running, and an HTTP client bound to it."""
    app = create_app(settings or GatewaySettings(), redis_url=redis_url)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://gateway") as client:
            yield app, client


def metric(app: FastAPI, name: str, **labels: str) -> float:
    value = app.state.metrics.registry.get_sample_value(name, labels)
    return float(value or 0.0)


def request(
    image: str, instruction: str = "put the orange cube in the blue bowl", **kw: Any
) -> dict[str, Any]:
    return {"image": image, "instruction": instruction, **kw}
