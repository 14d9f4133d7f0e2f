"""Prompt templates: versioned files, strict JSON schemas, camera-axes text, JSON extraction."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services.common.geometry import look_at
from services.vlm_gateway.backends.openai import OUTPUT_MODELS
from services.vlm_gateway.jsonparse import NoJSONError, extract_json
from services.vlm_gateway.prompts import PromptRegistry, describe_axes

VALUES = {
    "width": "128", "height": "128", "instruction": "push the red button", "goal_sentence": "",
    "achieved_sentence": "", "axes": "-", "image_sentence": "", "box_convention": "in pixels",
    "phrases": "red button",
}  # fmt: skip


def _strict(schema: dict[str, Any], path: str = "$") -> None:
    """OpenAI strict structured output: every object closed and every property required."""
    if schema.get("type") == "object":
        assert schema.get("additionalProperties") is False, path
        assert set(schema.get("required", [])) == set(schema["properties"]), path
        for name, sub in schema["properties"].items():
            _strict(sub, f"{path}.{name}")
    if "items" in schema:
        _strict(schema["items"], f"{path}[]")
    for name, sub in schema.get("$defs", {}).items():
        _strict(sub, f"{path}.$defs.{name}")


def test_every_template_renders_and_every_schema_is_strict() -> None:
    reg = PromptRegistry()
    assert {"direction", "localize", "name_targets", "switch", "decompose", "detect"} <= set(
        reg.ids()
    )
    for pid in reg.ids():
        prompt = reg.get(pid)
        _, user = prompt.render(**VALUES)
        assert user and "$" not in user, pid
        if pid in OUTPUT_MODELS:
            assert prompt.schema is not None, pid
            _strict(prompt.schema)


def test_versions_are_files_and_can_be_pinned(tmp_path: Path) -> None:
    (tmp_path / "direction.v1.txt").write_text("[user]\nold $instruction")
    (tmp_path / "direction.v2.txt").write_text("[system]\nsys\n[user]\nnew $instruction")
    reg = PromptRegistry(tmp_path)
    assert reg.get("direction").version == 2
    assert reg.get("direction").render(instruction="x") == ("sys", "new x")
    assert (
        PromptRegistry(tmp_path, pinned={"direction": 1}).get("direction").user.strip()
        == "old $instruction"
    )
    with pytest.raises(ValueError, match="pinned prompt direction v3"):
        PromptRegistry(tmp_path, pinned={"direction": 3})
    with pytest.raises(KeyError):
        reg.get("direction").render()


def test_axes_text_follows_the_camera_pose() -> None:
    front = describe_axes(look_at(np.array([1.25, 0, 0.72]), np.array([0.5, 0, 0])))
    assert "+y (the robot's left) points to the image right" in front
    assert "+z (up) points to the image up" in front
    top = describe_axes(
        look_at(np.array([0.5, 0, 1.5]), np.array([0.5, 0, 0]), up=np.array([1.0, 0, 0]))
    )
    assert "+z (up) points toward the camera" in top


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ('{"a": 1}', {"a": 1}),
        ('Here you go:\n```json\n{"a": [1, 2]}\n```\nAnything else?', {"a": [1, 2]}),
        ('The answer is {"a": 1} and that is final {"b": 2}', {"a": 1}),
        ('```\n[{"bbox_2d": [1, 2, 3, 4]}]\n```', [{"bbox_2d": [1, 2, 3, 4]}]),
        ('thinking { not json } then {"ok": true}', {"ok": True}),
    ],
)
def test_json_extraction(text: str, want: object) -> None:
    assert extract_json(text) == want


def test_no_json_raises() -> None:
    with pytest.raises(NoJSONError):
        extract_json("I cannot help with that.")
