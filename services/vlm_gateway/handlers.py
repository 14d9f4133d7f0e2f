"""Endpoint handlers: how each prompt is answered by a reasoner, a chain, or the local rules."""

from __future__ import annotations

import re
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import orjson

from services.common.gateway_api import (
    DecomposeResult,
    DetectRequest,
    DetectResult,
    LocalizeResult,
    SubTask,
    SwitchResult,
)
from services.common.problems import ProblemError
from services.common.schemas import Box
from services.vlm_gateway import rules
from services.vlm_gateway.backends.base import Answer, Located, Prepared
from services.vlm_gateway.backends.openai import LocalizeOut, NamesOut, OpenAIBackend
from services.vlm_gateway.parser import parse
from services.vlm_gateway.prepare import centre_3d, surface_points
from services.vlm_gateway.prompts import describe_axes
from services.vlm_gateway.rules import RULES_ID, RULES_VERSION
from services.vlm_gateway.scene import GRIPPER, parse_instruction

if TYPE_CHECKING:
    from services.vlm_gateway.gateway import Gateway, Spec

Body = dict[str, Any]
Handler = Callable[["Gateway", "Spec", Prepared], Awaitable[Body]]
HANDLERS: dict[str, Handler] = {}


def handler(name: str) -> Callable[[Handler], Handler]:
    def deco(fn: Handler) -> Handler:
        HANDLERS[name] = fn
        return fn

    return deco


def _body(result: Any, raw: str, model: str, prompt_id: str, version: int) -> Body:
    return {
        "result": result.model_dump(mode="json"),
        "raw": raw,
        "model": model,
        "prompt_id": prompt_id,
        "prompt_version": version,
    }


def _from_answer(a: Answer) -> Body:
    return _body(a.result, a.raw, a.model, a.prompt_id, a.prompt_version)


GOAL_TASK = (
    "(none: bring the scene into the state the goal image G shows; find which objects differ "
    "between O_t and G, where each must go and which comes first)"
)


def prompt_values(gw: Gateway, p: Prepared) -> dict[str, str]:
    """The ``$name`` values every template may use."""
    done = [*p.achieved, *(f"{k}={v}" for k, v in p.hints.items())]
    achieved = f"Already achieved: {'; '.join(done)}." if done else ""
    goal = ""
    if p.goal_png:
        goal = f" The {'second ' if p.image_png else ''}image is the goal image G."
    return {
        "instruction": p.req.instruction.strip() or GOAL_TASK,
        "goal_sentence": goal,
        "achieved_sentence": " ".join(filter(None, [achieved, _recalled_sentence(p.req.recalled)])),
        "axes": describe_axes(p.camera.world_T_cam if p.camera else None),
        "image_sentence": (
            f"The {'first ' if p.goal_png else ''}image shows the scene O_t." if p.image_png else ""
        ),
    }


def _recalled_sentence(recalled: dict[str, list[float]]) -> str:
    """Where the caller saw objects before: for one the image does not show now."""
    if not recalled:
        return ""
    where = "; ".join(
        f"{name} at ({', '.join(f'{v:.3f}' for v in xyz)})" for name, xyz in recalled.items()
    )
    return f"Seen on an earlier frame (world, metres), if this image does not show it: {where}."


def display(gw: Gateway, cls: str) -> str:
    """A detector-friendly phrase for a class (its longest synonym; "gripper" for the hand)."""
    if cls == GRIPPER or ":" in cls:
        return cls.partition(":")[0].replace("_", " ")
    return max(gw.vocab.classes[cls].synonyms, key=len)


def _goal_only(p: Prepared) -> bool:
    return p.goal is not None and not p.req.instruction.strip()


def _plan(gw: Gateway, p: Prepared) -> tuple[tuple[str, ...], list[SubTask]]:
    """The scene's classes (gripper first) and the ordered sub-tasks: parsed from the
    instruction, or, with a goal image and no instruction, found by comparing O_t with G."""
    if _goal_only(p):
        if p.image is None:
            raise ProblemError(422, "a goal image without an instruction needs the image O_t")
        assert p.goal is not None
        return gw.goal_planner.plan(p.image, p.goal, p.depth, p.camera)
    key = (p.req.instruction, p.req.task)
    if key not in gw.plans:  # an episode repeats its instruction every step: parse it once
        if len(gw.plans) > 4096:
            gw.plans.clear()
        parsed = parse(p.req.instruction, gw.vocab, p.req.task)
        gw.plans[key] = (gw.vocab.scene(parsed.task), parsed)
    scene, parsed = gw.plans[key]
    if parsed.refusal is not None and parsed.refusal.kind == "nothing":
        raise ProblemError(
            422,
            "the instruction names no object of the scene vocabulary "
            f"({', '.join(c for c in gw.vocab.classes if c != GRIPPER)})",
            refusal="nothing",
        )
    if parsed.refusal is not None:  # never a guessed plan: say what could not be grounded
        raise ProblemError(422, str(parsed.refusal), refusal=parsed.refusal.kind)
    return scene, parsed.subtasks


