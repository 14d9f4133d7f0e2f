"""Versioned prompt templates (``prompts/<id>.v<N>.txt``) with JSON-schema output definitions.

A template file holds a ``[system]`` and a ``[user]`` section with ``$name`` placeholders
(:class:`string.Template`); ``<id>.v<N>.schema.json`` beside it defines the answer's JSON schema
(sent to servers that support structured output, and named in the cache key through the version).
"""

from __future__ import annotations

import json
import re
import string
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

PROMPT_DIR = Path(__file__).with_name("prompts")
_FILE = re.compile(r"^(?P<id>[a-z0-9_]+)\.v(?P<version>\d+)\.txt$")
_SECTION = re.compile(r"^\[(system|user)\]\s*$", re.MULTILINE)


@dataclass(frozen=True)
class Prompt:
    id: str
    version: int
    system: str
    user: str
    schema: dict[str, Any] | None

    def render(self, **values: str) -> tuple[str, str]:
        """(system, user) text with every ``$name`` filled; a missing value is an error."""
        return (
            string.Template(self.system).substitute(values).strip(),
            string.Template(self.user).substitute(values).strip(),
        )


def _parse(path: Path, pid: str, version: int) -> Prompt:
    parts = _SECTION.split(path.read_text())
    sections = dict(zip(parts[1::2], parts[2::2], strict=True))
    if "user" not in sections:
        raise ValueError(f"{path.name}: no [user] section")
    schema_path = path.with_name(f"{pid}.v{version}.schema.json")
    schema = json.loads(schema_path.read_text()) if schema_path.exists() else None
    return Prompt(pid, version, sections.get("system", "").strip(), sections["user"], schema)


class PromptRegistry:
    """All templates of a folder; ``get(id)`` gives the newest version unless one is pinned."""

    def __init__(self, folder: Path = PROMPT_DIR, pinned: dict[str, int] | None = None) -> None:
        self._prompts: dict[tuple[str, int], Prompt] = {}
        for path in sorted(folder.glob("*.txt")):
            m = _FILE.match(path.name)
            if m:
                pid, version = m["id"], int(m["version"])
                self._prompts[(pid, version)] = _parse(path, pid, version)
        self.pinned = dict(pinned or {})
        for pid, version in self.pinned.items():
            if (pid, version) not in self._prompts:
                raise ValueError(f"pinned prompt {pid} v{version} does not exist in {folder}")

    def ids(self) -> list[str]:
        return sorted({pid for pid, _ in self._prompts})

    def get(self, pid: str) -> Prompt:
        if pid in self.pinned:
            return self._prompts[(pid, self.pinned[pid])]
        versions = [v for p, v in self._prompts if p == pid]
        if not versions:
            raise KeyError(f"no prompt template named {pid!r}")
        return self._prompts[(pid, max(versions))]


def describe_axes(world_T_cam: np.ndarray | None) -> str:
    """How the camera sees the world axes, from its pose (OpenCV axes: x right, y down, z fwd)."""
    if world_T_cam is None:
        return (
            "(camera pose not given) assume the camera faces the robot from the front: "
            "+x points toward the camera, +y to the image right, +z to the image top."
        )
    R = np.asarray(world_T_cam, np.float64)[:3, :3]
    lines = []
    names = ("+x (forward, away from the robot base)", "+y (the robot's left)", "+z (up)")
    for i, name in enumerate(names):
        d = R.T[:, i]  # world axis i in camera coordinates
        horiz = "right" if d[0] > 0 else "left"
        vert = "down" if d[1] > 0 else "up"
        depth = "away from the camera" if d[2] > 0 else "toward the camera"
        parts = []
        if abs(d[0]) > 0.25:
            parts.append(f"to the image {horiz}")
        if abs(d[1]) > 0.25:
            parts.append(f"to the image {vert}")
        if abs(d[2]) > 0.25:
            parts.append(depth)
        lines.append(f"- {name} points " + (" and ".join(parts) or "along the view axis"))
    return "\n".join(lines)
