"""``openai``: any OpenAI-compatible chat-completions server (GPT-4V/4o, Qwen-VL behind vLLM).

Images go as base64 PNG data URLs; the answer's JSON schema goes as ``response_format`` when the
server supports structured output, and is parsed robustly otherwise (fences, trailing text). An
invalid answer gets one re-ask that says what was wrong; a second one is a 502 that says why.
"""

from __future__ import annotations

import base64
import logging
import os
import time
from typing import Annotated, Any

import httpx
import orjson
from pydantic import BaseModel, Field, ValidationError

from services.common.gateway_api import DecomposeResult, DirectionResult, SwitchResult
from services.common.http import make_client
from services.common.schemas import Box
from services.vlm_gateway.backends.base import Answer, Detected, Located, Prepared, register
from services.vlm_gateway.jsonparse import NoJSONError, extract_json
from services.vlm_gateway.prompts import PromptRegistry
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

log = logging.getLogger(__name__)


Finite = Annotated[float, Field(allow_inf_nan=False)]


class BoxOut(BaseModel):
    label: str = ""
    bbox: list[Finite] = Field(min_length=4, max_length=4)
    score: Finite = 1.0


class LocalizeOut(BaseModel):
    current_subtask: str = ""
    end_effector: BoxOut | None
    sub_goal: BoxOut | None
    interference: list[BoxOut] = Field(default_factory=list)


class NamesOut(BaseModel):
    current_subtask: str = ""
    sub_goal: str = Field(min_length=1)
    interference: list[str] = Field(default_factory=list)
    g: int = Field(ge=0, le=1)


class DetectOut(BaseModel):
    objects: list[BoxOut] = Field(default_factory=list)


OUTPUT_MODELS: dict[str, type[BaseModel]] = {
    "direction": DirectionResult,
    "localize": LocalizeOut,
    "name_targets": NamesOut,
    "switch": SwitchResult,
    "decompose": DecomposeResult,
    "detect": DetectOut,
}
UpstreamStats = Any  # a callable(kind, seconds) the gateway passes to count calls


