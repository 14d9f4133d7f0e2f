"""``dinox``: the DINO-X cloud detection API — submit a task, poll its status with a deadline.

``POST /v2/task/dinox/detection`` (header ``Token``) → ``task_uuid``; ``GET
/v2/task_status/{uuid}`` until ``success`` or ``failed``; boxes in absolute pixels of the sent
image. As the official SDK does, an image whose longer side exceeds ``dinox_max_side`` (1536 px)
is downscaled before upload; its boxes are mapped back to the caller's pixels here.
"""

from __future__ import annotations

import asyncio
import os
import time
from typing import Any

import cv2
import httpx
import numpy as np
import orjson

from services.common.codecs import encode_png_bytes
from services.common.http import make_client
from services.vlm_gateway.backends.base import (
    Answer,
    Detected,
    Located,
    Prepared,
    box_in_image,
    finite_numbers,
    register,
)
from services.vlm_gateway.backends.openai import _match_phrase, data_url
from services.vlm_gateway.reliability import (
    CircuitBreaker,
    MissingKeyError,
    RetryPolicy,
    UpstreamError,
    call_with_retries,
    classify_exception,
    classify_response,
)
from services.vlm_gateway.settings import GatewaySettings


def upload_image(image: np.ndarray, png: bytes, max_side: int) -> tuple[bytes, float, float]:
    """(PNG to send, x and y factors from its pixels back to the caller's)."""
    h, w = image.shape[:2]
    if max(w, h) <= max_side:
        return png, 1.0, 1.0
    scale = max_side / max(w, h)
    sw, sh = max(1, round(w * scale)), max(1, round(h * scale))
    small = cv2.resize(image, (sw, sh), interpolation=cv2.INTER_AREA)
    return encode_png_bytes(small), w / sw, h / sh


def _data(body: Any) -> dict[str, Any]:
    """The API wraps answers as ``{"code": 0, "msg": .., "data": {...}}``."""
    data = body.get("data") if isinstance(body, dict) else None
    if isinstance(data, dict):
        return data
    return body if isinstance(body, dict) else {}


class DinoXBackend:
    name = "dinox"
    reasons = False

    def __init__(self, settings: GatewaySettings) -> None:
        self.settings = settings
        self.model = settings.dinox_model
        self.policy = RetryPolicy.from_settings(settings)
        self.breaker = CircuitBreaker.from_settings(self.name, settings)
        self.client = make_client(
            settings.dinox_base_url.rstrip("/"), timeout_s=settings.upstream_timeout_s, retries=0
        )
        self.on_call: Any = lambda kind, seconds: None

    def fingerprint(self, endpoint: str) -> str:
        s = self.settings
        return (
            f"dinox|{s.dinox_base_url}|{self.model}|iou={s.dinox_iou_threshold}"
            f"|max_side={s.dinox_max_side}"
        )

    async def _request(
        self, method: str, url: str, headers: dict[str, str], **kw: Any
    ) -> dict[str, Any]:
        async def once() -> dict[str, Any]:
            t0 = time.perf_counter()
            try:
                r = await self.client.request(method, url, headers=headers, **kw)
            except httpx.HTTPError as e:
                self.on_call("error", time.perf_counter() - t0)
                raise classify_exception(e, self.name) from e
            self.on_call("ok" if r.status_code < 300 else "error", time.perf_counter() - t0)
            err = classify_response(r, self.name)
            if err is not None:
                raise err
            try:
                body = r.json()
            except ValueError as e:
                raise UpstreamError("bad_output", f"{self.name}: answer is not JSON") from e
            if isinstance(body, dict) and body.get("code") not in (None, 0):
                raise UpstreamError(
                    "client", f"{self.name}: API error {body.get('code')}: {body.get('msg')}"
                )
            return _data(body)

        return await call_with_retries(once, self.policy, self.breaker)

    async def locate(self, p: Prepared, phrases: list[str], threshold: float) -> Located:
        key = os.environ.get(self.settings.dinox_key_env)
        if not key:
            raise MissingKeyError(self.settings.dinox_key_env, self.name)
        assert p.image is not None and p.image_png is not None
        png, fx, fy = upload_image(p.image, p.image_png, self.settings.dinox_max_side)
        headers = {"Token": key}
        body = {
            "model": self.model,
            "image": data_url(png),
            "prompt": {"type": "text", "text": ".".join(phrases)},
            "targets": ["bbox"],
            "bbox_threshold": threshold,
            "iou_threshold": self.settings.dinox_iou_threshold,
        }
        submitted = await self._request("POST", "/v2/task/dinox/detection", headers, json=body)
        uuid = submitted.get("task_uuid")
        if not isinstance(uuid, str) or not uuid:
            raise UpstreamError("bad_output", f"{self.name}: no task_uuid in the submit answer")
        deadline = time.monotonic() + self.settings.dinox_deadline_s
        while True:
            status = await self._request("GET", f"/v2/task_status/{uuid}", headers)
            state = status.get("status")
            if state == "success":
                break
            if state == "failed":
                raise UpstreamError("server", f"{self.name}: task failed: {status.get('error')}")
            if time.monotonic() + self.settings.dinox_poll_s > deadline:
                raise UpstreamError(
                    "timeout",
                    f"{self.name}: task not done after {self.settings.dinox_deadline_s:.0f} s",
                    504,
                )
            await asyncio.sleep(self.settings.dinox_poll_s)
        found: dict[str, list[Detected]] = {ph: [] for ph in phrases}
        result = status.get("result")
        objects = result.get("objects") if isinstance(result, dict) else None
        for obj in objects if isinstance(objects, list) else []:
            if not isinstance(obj, dict):
                continue
            ph = _match_phrase(str(obj.get("category", "")), phrases)
            bbox = finite_numbers(obj.get("bbox"))
            score_l = finite_numbers([obj.get("score", 0.0)], 1)
            score = score_l[0] if score_l else -1.0
            if ph is None or bbox is None or score < threshold:
                continue
            x1, y1, x2, y2 = bbox
            xyxy = (x1 * fx, y1 * fy, x2 * fx, y2 * fy)
            box = box_in_image(xyxy, p.size, ph, min(1.0, max(0.0, score)), self.name)
            found[ph].append(Detected(box))
        return Located(found, orjson.dumps(objects).decode(), self.model, "dinox-detection", 1)

    async def ask(self, prompt_id: str, p: Prepared, values: dict[str, str]) -> Answer:
        raise UpstreamError("client", "dinox only detects; chain it after a reasoner", 422)

    async def aclose(self) -> None:
        await self.client.aclose()


register("dinox")(DinoXBackend)
