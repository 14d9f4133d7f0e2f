"""``openai``: any OpenAI-compatible chat-completions server (GPT-4V/4o, Qwen-VL behind vLLM).

The official SDK carries the calls (:mod:`.sdk`); the host preset (:mod:`..hosts`) gives base
URL, key variable, model and image ``detail``; the model's family (:mod:`.families`) gives the
decoding parameters. Images go as base64 PNG data URLs; the answer's JSON schema goes as
``response_format`` when the server supports structured output, and is parsed robustly otherwise
(fences, trailing text). An invalid answer gets one re-ask that says what was wrong; a second
one is a 502 that says why. A refusal or a truncated answer is a 502 with the upstream's reason
at once: asking again would pay for the same answer.
"""

from __future__ import annotations

import base64
import logging
import os
from typing import Annotated, Any

import openai
import orjson
from pydantic import BaseModel, Field, ValidationError

from services.common.gateway_api import DecomposeResult, DirectionResult, SwitchResult
from services.common.schemas import Box
from services.vlm_gateway.backends import sdk
from services.vlm_gateway.backends.base import (
    Answer,
    Detected,
    Located,
    Prepared,
    box_in_image,
    register,
)
from services.vlm_gateway.backends.families import decoding
from services.vlm_gateway.jsonparse import NoJSONError, extract_json
from services.vlm_gateway.prompts import PromptRegistry
from services.vlm_gateway.reliability import (
    CircuitBreaker,
    MissingKeyError,
    RetryPolicy,
    UpstreamError,
    guarded,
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
        self, settings: GatewaySettings, host: str = "openai", structured: bool | None = None
    ) -> None:
        self.settings = settings
        self.host = settings.upstream_host(host)
        self.base_url = self.host.base_url.rstrip("/")
        self.model = self.host.model
        self.key_env = self.host.key_env
        self.structured = settings.openai_structured_output if structured is None else structured
        self.prompts = PromptRegistry(pinned=settings.prompt_versions)
        self.policy = RetryPolicy.from_settings(settings)
        self.breaker = CircuitBreaker.from_settings(self.name, settings)
        self.on_call: UpstreamStats = lambda kind, seconds: None
        self.client = sdk.make_client(
            self.base_url, settings.upstream_timeout_s, self.policy, lambda: self.on_call
        )

    def fingerprint(self, endpoint: str) -> str:
        versions = ",".join(f"{p}.v{self.prompts.get(p).version}" for p in self.prompts.ids())
        params = ",".join(f"{k}={v}" for k, v in decoding(self.model, self.settings).items())
        return (
            f"{self.name}|{self.base_url}|{self.model}|{params}"
            f"|structured={self.structured}|detail={self.host.image_detail}|{versions}"
        )

    def _key(self) -> str | None:
        if not self.key_env:
            return None
        key = os.environ.get(self.key_env)
        if not key:
            raise MissingKeyError(self.key_env, self.name)
        return key

    def _image_part(self, png: bytes) -> dict[str, Any]:
        image: dict[str, Any] = {"url": data_url(png)}
        if self.host.image_detail is not None:  # only OpenAI defines it; others may misread it
            image["detail"] = self.host.image_detail
        return {"type": "image_url", "image_url": image}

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
        """One completion (the SDK retries); returns the assistant's text."""
        client, auth = sdk.with_key(self.client, self._key())
        body: dict[str, Any] = {
            "model": self.model,
            "messages": messages,
            **decoding(self.model, self.settings),
            "extra_headers": auth,
        }
        if self.structured and schema is not None and schema.get("type") == "object":
            body["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": name, "schema": schema, "strict": True},
            }

        async def once() -> str:
            try:
                # parse() raises the typed finish_reason errors (length, content_filter); the
                # SDK builds its models unvalidated, so a body of the wrong shape fails as
                # AttributeError/TypeError here or below
                completion = await client.chat.completions.parse(**body)
                message = completion.choices[0].message
                refusal, content = message.refusal, message.content
            except (openai.OpenAIError, ValueError, AttributeError, TypeError, IndexError) as e:
                raise sdk.upstream_error(e, self.name) from e
            if refusal:
                raise UpstreamError("refusal", f"{self.name}: the model refused: {refusal}")
            if not isinstance(content, str) or not content:
                raise UpstreamError("bad_output", f"{self.name}: the answer holds no text")
            return content

        return await guarded(once, self.breaker)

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
        x1, y1, x2, y2 = self.to_pixels(b.bbox, size)
        score = min(max(b.score, 0.0), 1.0)
        where = f"{self.name} ({self.model}, boxes {self.box_convention})"
        return box_in_image((x1, y1, x2, y2), size, label or b.label, score, where)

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
        await self.client.close()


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
