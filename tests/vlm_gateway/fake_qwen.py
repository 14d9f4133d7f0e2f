"""A loopback Qwen2.5-VL host: OpenAI chat completions as vLLM, DashScope, Ollama, llama.cpp
server and LM Studio serve them, with the server-side image processing that moves boxes.

The "model" sees the image after the host's processor: sides snapped to multiples of 28 within
the host's pixel budget (or 448×448 when the request carries ``detail`` and the host reads it as
low resolution), and answers Qwen2.5-VL grounding JSON in pixels of *that* image. A host with a
``key`` answers 401 with DashScope's body without ``Authorization: Bearer <key>``; one with
``models`` answers 404 ``model_not_found`` for other names.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, Response

from tests.vlm_gateway.fakes import completion, data_url_size

TOKEN_PX = 28 * 28
# the processors' budgets as each server documents them (tokens of 28×28 px)
BUDGETS = {
    "vllm": (4 * TOKEN_PX, 16384 * TOKEN_PX),  # Hugging Face preprocessor_config.json
    "dashscope": (4 * TOKEN_PX, 1280 * TOKEN_PX),  # Model Studio default (no high-res flag)
    "ollama": (4 * TOKEN_PX, 1280 * TOKEN_PX),
    "llamacpp": (8 * TOKEN_PX, 4096 * TOKEN_PX),  # mtmd: 8..4096 image tokens
}


def processor_size(w: int, h: int, min_px: int, max_px: int) -> tuple[int, int]:
    """Qwen2-VL image processor's smart resize → (width, height)."""
    rh, rw = max(28, round(h / 28) * 28), max(28, round(w / 28) * 28)
    if rh * rw > max_px:
        beta = math.sqrt(h * w / max_px)
        rh, rw = math.floor(h / beta / 28) * 28, math.floor(w / beta / 28) * 28
    elif rh * rw < min_px:
        beta = math.sqrt(min_px / (h * w))
        rh, rw = math.ceil(h * beta / 28) * 28, math.ceil(w * beta / 28) * 28
    return rw, rh


@dataclass
class FakeQwenHost:
    truth: dict[str, tuple[float, float, float, float]]
    """label → box in pixels of the original image."""
    budget: tuple[int, int] = BUDGETS["vllm"]
    key: str | None = None
    models: tuple[str, ...] = ()
    detail_is_low_res: bool = True
    requests: list[dict[str, Any]] = field(default_factory=list)
    headers: list[dict[str, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.app = FastAPI()
        self.app.post("/v1/chat/completions")(self.chat)
        self.app.post("/compatible-mode/v1/chat/completions")(self.chat)  # DashScope's path

    async def chat(self, request: Request) -> Response:
        body = await request.json()
        self.requests.append(body)
        self.headers.append(dict(request.headers))
        if self.key is not None and request.headers.get("authorization") != f"Bearer {self.key}":
            err = {"message": "Incorrect API key provided. ", "type": "invalid_request_error",
                   "param": None, "code": "invalid_api_key"}  # fmt: skip
            return JSONResponse({"error": err, "request_id": "fake-1"}, 401)
        if self.models and body.get("model") not in self.models:
            err = {"message": f"The model `{body.get('model')}` does not exist or you do not "
                   "have access to it.", "type": "invalid_request_error", "param": None,
                   "code": "model_not_found"}  # fmt: skip
            return JSONResponse({"error": err}, 404)
        parts = body["messages"][-1]["content"]
        image = next(p["image_url"] for p in parts if p["type"] == "image_url")
        w, h = data_url_size(image["url"])
        if self.detail_is_low_res and image.get("detail") in ("low", "auto"):
            rw, rh = 448, 448
        else:
            rw, rh = processor_size(w, h, *self.budget)
        sx, sy = rw / w, rh / h
        answer = [
            {"bbox_2d": [round(x1 * sx), round(y1 * sy), round(x2 * sx), round(y2 * sy)],
             "label": label}
            for label, (x1, y1, x2, y2) in self.truth.items()
        ]  # fmt: skip
        text = f"```json\n{json.dumps(answer)}\n```"
        return JSONResponse(completion(text, model=str(body.get("model"))))
