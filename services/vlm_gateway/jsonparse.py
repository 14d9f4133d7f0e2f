"""Robust JSON extraction from model text: code fences, leading prose, trailing text."""

from __future__ import annotations

import json
import re
from typing import Any

_FENCE = re.compile(r"```(?:json|JSON)?\s*\n?(.*?)```", re.DOTALL)


class NoJSONError(ValueError):
    pass


def extract_json(text: str) -> Any:
    """The first JSON object or array in ``text`` (inside a ``` fence if there is one)."""
    candidates = [m.group(1) for m in _FENCE.finditer(text)] + [text]
    decoder = json.JSONDecoder()
    for chunk in candidates:
        chunk = chunk.strip()
        try:
            return json.loads(chunk)
        except ValueError:
            pass
        for i, ch in enumerate(chunk):
            if ch in "{[":
                try:
                    value, _ = decoder.raw_decode(chunk, i)
                except ValueError:
                    continue
                return value
    raise NoJSONError("the answer holds no parseable JSON object")
