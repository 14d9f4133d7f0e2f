"""Traj-VLMPC (paper §4) as a planner of the planner service, registered as ``traj-vlmpc``.

One ``step`` is one MPC iteration at t_k: re-localise (gateway ``detect``: the paper's DINO-X
step, over the objects the decomposed sub-tasks name), ground the boxes in 3-D through depth and
the camera (T), advance the sub-task / sub-goal progress, build a fresh value map, sample J GMM
trajectories from the end effector to the sub-goal, pick the cheapest and return the prefix of
``replan_every`` actions (re-planning frequency f). The instruction is decomposed into sub-tasks
once per episode (gateway ``decompose``: the paper's GPT-4V step), so long-horizon tasks run as
ordered sub-tasks with re-localisation at each.
"""

from __future__ import annotations

import dataclasses
import json
import time
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from services.common.gateway_api import DecomposeRequest, DetectRequest, SubTask
from services.common.schemas import Box
from services.planner.base import EpisodeContext, StepDecision, register_planner
from services.planner.decision import decision_record
from services.planner.deps import call
from services.planner.settings import PlannerSettings
from services.planner.traj.clearance import TRANSIT_PHASES, Held, clear_of_goal, grown
from services.planner.traj.config import TrajConfig
from services.planner.traj.controller import (
    Current,
    Missing,
    current_phase,
    new_progress,
    record_plan,
)
from services.planner.traj.grounding import (
    GRIPPER,
    GroundedObject,
    GroundingError,
    complete_hidden,
    ground_box,
)
from services.planner.traj.plan import plan_trajectory, prefix_actions
from services.planner.traj.skills import (
    CONTACT_PHASES,
    LOCK_AWAY_M,
    VERTICAL_PHASES,
    update_best,
)
from services.planner.traj.viz import value_map_picture

VOCABULARY = Path(__file__).resolve().parents[2] / "common" / "vocabulary.json"
MAX_MISSING = 3  # re-plans without seeing a needed object before its sub-task is skipped
SETTLE_PLANS = 1  # holds after the last sub-task before the planner says it is done


@cache
def scene_classes(task: str | None) -> tuple[str, ...]:
    tasks: dict[str, list[str]] = json.loads(VOCABULARY.read_text())["tasks"]
    return tuple(tasks.get(task, ())) if task else ()  # goal input names no task


def needed_names(task: str | None, subtasks: list[SubTask]) -> list[str]:
    """Every object to localise: the gripper (its box masks the fingers out of the others), the
    task scene's classes and whatever the sub-tasks name."""
    names = [GRIPPER, *scene_classes(task)]
    for s in subtasks:
        for n in [s.target, (s.destination or "").partition(":")[0], *s.avoid]:
            if n and n not in names and n != "off_table":
                names.append(n)
    return names


def phrase(name: str) -> str:
    return name.replace("_", " ")


def _r(x: Any, nd: int = 4) -> Any:
    return np.round(np.asarray(x, dtype=np.float64), nd).tolist()


def ordered_overlays(boxes: dict[str, Box], cur: Current | Missing | None) -> list[Box]:
    """[e_t, s_t, I_t...]: the gripper, the object the sub-goal is about, then the others."""
    goal = ""
    if isinstance(cur, Current):
        s = cur.subtask
        held = s.verb in ("place", "wipe")
        goal = (s.destination or s.target).partition(":")[0] if held else s.target
    rank = {GRIPPER: 0, goal: 1}
    return [boxes[n] for n in sorted(boxes, key=lambda n: rank.get(n, 2))]


