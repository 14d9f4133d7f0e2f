"""``qwen``: Qwen-VL behind an OpenAI-compatible server, with each version's box format.

* Qwen-VL v1: ``<ref>x</ref><box>(x1,y1),(x2,y2)</box>`` on a 0–1000 grid (its reference
  code divides by 1000);
* Qwen2-VL: ``<|object_ref_start|>x<|object_ref_end|><|box_start|>(x1,y1),(x2,y2)<|box_end|>``
  on [0, 1000);
* Qwen2.5-VL: JSON ``[{"bbox_2d": [x1,y1,x2,y2], "label": x}]`` in absolute pixels of the
  *resized* input (sides snapped to multiples of 28 within the server's pixel budget, which
  the host preset gives) — scaled back here;
* Qwen3-VL: the same JSON on a 0–1000 grid.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

from services.common.schemas import Box
from services.vlm_gateway.backends.base import (
    Detected,
    Located,
    Prepared,
    finite_numbers,
    register,
)
from services.vlm_gateway.backends.openai import BoxOut, OpenAIBackend
from services.vlm_gateway.jsonparse import NoJSONError, extract_json
from services.vlm_gateway.settings import GatewaySettings

QWEN_FACTOR = 28


def smart_resize(
    height: int,
    width: int,
    factor: int = QWEN_FACTOR,
    min_pixels: int = 3136,
    max_pixels: int = 12845056,
) -> tuple[int, int]:
    """The Qwen2.5-VL processor's resize: sides to multiples of ``factor`` within the budget."""
    h = max(factor, round(height / factor) * factor)
    w = max(factor, round(width / factor) * factor)
    if h * w > max_pixels:
        beta = math.sqrt(height * width / max_pixels)
        h = max(factor, math.floor(height / beta / factor) * factor)
        w = max(factor, math.floor(width / beta / factor) * factor)
    elif h * w < min_pixels:
        beta = math.sqrt(min_pixels / (height * width))
        h = math.ceil(height * beta / factor) * factor
        w = math.ceil(width * beta / factor) * factor
    return h, w


_NUM = r"\s*(-?\d+(?:\.\d+)?)\s*"
_PAIR = rf"\({_NUM},{_NUM}\)\s*,\s*\({_NUM},{_NUM}\)"
_V1 = re.compile(rf"<ref>(.*?)</ref>((?:\s*<box>{_PAIR}</box>)+)", re.DOTALL)
_V1_BOX = re.compile(rf"<box>{_PAIR}</box>")
_V2 = re.compile(
    r"<\|object_ref_start\|>(.*?)<\|object_ref_end\|>((?:\s*<\|box_start\|>"
    + _PAIR
    + r"<\|box_end\|>)+)",
    re.DOTALL,
)
_V2_BOX = re.compile(rf"<\|box_start\|>{_PAIR}<\|box_end\|>")

Parsed = list[tuple[str, list[float]]]


def _tagged(pattern: re.Pattern[str], box_pattern: re.Pattern[str]) -> Callable[[str], Parsed]:
    def parse(text: str) -> Parsed:
        out: Parsed = []
        for m in pattern.finditer(text):
            for b in box_pattern.finditer(m.group(2)):
                out.append((m.group(1).strip(), [float(v) for v in b.groups()]))
        return out

    return parse


def _json_boxes(text: str) -> Parsed:
    try:
        data = extract_json(text)
    except NoJSONError:
        return []
    items = (
        data
        if isinstance(data, list)
        else data.get("objects", [])
        if isinstance(data, dict)
        else []
    )
    out: Parsed = []
    for it in items:
        bbox = finite_numbers(it.get("bbox_2d")) if isinstance(it, dict) else None
        if bbox is not None:
            out.append((str(it.get("label", "")), bbox))
    return out


PARSERS: dict[str, Callable[[str], Parsed]] = {
    "qwen_vl": _tagged(_V1, _V1_BOX),
    "qwen2_vl": _tagged(_V2, _V2_BOX),
    "qwen2_5_vl": _json_boxes,
    "qwen3_vl": _json_boxes,
}
GRID = {"qwen_vl": 1000.0, "qwen2_vl": 1000.0, "qwen3_vl": 1000.0}
CONVENTION = {
    "qwen_vl": "on a 0-1000 grid normalised to the image (x right, y down)",
    "qwen2_vl": "on a 0-1000 grid normalised to the image (x right, y down)",
    "qwen2_5_vl": "in absolute pixels of the image (x right, y down)",
    "qwen3_vl": "on a 0-1000 grid normalised to the image (x right, y down)",
}


class QwenBackend(OpenAIBackend):
    name = "qwen"

    def __init__(self, settings: GatewaySettings) -> None:
        # Qwen answers best in its own formats (parsed robustly), not under a JSON schema
        super().__init__(settings, host="qwen", structured=False)
        self.format = settings.qwen_format
        self.box_convention = CONVENTION[self.format]

    def fingerprint(self, endpoint: str) -> str:
        h = self.host
        return f"{super().fingerprint(endpoint)}|{self.format}|{h.min_pixels}-{h.max_pixels}"

    def to_pixels(
        self, bbox: list[float], size: tuple[int, int]
    ) -> tuple[float, float, float, float]:
        w, h = size
        if self.format in GRID:
            sx, sy = w / GRID[self.format], h / GRID[self.format]
        else:  # Qwen2.5-VL: pixels of the resized input
            rh, rw = smart_resize(h, w, QWEN_FACTOR, self.host.min_pixels, self.host.max_pixels)
            sx, sy = w / rw, h / rh
        return bbox[0] * sx, bbox[1] * sy, bbox[2] * sx, bbox[3] * sy

    async def locate(self, p: Prepared, phrases: list[str], threshold: float) -> Located:
        prompt_id = f"ground_{self.format}"
        msgs, _ = self.messages(prompt_id, p, {"phrases": ", ".join(phrases)})
        text = await self.chat(msgs, None, prompt_id)
        found: dict[str, list[Detected]] = {ph: [] for ph in phrases}
        for label, bbox in PARSERS[self.format](text):
            ph = next(
                (q for q in phrases if q.lower() in label.lower() or label.lower() in q.lower()),
                None,
            )
            if ph is None and len(phrases) == 1:
                ph = phrases[0]
            if ph is not None:
                box: Box = self.box(BoxOut(label=ph, bbox=bbox, score=1.0), p.size, ph)
                found[ph].append(Detected(box))
        prompt = self.prompts.get(prompt_id)
        return Located(found, text, self.model, prompt.id, prompt.version)


register("qwen")(QwenBackend)