def _start_index(gw: Gateway, p: Prepared, subtasks: list[SubTask]) -> int:
    """First sub-task not reported achieved (an index, or "pick peach"-style text)."""
    if p.req.subtask_index is not None:
        if p.req.subtask_index >= len(subtasks):
            raise ProblemError(
                422, f"subtask_index {p.req.subtask_index}: the plan has {len(subtasks)} sub-tasks"
            )
        return p.req.subtask_index
    start = 0
    for item in p.achieved:
        if item.strip().isdecimal() and len(item.strip()) < 10:  # int() refuses "²", 5000 digits
            start = max(start, int(item) + 1)
            continue
        cls = gw.vocab.resolve(item, tuple(gw.vocab.classes))
        for i, t in enumerate(subtasks):
            if t.verb in item.lower() and cls in (t.target, t.destination):
                start = max(start, i + 1)
                break
        else:
            p.hints.setdefault(item.strip().lower(), True)  # "grasped" → a state hint
    return min(start, len(subtasks) - 1)


async def _scene_state(
    gw: Gateway, spec: Spec, p: Prepared, classes: list[str], surfaces: frozenset[str] = frozenset()
) -> tuple[rules.SceneState, Located]:
    """Boxes and 3-D centres of ``classes``; the visible points too for ``surfaces``."""
    phrases = {display(gw, c): c for c in dict.fromkeys(classes)}
    loc = await gw.backend(spec.locator).locate(p, list(phrases), 0.25)
    state = rules.SceneState(boxes={}, hints=dict(p.hints))
    for ph, dets in loc.found.items():
        if not dets:
            continue
        best = max(dets, key=lambda d: d.box.score)
        cls = phrases[ph]
        state.boxes[cls] = best.box.model_copy(update={"label": cls})
        if p.depth is not None and p.camera is not None:
            pts = surface_points(best, p.depth, p.camera)
            c = None if pts is None else centre_3d(best, p.depth, p.camera, cls == GRIPPER, pts)
            if pts is not None and c is not None:
                state.centres[cls] = c
                if cls in surfaces:
                    state.points[cls] = pts
                tops = {"sphere": state.tops, "flat": state.flat_tops}.get(
                    gw.vocab.classes[cls].shape
                )
                if tops is not None:
                    tops[cls] = float(np.percentile(pts[:, 2], 90))
    rules.apply_proprioception(state)
    return state, loc


def _region_centres(state: rules.SceneState, subtasks: list[SubTask], p: Prepared) -> None:
    """3-D points of named areas ("board:top_left"): their box centre on the surface they are
    part of. The pixel's ray meets the surface's height (its 3-D centre's), so an arm or gripper
    above the area, seen at that pixel, does not lift the point off the board; the depth at the
    pixel only where the surface has no 3-D centre."""
    if p.depth is None or p.camera is None:
        return
    h, w = p.depth.shape
    for t in subtasks:
        dest = t.destination or ""
        box = rules.region_box(dest, state.boxes) if ":" in dest else None
        if box is None:
            continue
        surface = state.centres.get(dest.partition(":")[0])
        if surface is not None:
            point = p.camera.ray_at_height(np.array(box.center, float), float(surface[2]))
            if point is not None:
                state.centres[dest] = point
                continue
        u, v = (round(min(max(c, 0), n - 1)) for c, n in zip(box.center, (w, h), strict=True))
        d = float(p.depth[v, u])
        if np.isfinite(d) and d > 0:
            state.centres[dest] = p.camera.unproject(np.array([u, v], float), np.array(d))