def obstacles_for(
    objects: dict[str, GroundedObject],
    cur: Current,
    memory: dict[str, Any] | None = None,
    goal_margin_m: float = 0.06,
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Interference objects I_t of this phase: every other object, minus the ones it handles,
    each grown by the hand's, the fingers' and the held object's footprint (``clearance``)."""
    sub, ph = cur.subtask, cur.phase
    skip = {GRIPPER, *ph.ignore}
    held = None
    if cur.phase.grip >= 0.5 and sub.verb in ("place", "wipe"):
        skip.add(sub.target)  # the held object travels with the hand
        mem = memory or {}
        half = np.asarray(mem.get("tool_half_m", [0.02, 0.02, 0.02]), float)
        held = Held(half, float(mem.get("hang_m", 0.02)))
    names = [n for n in objects if n not in skip or n in ph.avoid_also]
    lo = np.array([objects[n].lo for n in names]).reshape(-1, 3)
    hi = np.array([objects[n].hi for n in names]).reshape(-1, 3)
    if ph.name in TRANSIT_PHASES and ph.target is not None:  # free moves; contact phases keep
        lo, hi = grown(lo, hi, held)  # the paper's extents
        lo, hi = clear_of_goal(lo, hi, ph.target, goal_margin_m)
    return names, lo, hi


def stored(name: str, v: list[Any]) -> GroundedObject:
    """A sighting as the episode state keeps it: [center, lo, hi, n_points]."""
    c, lo, hi, k = v
    return GroundedObject(name, np.asarray(c), np.asarray(lo), np.asarray(hi), int(k))


def _meta(ans: Any) -> dict[str, Any]:
    """What the trace keeps of a gateway answer: who answered, from cache or not, how fast."""
    keep = ("backend", "model", "prompt_id", "prompt_version", "cache", "latency_ms")
    return {k: getattr(ans, k) for k in keep}


@register_planner("traj-vlmpc")
class TrajVLMPC:
    name = "traj-vlmpc"

    def __init__(self, settings: PlannerSettings, config: TrajConfig | None = None) -> None:
        self.settings = settings
        self.cfg = config or TrajConfig(**settings.traj_params)
        # the contact phases' plan: the straight line, unless they are searched too
        search = self.cfg.contact_search
        self.contact_cfg = self.cfg if search else self.cfg.model_copy(update=STRAIGHT_ONLY)

    async def _subtasks(
        self, ctx: EpisodeContext, timings: dict[str, float], answers: dict[str, Any]
    ) -> list[SubTask]:
        if "subtasks" not in ctx.state:
            req = DecomposeRequest(  # goal input: the sub-tasks come from comparing O_t with G
                instruction=ctx.task.instruction,
                task=ctx.task.task,
                image=ctx.observation.rgb,
                goal_image=ctx.task.goal_image,
                depth=ctx.observation.depth,
                intrinsics=ctx.observation.intrinsics,
                world_T_cam=ctx.observation.world_T_cam,
            )
            ans = await call("gateway.decompose", ctx.clients.gateway.decompose(req), timings)
            answers["decompose"] = _meta(ans)
            ctx.state["subtasks"] = [s.model_dump(mode="json") for s in ans.result.subtasks]
        return [SubTask.model_validate(s) for s in ctx.state["subtasks"]]

    async def _localise(
        self,
        ctx: EpisodeContext,
        names: list[str],
        ee: np.ndarray,
        timings: dict[str, float],
        answers: dict[str, Any],
    ) -> tuple[dict[str, GroundedObject], dict[str, Box]]:
        obs = ctx.observation
        by_phrase = {phrase(n): n for n in names}
        req = DetectRequest(
            image=obs.rgb,
            instruction=ctx.task.instruction,
            task=ctx.task.task,
            prompt=" . ".join(by_phrase),
        )
        ans = await call("gateway.detect", ctx.clients.gateway.detect(req), timings)
        answers["detect"] = _meta(ans)
        t0 = time.perf_counter()
        boxes: dict[str, Box] = {}
        for b in sorted(ans.result.boxes, key=lambda b: b.score):
            name = by_phrase.get(b.label.strip().lower(), b.label)
            boxes[name] = b  # the best-scored box per object wins
        objects: dict[str, GroundedObject] = {}
        hand = boxes.get(GRIPPER)
        for name, b in boxes.items():
            if name == GRIPPER:
                continue
            try:
                o = ground_box(b, ctx.depth, ctx.camera, self.cfg.table_z_m, ee, hand)
            except GroundingError:
                continue
            objects[name] = dataclasses.replace(o, label=name)  # the box says "pink block"
        timings["grounding_ms"] = (time.perf_counter() - t0) * 1000.0
        return objects, boxes

    async def step(self, ctx: EpisodeContext) -> StepDecision:
        cfg, timings = self.cfg, dict[str, float]()
        t_start = time.perf_counter()
        obs = ctx.observation
        ee = np.asarray(obs.ee_pose.position_m, float)
        prog = ctx.state.setdefault("progress", new_progress())
        answers: dict[str, Any] = {}  # the gateway's answer metadata (backend, cache, latency)
        subtasks = await self._subtasks(ctx, timings, answers)
        names = needed_names(ctx.task.task, subtasks)
        fresh, boxes = await self._localise(ctx, names, ee, timings, answers)
        seen: dict[str, Any] = ctx.state.setdefault("seen", {})
        best_seen: dict[str, Any] = ctx.state.setdefault("best", {})
        eye = np.asarray(ctx.camera.world_T_cam[:3, 3], float)
        for n, o in fresh.items():
            update_best(best_seen, o, ee)  # taken only with the hand away: never completed
            if n in best_seen:
                o = complete_hidden(o, stored(n, best_seen[n]), ee, eye, LOCK_AWAY_M)
            fresh[n] = o
            seen[n] = [o.center.tolist(), o.lo.tolist(), o.hi.tolist(), o.n_points]
        objects, best = ({n: stored(n, v) for n, v in store.items()} for store in (seen, best_seen))
        cur = current_phase(prog, subtasks, objects, set(fresh), ee, obs.gripper_width_m, cfg, best)
        trace: dict[str, Any] = {
            "method": self.name,
            "subtasks": ctx.state["subtasks"],
            "objects": {n: o.as_json() for n, o in fresh.items()},
            "ee_m": _r(ee),
            "vlm": answers,
        }
        overlays = ordered_overlays(boxes, cur)
        hold_g = 1.0 if obs.gripper_closed else 0.0
        if cur is None:  # hold a moment first: a released or pushed object is still settling
            prog["settled"] = prog.get("settled", 0) + 1
            done = prog["settled"] > SETTLE_PLANS
            trace["event"] = "all sub-tasks done" if done else "settling"
            hold = [[0.0] * 6 + [hold_g]] * (1 if done else 2)
            return self._finish(hold, trace, timings, t_start, overlays, done)
        if isinstance(cur, Missing):
            prog["missing"] = prog.get("missing", 0) + 1
            trace["event"] = f"{cur.name} not seen"
            if prog["missing"] >= MAX_MISSING:  # give up on this sub-task, go on with the next
                prog.update(sub=prog["sub"] + 1, phase=0, missing=0, memory={})
            return self._finish([[0.0] * 6 + [hold_g]], trace, timings, t_start, overlays)
        prog["missing"] = 0
        trace.update(
            subtask_index=cur.sub_index,
            subtask=cur.subtask.model_dump(mode="json"),
            phase=cur.phase.name,
            phase_index=cur.phase_index,
        )
        if cur.phase.target is None:  # gripper event: hold still while the fingers move
            n = cur.phase.hold_steps - prog["held"]
            actions = np.zeros((n, 7))
            actions[:, 6] = cur.phase.grip
            record_plan(prog, ee, cur, n)
            trace["event"] = "close" if cur.phase.grip >= 0.5 else "open"
            return self._finish(actions.tolist(), trace, timings, t_start, overlays)
        goal = cur.phase.target
        names, lo, hi = obstacles_for(objects, cur, prog["memory"], 2 * cfg.sigma_i_m)
        seed = cfg.seed + ctx.seed
        narrow = cur.phase.name in VERTICAL_PHASES | CONTACT_PHASES
        scale = cfg.vertical_sigma_scale if narrow else 1.0
        plan_cfg = self.contact_cfg if cur.phase.name in CONTACT_PHASES else cfg
        plan = plan_trajectory(ee, goal, lo, hi, plan_cfg, seed, sigma_scale=scale)
        timings.update(plan.timings_ms)
        step_m = min(cur.phase.speed_m or cfg.step_m, cfg.step_m, ctx.settings.max_step_m)
        actions = prefix_actions(plan.best_points, step_m, cfg.replan_every, cur.phase.grip)
        record_plan(prog, ee, cur, len(actions))
        sub_pts = np.linspace(0, cfg.n_points - 1, min(cfg.n_points, 10)).round().astype(int)
        trace.update(
            p_init=_r(ee),
            p_end=_r(goal),
            interference=names,
            sigma_r_m=round(plan.sigma_r_m, 4),
            kernel_centers=_r(plan.trajectories.centers),
            chosen_index=plan.best,
            costs={"value": _r(plan.value_costs, 3), "total": _r(plan.costs, 3)},
            sequence=_r(actions, 5),
            candidates=_r(plan.trajectories.points[:, sub_pts], 3),
            chosen=_r(plan.best_points[sub_pts], 4),
            decision=decision_record(
                plan.best,
                plan.costs.shape[0],
                0 if cfg.include_straight else None,
                {"value": plan.value_costs, "total": plan.costs},
                subtask=cur.sub_index,
            ),
        )
        if cfg.trace_picture:
            t0 = time.perf_counter()
            trace["value_map_png"] = value_map_picture(ctx.rgb, ctx.depth, ctx.camera, plan, goal)
            timings["picture_ms"] = (time.perf_counter() - t0) * 1000.0
        return self._finish(actions.tolist(), trace, timings, t_start, overlays)

    @staticmethod
    def _finish(
        actions: list[list[float]],
        trace: dict[str, Any],
        timings: dict[str, float],
        t_start: float,
        overlays: list[Box],
        done: bool = False,
    ) -> StepDecision:
        timings["total_ms"] = (time.perf_counter() - t_start) * 1000.0
        trace["timings_ms"] = {k: round(v, 2) for k, v in timings.items()}
        return StepDecision(
            actions=[[round(float(x), 6) for x in a] for a in actions],
            trace=trace,
            overlays=overlays,
            done=done,
        )


STRAIGHT_ONLY = {"n_trajectories": 1, "refine_passes": 0, "include_straight": True}
"""Traj-VLMPC's own baseline: one candidate, the straight segment (no GMM, no refinement)."""


@register_planner("traj-straight")
class TrajStraight(TrajVLMPC):
    """Traj-VLMPC without the trajectory search: the same sub-tasks, localisation and phases,
    and always the straight segment to the sub-goal."""

    name = "traj-straight"

    def __init__(self, settings: PlannerSettings, config: TrajConfig | None = None) -> None:
        base = config or TrajConfig(**settings.traj_params)
        super().__init__(settings, base.model_copy(update=STRAIGHT_ONLY))
