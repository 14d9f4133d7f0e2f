"""The backend interface: a *reasoner* answers the paper's prompts, a *locator* finds boxes.

``openai`` and ``qwen`` are both (they answer every prompt, boxes included); ``dinox``,
``local`` and ``oracle`` are locators, paired with the rule-based reasoner of :mod:`rules`.
A chain ``"a>b"`` lets reasoner ``a`` name the targets and locator ``b`` localise them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from pydantic import BaseModel

from services.common.gateway_api import GatewayRequest
from services.common.geometry import Camera
from services.common.schemas import Box
from services.vlm_gateway.reliability import UpstreamError


@dataclass
class Prepared:
    """A request with its images decoded once (the cache key hashes these bytes)."""

    req: GatewayRequest
    endpoint: str
    image: np.ndarray | None = None
    image_png: bytes | None = None
    goal: np.ndarray | None = None
    goal_png: bytes | None = None
    depth: np.ndarray | None = None
    camera: Camera | None = None
    achieved: list[str] = field(default_factory=list)
    hints: dict[str, bool | int | float | str] = field(default_factory=dict)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the observation."""
        if self.image is None:
            return (0, 0)
        return int(self.image.shape[1]), int(self.image.shape[0])


@dataclass
class Answer:
    """A backend's validated answer and how it was obtained."""

    result: BaseModel
    raw: str
    model: str
    prompt_id: str
    prompt_version: int


@dataclass
class Detected:
    box: Box
    mask: np.ndarray | None = None  # H×W bool when the locator segments


@dataclass
class Located:
    """Boxes for requested phrases (in request order) plus the raw upstream text."""

    found: dict[str, list[Detected]]
    raw: str
    model: str
    prompt_id: str
    prompt_version: int


class Backend(Protocol):
    name: str
    model: str
    reasons: bool
    """Answers the full prompts (direction, localize, switch, decompose, name_targets)."""

    def fingerprint(self, endpoint: str) -> str:
        """Model, prompt id+version and decoding parameters: part of the cache key."""
        ...

    async def locate(self, p: Prepared, phrases: list[str], threshold: float) -> Located:
        """Boxes of each phrase in the observation."""
        ...

    async def ask(self, prompt_id: str, p: Prepared, values: dict[str, str]) -> Answer:
        """Answer one prompt template (reasoners only)."""
        ...

    async def aclose(self) -> None: ...


def finite_numbers(values: Any, n: int = 4) -> list[float] | None:
    """``values`` as ``n`` finite floats, or None (model and API output is untrusted)."""
    if not isinstance(values, list | tuple) or len(values) != n:
        return None
    try:
        out = [float(v) for v in values]
    except (TypeError, ValueError):
        return None
    return out if all(math.isfinite(v) for v in out) else None


BOX_SLACK_PX = 1.0
"""Edge-vs-pixel-centre conventions differ by up to a pixel; beyond that a box is wrong."""


def box_in_image(
    xyxy: tuple[float, float, float, float],
    size: tuple[int, int],
    label: str,
    score: float,
    where: str,
) -> Box:
    """An upstream box in pixels, or a 502 when it lies outside the image (never clipped to fit:
    a box off the frame means a wrong coordinate convention, not a nearly right answer)."""
    w, h = size
    x1, x2 = sorted(xyxy[0::2])
    y1, y2 = sorted(xyxy[1::2])
    s = BOX_SLACK_PX
    if x1 < -s or y1 < -s or x2 > w + s or y2 > h + s:
        coords = ", ".join(f"{v:.1f}" for v in (x1, y1, x2, y2))
        raise UpstreamError(
            "bad_output",
            f"{where}: box of {label!r} [{coords}] lies outside the {w}x{h} image",
        )
    return Box(
        x1=min(max(x1, 0.0), w), y1=min(max(y1, 0.0), h),
        x2=min(max(x2, 0.0), w), y2=min(max(y2, 0.0), h), label=label, score=score,
    )  # fmt: skip


BackendFactory = Callable[[Any], Backend]
BACKENDS: dict[str, BackendFactory] = {}


def register(name: str) -> Callable[[BackendFactory], BackendFactory]:
    def deco(factory: BackendFactory) -> BackendFactory:
        BACKENDS[name] = factory
        return factory

    return deco
