"""Sub-task and sub-goal progress of a Traj-VLMPC episode: arrival detection, gripper events,
retries, advancing sub-tasks. Pure logic over a JSON-able progress dict (the episode's state)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.common.gateway_api import SubTask
from services.planner.traj import articulated
from services.planner.traj.config import TrajConfig
from services.planner.traj.grounding import GroundedObject
from services.planner.traj.places import OFF_TABLE
from services.planner.traj.skills import PUSHED_NEAR_M, SKILLS, Phase, SkillContext, reach

HOLDING_MIN_WIDTH_M = 0.004  # closed fingers wider than this hold something
STALL_M = 0.003  # end effector moved less than this over a re-plan: blocked (pressed, pushing)
KEEP_ACROSS_ATTEMPTS = ("hang_m", "tool_half_m", "push_height_m")
STALL_NEAR_M = 0.04  # ... and it counts as arrival only this close to the sub-goal


@dataclass(frozen=True)
class Current:
    """What to do now: the sub-task, its phase, and where they are in the plan."""

    subtask: SubTask
    phase: Phase
    sub_index: int
    phase_index: int


@dataclass(frozen=True)
class Missing:
    """The sub-task needs an object that has not been seen yet."""

    subtask: SubTask
    name: str


Objects = dict[str, GroundedObject]
Memory = dict[str, Any]
Verify = Callable[[SubTask, Objects, set[str], float, Memory], bool]
"""Did the finished sub-task do what it should, as far as the camera and the hand tell?"""
VERIFY: dict[str, Verify] = {}


def verifier(*verbs: str) -> Callable[[Verify], Verify]:
    def register(fn: Verify) -> Verify:
        for v in verbs:
            VERIFY[v] = fn
        return fn

    return register


@verifier("pick", "grasp")
def _holding(sub: SubTask, objs: Objects, fresh: set[str], width: float, mem: Memory) -> bool:
    return width > HOLDING_MIN_WIDTH_M


@verifier("wipe", "clean")
def _wiped(sub: SubTask, objs: Objects, fresh: set[str], width: float, mem: Memory) -> bool:
    surface = sub.destination or sub.target
    return surface not in fresh or objs[surface].n_points < 12


@verifier("push")
def _pushed(sub: SubTask, objs: Objects, fresh: set[str], w: float, mem: Memory) -> bool:
    if sub.destination == OFF_TABLE:
        return sub.target not in fresh or float(objs[sub.target].center[2]) < -0.01
    if not sub.destination or sub.target not in fresh or "push_line" not in mem:
        return True  # a press, or the object out of sight: nothing to check against
    goal = np.asarray(mem["push_line"][0])
    return float(np.linalg.norm(objs[sub.target].center[:2] - goal)) < PUSHED_NEAR_M


@verifier("pull", "slide")
def _opened(sub: SubTask, objs: Objects, fresh: set[str], w: float, mem: Memory) -> bool:
    if sub.verb == "slide" and sub.destination:
        return True  # a push by another name: unchecked, as before
    return articulated.opened(sub, objs, fresh, mem)


def new_progress() -> dict[str, Any]:
    return {"sub": 0, "phase": 0, "held": 0, "plans": 0, "retries": 0, "last_ee": None,
            "memory": {}}  # fmt: skip


def _advance(p: dict[str, Any]) -> None:
    p["phase"] += 1
    p["held"] = p["plans"] = 0
    p["last_ee"] = None


def _next_subtask(p: dict[str, Any], retry: bool) -> None:
    keep = {k: v for k, v in p["memory"].items() if k in KEEP_ACROSS_ATTEMPTS}
    p["memory"] = keep  # locks, push lines and sweep plans belong to one attempt
    p["phase"] = p["held"] = p["plans"] = 0
    p["last_ee"] = None
    if retry:
        p["retries"] += 1
    else:
        p["sub"] += 1
        p["retries"] = 0


def current_phase(
    p: dict[str, Any],
    subtasks: list[SubTask],
    objects: dict[str, GroundedObject],
    fresh: set[str],
    ee: np.ndarray,
    gripper_width_m: float,
    cfg: TrajConfig,
    best: dict[str, GroundedObject] | None = None,
) -> Current | Missing | None:
    """Advance ``p`` past every phase already achieved; the phase to work on, or None when done."""
    for _ in range(256):
        if p["sub"] >= len(subtasks):
            return None
        sub = subtasks[p["sub"]]
        c = SkillContext(
            objects=objects,
            ee=ee,
            table_z=cfg.table_z_m,
            table_lo=np.asarray(cfg.table_lo_m),
            table_hi=np.asarray(cfg.table_hi_m),
            hover_m=cfg.approach_height_m,
            phase_index=p["phase"],
            memory=p["memory"],
            fresh=frozenset(fresh),
            best=best or {},
        )
        try:
            phases = SKILLS.get(sub.verb, reach)(sub, c)
        except KeyError as e:
            return Missing(sub, str(e.args[0]))
        if p["phase"] >= len(phases):
            check = VERIFY.get(sub.verb)
            ok = check is None or check(sub, objects, fresh, gripper_width_m, p["memory"])
            _next_subtask(p, retry=not ok and p["retries"] < cfg.max_retries)
            continue
        ph = phases[p["phase"]]
        if ph.target is None:
            if p["held"] >= ph.hold_steps:
                _advance(p)
                continue
            return Current(sub, ph, p["sub"], p["phase"])
        if ph.abort_when is not None and ph.abort_when(objects) and p["retries"] < cfg.max_retries:
            _next_subtask(p, retry=True)
            continue
        dist = float(np.linalg.norm(ee - ph.target))
        moved = np.inf if p["last_ee"] is None else float(np.linalg.norm(ee - p["last_ee"]))
        stalled = moved < STALL_M and dist < STALL_NEAR_M
        reached = dist < ph.tol_m or (ph.done_when is not None and ph.done_when(objects))
        if reached or stalled or p["plans"] >= cfg.max_plans_per_phase:
            _advance(p)
            continue
        return Current(sub, ph, p["sub"], p["phase"])
    raise RuntimeError("sub-task progress did not settle")  # pragma: no cover


def record_plan(p: dict[str, Any], ee: np.ndarray, cur: Current, n_actions: int) -> None:
    """After a plan is executed: count it, remember where it started, count gripper holds."""
    p["plans"] += 1
    p["last_ee"] = [float(x) for x in ee]
    if cur.phase.target is None:
        p["held"] += n_actions