async def _rules_localize(
    gw: Gateway, spec: Spec, p: Prepared
) -> tuple[LocalizeResult, Located, rules.SceneState]:
    scene, subtasks = _plan(gw, p)
    involved = {GRIPPER} | {
        n.partition(":")[0]
        for t in subtasks
        for n in (t.target, t.destination or "", *t.avoid)
        if n
    }
    wiped = frozenset(t.destination for t in subtasks if t.verb == "wipe" and t.destination)
    state, loc = await _scene_state(gw, spec, p, list(scene), wiped)
    _region_centres(state, subtasks, p)
    seen = dict(state.boxes)  # the answer reports what was seen; the rules also use the hidden
    cam_at = None if p.camera is None else np.asarray(p.camera.world_T_cam)[:3, 3]
    hidden = rules.fill_occluded(subtasks, state, cam_at, gw.rules, p.req.recalled)
    i = rules.current_subtask(subtasks, _start_index(gw, p, subtasks), state, gw.rules)
    goal = rules.sub_goal_of(subtasks[i])
    goal_box = rules.region_box(goal, seen)
    nxt = subtasks[i + 1] if i + 1 < len(subtasks) else None
    # interference: what the instruction says to avoid, and every other object of the scene
    others = [c for c in scene if c not in involved]
    avoid = list(dict.fromkeys([*(a for t in subtasks for a in t.avoid), *others]))
    wanted = [GRIPPER, goal.partition(":")[0], *avoid]
    at_m = rules.aim_m(subtasks[i], goal, state, gw.rules, nxt)
    result = LocalizeResult(
        end_effector=seen.get(GRIPPER),
        sub_goal=goal_box,
        sub_goal_name=goal,
        interference=[seen[a] for a in avoid if a in seen],
        subtask_index=i,
        subtask=subtasks[i],
        num_subtasks=len(subtasks),
        missing=[w for w in wanted if w not in seen],
        aim=rules.aim(at_m, state, p.camera),
        aim_m=_metres(at_m),
        moved=_moved(subtasks[i], seen),
        destination_m=_metres(rules.destination_m(subtasks[i], state, gw.rules)),
    )
    raw_state = {"subtask_index": i, "hints": state.hints, "behind_gripper": hidden}
    loc.raw = orjson.dumps({"located": orjson.loads(loc.raw), "state": raw_state}).decode()
    return result, loc, state


def _metres(point: np.ndarray | None) -> list[float] | None:
    """A world point as the wire carries it: metres to 0.1 mm."""
    return None if point is None else [round(float(v), 4) for v in point]


def _moved(task: SubTask, seen: dict[str, Box]) -> Box | None:
    """X of ``place X → Y``, ``push X → area`` or ``push X off the table``, as seen (not where
    the rules think it hides)."""
    moves = rules.moves_to_destination(task) or rules.is_push_off(task)
    return seen.get(task.target) if moves else None


def _match_subtask(gw: Gateway, p: Prepared, said: str) -> tuple[int, list[SubTask]]:
    """Which parsed sub-task a reasoner's "current sub-task" text names (0 when unsure)."""
    _, plan = parse_instruction(p.req.instruction, gw.vocab, p.req.task)
    cls = gw.vocab.resolve(said, tuple(gw.vocab.classes))
    low = said.lower()
    for i, t in enumerate(plan):
        if t.verb in low and cls in (t.target, t.destination):
            return i, plan
    return 0, plan


@handler("localize")
async def localize(gw: Gateway, spec: Spec, p: Prepared) -> Body:
    """φC (Eq. 10): e_t, s_t, I_t."""
    if spec.reasoner is None:
        result, loc, _ = await _rules_localize(gw, spec, p)
        return _body(result, loc.raw, loc.model, RULES_ID, RULES_VERSION)
    reasoner = gw.backend(spec.reasoner)
    values = prompt_values(gw, p)
    if spec.reasoner == spec.locator:
        a = await reasoner.ask("localize", p, values)
        out = a.result
        assert isinstance(out, LocalizeOut) and isinstance(reasoner, OpenAIBackend)
        ee = reasoner.box(out.end_effector, p.size, GRIPPER) if out.end_effector else None
        sg = reasoner.box(out.sub_goal, p.size) if out.sub_goal else None
        index, plan = _match_subtask(gw, p, out.current_subtask)
        result = LocalizeResult(
            end_effector=ee,
            sub_goal=sg,
            sub_goal_name=sg.label if sg else "",
            interference=[reasoner.box(b, p.size) for b in out.interference],
            subtask_index=index,
            subtask=plan[index] if plan else None,
            num_subtasks=max(1, len(plan)),
            missing=[n for n, b in (("end_effector", ee), ("sub_goal", sg)) if b is None],
        )
        return _body(result, a.raw, a.model, a.prompt_id, a.prompt_version)
    a = await reasoner.ask("name_targets", p, values)
    names = a.result
    assert isinstance(names, NamesOut)
    phrases = [GRIPPER, names.sub_goal, *names.interference]
    loc = await gw.backend(spec.locator).locate(p, phrases, 0.25)
    best = {ph: max(ds, key=lambda d: d.box.score).box for ph, ds in loc.found.items() if ds}
    result = LocalizeResult(
        end_effector=best.get(GRIPPER),
        sub_goal=best.get(names.sub_goal),
        sub_goal_name=names.sub_goal,
        interference=[best[n] for n in names.interference if n in best],
        subtask_index=0,
        num_subtasks=1,
        missing=[ph for ph in phrases if ph not in best],
    )
    raw = orjson.dumps({"names": a.raw, "boxes": loc.raw}).decode()
    return _body(result, raw, f"{a.model}>{loc.model}", a.prompt_id, a.prompt_version)


