"""Model-family rules of chat completions: which decoding parameters a model accepts.

Reasoning models (o1, o3, o4-mini, gpt-5 …) reject ``max_tokens`` (they take
``max_completion_tokens``, which also pays for the hidden reasoning) and any ``temperature`` but
the default; the API answers 400 ``unsupported_parameter`` / ``unsupported_value``. The family
is read from the model name (a ``provider/`` prefix ignored) unless ``GATEWAY_OPENAI_REASONING``
says it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from services.vlm_gateway.settings import GatewaySettings


@dataclass(frozen=True)
class Family:
    name: str
    pattern: re.Pattern[str]
    reasoning: bool


# first match wins: gpt-5-chat is the non-reasoning chat model of the gpt-5 line
FAMILIES: tuple[Family, ...] = (
    Family("gpt-5-chat", re.compile(r"^gpt-5(\.\d+)?-chat"), reasoning=False),
    Family("gpt-5", re.compile(r"^gpt-5"), reasoning=True),
    Family("o-series", re.compile(r"^o\d"), reasoning=True),
    Family("chat", re.compile(r""), reasoning=False),
)


def family(model: str) -> Family:
    bare = model.rsplit("/", 1)[-1].lower()
    return next(f for f in FAMILIES if f.pattern.match(bare))


def is_reasoning(model: str, settings: GatewaySettings) -> bool:
    if settings.openai_reasoning is not None:
        return settings.openai_reasoning
    return family(model).reasoning


def decoding(model: str, settings: GatewaySettings) -> dict[str, Any]:
    """The decoding parameters of a request body for ``model``."""
    if is_reasoning(model, settings):
        out: dict[str, Any] = {"max_completion_tokens": settings.max_completion_tokens}
        if settings.reasoning_effort is not None:
            out["reasoning_effort"] = settings.reasoning_effort
        return out
    return {"temperature": settings.temperature, "max_tokens": settings.max_tokens}