def data_url(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


class OpenAIBackend:
    """A reasoner (every prompt) and a locator (the detect prompt) over chat completions."""

    name = "openai"
    reasons = True
    box_convention = "in pixels of the image (origin top-left, x right, y down)"

    def __init__(
        self,
        settings: GatewaySettings,
        base_url: str | None = None,
        model: str | None = None,
        key_env: str | None = None,
        structured: bool | None = None,
    ) -> None:
        self.settings = settings
        self.base_url = (base_url or settings.openai_base_url).rstrip("/")
        self.model = model or settings.openai_model
        self.key_env = settings.openai_key_env if key_env is None else key_env
        self.structured = settings.openai_structured_output if structured is None else structured
        self.prompts = PromptRegistry(pinned=settings.prompt_versions)
        self.policy = RetryPolicy.from_settings(settings)
        self.breaker = CircuitBreaker.from_settings(self.name, settings)
        # retries live in call_with_retries (they honour Retry-After), not in the transport
        self.client = make_client(self.base_url, timeout_s=settings.upstream_timeout_s, retries=0)
        self.on_call: UpstreamStats = lambda kind, seconds: None

    def fingerprint(self, endpoint: str) -> str:
        versions = ",".join(f"{p}.v{self.prompts.get(p).version}" for p in self.prompts.ids())
        s = self.settings
        return (
            f"{self.name}|{self.base_url}|{self.model}|t={s.temperature}|max={s.max_tokens}"
            f"|structured={self.structured}|detail={s.openai_image_detail}|{versions}"
        )

    def _key(self) -> str | None:
        if not self.key_env:
            return None
        key = os.environ.get(self.key_env)
        if not key:
            raise MissingKeyError(self.key_env, self.name)
        return key

    def _image_part(self, png: bytes) -> dict[str, Any]:
        return {
            "type": "image_url",
            "image_url": {"url": data_url(png), "detail": self.settings.openai_image_detail},
        }

    def messages(
        self, prompt_id: str, p: Prepared, values: dict[str, str]
    ) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
        prompt = self.prompts.get(prompt_id)
        w, h = p.size
        system, user = prompt.render(
            width=str(w), height=str(h), box_convention=self.box_convention, **values
        )
        content: list[dict[str, Any]] = [{"type": "text", "text": user}]
        for png in (p.image_png, p.goal_png):
            if png is not None:
                content.append(self._image_part(png))
        msgs: list[dict[str, Any]] = [{"role": "user", "content": content}]
        if system:
            msgs.insert(0, {"role": "system", "content": system})
        return msgs, prompt.schema

    async def chat(
        self, messages: list[dict[str, Any]], schema: dict[str, Any] | None, name: str
    ) -> str:
        """One completion (with retries); returns the assistant's text."""
        key = self._key()
        body: dict[str, Any] = {
            "model": self.model,
            "messages": messages,
            "temperature": self.settings.temperature,
            "max_tokens": self.settings.max_tokens,
        }
        if self.structured and schema is not None and schema.get("type") == "object":
            body["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": name, "schema": schema, "strict": True},
            }
        headers = {"Authorization": f"Bearer {key}"} if key else {}

        async def once() -> str:
            t0 = time.perf_counter()
            try:
                r = await self.client.post("/chat/completions", json=body, headers=headers)
            except httpx.HTTPError as e:
                self.on_call("error", time.perf_counter() - t0)
                raise classify_exception(e, self.name) from e
            self.on_call("ok" if r.status_code < 300 else "error", time.perf_counter() - t0)
            err = classify_response(r, self.name)
            if err is not None:
                raise err
            try:
                return str(r.json()["choices"][0]["message"]["content"] or "")
            except (ValueError, KeyError, IndexError, TypeError) as e:
                raise UpstreamError("bad_output", f"{self.name}: malformed completion body") from e

        return await call_with_retries(once, self.policy, self.breaker)

    async def ask(self, prompt_id: str, p: Prepared, values: dict[str, str]) -> Answer:
        msgs, schema = self.messages(prompt_id, p, values)
        out_model = OUTPUT_MODELS[prompt_id]
        prompt = self.prompts.get(prompt_id)
        why = ""
        for attempt in range(2):
            text = await self.chat(msgs, schema, prompt_id)
            try:
                parsed = out_model.model_validate(extract_json(text))
            except (NoJSONError, ValidationError) as e:
                why = _why(e)
                log.info("invalid model answer", extra={"prompt": prompt_id, "attempt": attempt})
                msgs = [
                    *msgs,
                    {"role": "assistant", "content": text},
                    {
                        "role": "user",
                        "content": f"That answer is invalid ({why}). Reply with only the JSON "
                        f"object, matching this schema: {orjson.dumps(schema).decode()}",
                    },
                ]
                continue
            return Answer(parsed, text, self.model, prompt.id, prompt.version)
        raise UpstreamError("bad_output", f"{self.name}: invalid answer after one re-ask: {why}")

    def to_pixels(
        self, bbox: list[float], size: tuple[int, int]
    ) -> tuple[float, float, float, float]:
        """Model box → pixels of the sent image (identity here; Qwen formats override)."""
        return bbox[0], bbox[1], bbox[2], bbox[3]

    def box(self, b: BoxOut, size: tuple[int, int], label: str | None = None) -> Box:
        w, h = size
        x1, y1, x2, y2 = self.to_pixels(b.bbox, size)
        x1, x2 = sorted((min(max(x1, 0.0), w), min(max(x2, 0.0), w)))
        y1, y2 = sorted((min(max(y1, 0.0), h), min(max(y2, 0.0), h)))
        score = min(max(b.score, 0.0), 1.0)
        return Box(x1=x1, y1=y1, x2=x2, y2=y2, label=label or b.label, score=score)

    async def locate(self, p: Prepared, phrases: list[str], threshold: float) -> Located:
        ans = await self.ask("detect", p, {"phrases": ", ".join(phrases)})
        assert isinstance(ans.result, DetectOut)
        found: dict[str, list[Detected]] = {ph: [] for ph in phrases}
        for obj in ans.result.objects:
            ph = _match_phrase(obj.label, phrases)
            if ph is not None and obj.score >= threshold:
                found[ph].append(Detected(self.box(obj, p.size, ph)))
        return Located(found, ans.raw, ans.model, ans.prompt_id, ans.prompt_version)

    async def aclose(self) -> None:
        await self.client.aclose()


def _match_phrase(label: str, phrases: list[str]) -> str | None:
    low = label.strip().lower()
    for ph in phrases:
        if ph.lower() == low:
            return ph
    for ph in phrases:
        if ph.lower() in low or low in ph.lower():
            return ph
    return None


def _why(e: Exception) -> str:
    if isinstance(e, ValidationError):
        err = e.errors()[0]
        where = ".".join(str(x) for x in err.get("loc", ()))
        return f"{where}: {err.get('msg')}" if where else str(err.get("msg"))
    return str(e)


register("openai")(OpenAIBackend)