@handler("direction")
async def direction(gw: Gateway, spec: Spec, p: Prepared) -> Body:
    """φs (Eq. 1): per-axis direction and gripper."""
    if spec.reasoner is not None and spec.reasoner == spec.locator:
        return _from_answer(
            await gw.backend(spec.reasoner).ask("direction", p, prompt_values(gw, p))
        )
    if spec.reasoner is None:
        loc_result, loc, state = await _rules_localize(gw, spec, p)
        assert loc_result.subtask is not None
        _, plan = _plan(gw, p)
        i = loc_result.subtask_index
        nxt = plan[i + 1] if i + 1 < len(plan) else None
        result = rules.direction(
            loc_result.subtask, loc_result.sub_goal_name, state, gw.rules, p.camera, nxt
        )
        return _body(result, loc.raw, loc.model, RULES_ID, RULES_VERSION)
    a = await gw.backend(spec.reasoner).ask("name_targets", p, prompt_values(gw, p))
    names = a.result
    assert isinstance(names, NamesOut)
    loc = await gw.backend(spec.locator).locate(p, [GRIPPER, names.sub_goal], 0.25)
    state = rules.SceneState(boxes={})
    for ph, ds in loc.found.items():
        if ds:
            state.boxes[ph] = ds[0].box
            if p.depth is not None and p.camera is not None:
                c = centre_3d(ds[0], p.depth, p.camera, tool=ph == GRIPPER)
                if c is not None:
                    state.centres[ph] = c
    step = rules.direction(
        SubTask(verb="reach", target=names.sub_goal), names.sub_goal, state, gw.rules, p.camera
    )
    result = step.model_copy(update={"g": names.g})
    raw = orjson.dumps({"names": a.raw, "boxes": loc.raw}).decode()
    return _body(result, raw, f"{a.model}>{loc.model}", a.prompt_id, a.prompt_version)


@handler("switch")
async def switch(gw: Gateway, spec: Spec, p: Prepared) -> Body:
    """φD (Eq. 14): w_D."""
    if spec.reasoner is not None:
        return _from_answer(await gw.backend(spec.reasoner).ask("switch", p, prompt_values(gw, p)))
    said = p.req.instruction.strip()
    if p.goal is not None and said and not parse_instruction(said, gw.vocab, p.req.task)[1]:
        w, why, model = (
            1.0,
            "the instruction names nothing: the goal image is the one guide",
            "rules",
        )
    else:
        loc_result, loc, _ = await _rules_localize(gw, spec, p)
        _, subtasks = _plan(gw, p)
        w, why = rules.switch_weight(subtasks, loc_result.subtask_index, p.goal is not None)
        model = loc.model
    result = SwitchResult(w_D=w, reason=why)
    raw = orjson.dumps({"w_D": w, "reason": why}).decode()
    return _body(result, raw, model, RULES_ID, RULES_VERSION)


@handler("decompose")
async def decompose(gw: Gateway, spec: Spec, p: Prepared) -> Body:
    """Long instruction → ordered sub-tasks."""
    if spec.reasoner is not None:
        return _from_answer(
            await gw.backend(spec.reasoner).ask("decompose", p, prompt_values(gw, p))
        )
    _, subtasks = _plan(gw, p)
    result = DecomposeResult(subtasks=subtasks)
    if _goal_only(p):
        return _body(
            result, result.model_dump_json(), "goal-image-comparison", RULES_ID, RULES_VERSION
        )
    # the raw answer carries each sub-task's confidence (the result keeps the shared schema)
    confidence = gw.plans[(p.req.instruction, p.req.task)][1].confidence
    raw = orjson.dumps({**result.model_dump(mode="json"), "confidence": confidence}).decode()
    return _body(result, raw, "instruction-parser", RULES_ID, RULES_VERSION)


@handler("detect")
async def detect(gw: Gateway, spec: Spec, p: Prepared) -> Body:
    """Open-vocabulary detection: "red cube . blue bowl" → scored boxes."""
    req = p.req
    assert isinstance(req, DetectRequest)
    phrases = [s.strip() for s in re.split(r"\s*[.;,]\s*", req.prompt) if s.strip()]
    if not phrases:
        raise ProblemError(422, 'prompt names no phrase; separate phrases with " . "')
    loc = await gw.backend(spec.locator).locate(p, phrases, req.box_threshold)
    boxes: list[Box] = [d.box for ph in phrases for d in loc.found.get(ph, [])]
    result = DetectResult(boxes=boxes)
    return _body(result, loc.raw, loc.model, loc.prompt_id, loc.prompt_version)
