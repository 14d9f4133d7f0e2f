"""An episode as the state store holds it: byte fields that any planner replica decodes.

``meta`` (written once): method, the planner's and the sim's view of the task, task input, seed,
step cap, the episode's settings. ``live`` (rewritten by every committed step): status and flags,
the planner's per-episode ``state`` (JSON: it must survive the round trip exactly, or a step on
another replica would decide differently), the last two executed actions, the env's replica, id
and step counter. ``prev_rgb`` (O_{t-1}, PNG: lossless) and ``env_state`` (the sim's portable
state after the last step) beside them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.common import codecs
from services.common.planner_api import EpisodeState, Timings
from services.common.schemas import TaskSpec
from services.planner.base import History, Planner, make_planner
from services.planner.settings import PlannerSettings


@dataclass
class Episode:
    id: str
    method: str
    task: TaskSpec  # the planner's view of the task (see episode_inputs.task_view)
    record: TaskSpec  # the sim's task: family and instruction, for status and results
    task_input: str
    seed: int
    env_id: str
    sim_url: str  # the sim replica that holds the env
    max_steps: int
    settings: PlannerSettings
    planner: Planner
    history: History
    out_dir: Path
    state: dict[str, Any] = field(default_factory=dict)
    n_steps: int = 0
    status: EpisodeState = "running"
    success: bool = False
    task_success: bool = False
    interference_moved: bool | None = None
    metrics: dict[str, float] = field(default_factory=dict)  # the sim's task figures
    last_timings: Timings | None = None
    reason: str | None = None
    sim_step: int = 0  # the env's step counter after the last committed step
    env_state: bytes | None = None
    version: int = 0  # of the stored record this was read at
    new_steps: list[dict[str, Any]] = field(default_factory=list)  # of the step being taken
    new_frames: list[np.ndarray] = field(default_factory=list)

    @property
    def done(self) -> bool:
        return self.status != "running"


def exact_json(state: dict[str, Any]) -> bytes:
    """``state`` as JSON, refused (TypeError) unless it reads back equal: tuples, numpy values
    or non-string keys would come back as something else on the next replica."""
    raw = json.dumps(state).encode()
    if json.loads(raw) != state:
        raise TypeError("a planner's episode state must be plain JSON (dict, list, str, number)")
    return raw


def encode_meta(ep: Episode) -> bytes:
    return json.dumps({
        "method": ep.method, "task": ep.task.model_dump(mode="json"),
        "record": ep.record.model_dump(mode="json"), "task_input": ep.task_input,
        "seed": ep.seed, "max_steps": ep.max_steps, "settings": ep.settings.model_dump(mode="json"),
    }).encode()  # fmt: skip


def encode_live(ep: Episode) -> dict[str, bytes]:
    live = {
        "env_id": ep.env_id, "sim_url": ep.sim_url, "sim_step": ep.sim_step,
        "n_steps": ep.n_steps, "status": ep.status, "success": ep.success,
        "task_success": ep.task_success, "interference_moved": ep.interference_moved,
        "metrics": ep.metrics,
        "reason": ep.reason, "past_actions": ep.history.past_actions.tolist(),
        "last_timings": ep.last_timings.model_dump() if ep.last_timings else None,
    }  # fmt: skip
    fields = {
        "live": json.dumps(live).encode(),
        "state": exact_json(ep.state),
        "prev_rgb": codecs.encode_png_bytes(ep.history.prev_rgb),
    }
    if ep.env_state is not None:
        fields["env_state"] = ep.env_state
    return fields


def decode(eid: str, version: int, fields: dict[str, bytes], runs_dir: Path) -> Episode:
    meta, live = json.loads(fields["meta"]), json.loads(fields["live"])
    settings = PlannerSettings.model_validate(meta["settings"])
    history = History(
        prev_rgb=codecs.decode_png_bytes(fields["prev_rgb"], channels=3),
        past_actions=np.asarray(live["past_actions"], np.float32).reshape(2, 7),
    )
    timings = live["last_timings"]
    return Episode(
        id=eid,
        method=meta["method"],
        task=TaskSpec.model_validate(meta["task"]),
        record=TaskSpec.model_validate(meta["record"]),
        task_input=meta["task_input"],
        seed=meta["seed"],
        env_id=live["env_id"],
        sim_url=live["sim_url"],
        max_steps=meta["max_steps"],
        settings=settings,
        planner=make_planner(meta["method"], settings),
        history=history,
        out_dir=runs_dir / "episodes" / eid,
        state=json.loads(fields["state"]),
        n_steps=live["n_steps"],
        status=live["status"],
        success=live["success"],
        task_success=live["task_success"],
        interference_moved=live["interference_moved"],
        metrics=live.get("metrics", {}),
        last_timings=Timings.model_validate(timings) if timings else None,
        reason=live["reason"],
        sim_step=live["sim_step"],
        env_state=fields.get("env_state"),
        version=version,
    )
