"""Goal-image reasoning of the ``local`` backend against the instruction parser, on dev seeds.

    .venv/bin/python -m bench.goal_plan_bench [--seeds 30] [--offset 0] [--every 10]
        [--closed-loop 5]

For each task and dev seed, the gateway (in process, ``no-store``) gets what a goal episode
sends: O_t with depth, camera and proprioception, the goal image G, no instruction, no task.
Its ``/v1/decompose`` plan is compared with ``parse_instruction`` of the episode's instruction
(verb, target and destination of every sub-task, in order; target ≥ 95 % per task). Then along
the scripted expert's rollout (every ``--every`` steps until success; the expert only moves the
scene, the gateway sees images) the goal plan is checked again, and φC / φs on goal input are
compared with the same calls on language input (instruction, no goal image). ``ms p50`` is the
server-side latency of the first (plan-computing) call per state.

``--closed-loop N`` also runs φs alone in closed loop (the action each step is μ_VLM of Eq. 2,
what VLMPC samples around; no candidates, no predictor) on the first N seeds, once on goal
input and once on language input: the goal plan must steer as well as the parsed one.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
from collections import defaultdict
from typing import Any

import numpy as np
import orjson
import torch

from services.common.codecs import encode_png
from services.common.gateway_api import (
    DecomposeRequest,
    DirectionRequest,
    DirectionResult,
    GatewayRequest,
    LocalizeRequest,
    LocalizeResult,
)
from services.common.problems import ProblemError
from services.common.schemas import Observation
from services.common.seeds import split_seeds
from services.common.service import ServiceMetrics
from services.planner import conditional_sampling as cs
from services.planner.settings import PlannerSettings
from services.planner.vlmpc import holding, remember_progress
from services.sim.core import TASKS, make_env, make_expert
from services.vlm_gateway.cache import LRUStore
from services.vlm_gateway.gateway import Gateway
from services.vlm_gateway.scene import parse_instruction
from services.vlm_gateway.settings import GatewaySettings

Key = list[tuple[str, str, str | None]]
W_M, W_R = PlannerSettings().w_m, PlannerSettings().w_r


def inputs(obs: Observation, settled: int | None = None) -> dict[str, Any]:
    """What an episode sends besides G or L (the planner's request, ``vlmpc._ask_vlm``)."""
    pos = obs.ee_pose.position_m
    hints = {f"ee_{a}_m": round(float(v), 4) for a, v in zip("xyz", pos, strict=True)}
    held = holding(obs.gripper_closed, obs.gripper_width_m)
    return {
        "image": obs.rgb,
        "depth": obs.depth,
        "intrinsics": obs.intrinsics,
        "world_T_cam": obs.world_T_cam,
        "achieved": [
            {"grasped": held, "gripper_closed": obs.gripper_closed, **hints},
            *([str(settled)] if settled is not None else []),
        ],
    }


async def ask(gw: Gateway, endpoint: str, req: GatewayRequest) -> tuple[int, dict[str, Any]]:
    try:
        return 200, orjson.loads(await gw.handle(endpoint, req, "no-store"))
    except ProblemError as e:
        return e.status, {"detail": e.detail}


def key(subtasks: list[dict[str, Any]]) -> Key:
    return [(t["verb"], t["target"], t.get("destination")) for t in subtasks]


async def state_checks(
    gw: Gateway, obs: Observation, goal: str, instruction: str, want: Key, want_avoid: set[str]
) -> dict[str, Any]:
    """Goal plan == parsed plan; φC and φs on goal input == on language input."""
    base = inputs(obs)
    goal_in = {**base, "goal_image": goal}
    lang_in = {**base, "instruction": instruction}
    status, dec = await ask(gw, "decompose", DecomposeRequest(**goal_in))
    plan_ok = status == 200 and key(dec["result"]["subtasks"]) == want
    out: dict[str, Any] = {"plan": plan_ok, "refused": status != 200}
    if status == 200:  # the first call on this (O_t, G): both segmentations, the comparison
        out["ms"] = dec["latency_ms"]
    (sg, g), (sl, lang) = [
        await ask(gw, "localize", LocalizeRequest(**x)) for x in (goal_in, lang_in)
    ]
    pick = ("subtask_index", "sub_goal_name")
    out["localize"] = sg == sl == 200 and all(g["result"][k] == lang["result"][k] for k in pick)
    (dg, g), (dl, lang) = [
        await ask(gw, "direction", DirectionRequest(**x)) for x in (goal_in, lang_in)
    ]
    axes = ("dx", "dy", "dz", "g")
    out["direction"] = dg == dl == 200 and all(g["result"][a] == lang["result"][a] for a in axes)
    if status == 200:
        parsed_avoid = set().union(*(t.get("avoid", []) for t in dec["result"]["subtasks"]))
        out["avoid"] = parsed_avoid >= want_avoid
    return out


async def run(seeds: list[int], every: int) -> None:
    gw = Gateway(GatewaySettings(), LRUStore(), ServiceMetrics("bench"))
    vocab = gw.vocab
    print(f"dev seeds {seeds[0]}–{seeds[-1]} (n={len(seeds)}), 128×128, goal input only")
    head = (
        f"{'task':<15}{'plan@start':>12}{'avoid⊇':>8}{'plan@rollout':>14}"
        f"{'φC agrees':>11}{'φs agrees':>11}{'refused':>9}{'ms p50':>8}  failed seeds (start)"
    )
    print(head)
    start_acc: list[float] = []
    for task in TASKS:
        start: list[bool] = []
        avoid: list[bool] = []
        along: dict[str, list[bool]] = defaultdict(list)
        failed = []
        ms: list[float] = []
        for seed in seeds:
            env = make_env(task, seed, (128, 128))
            try:
                goal = encode_png(env.goal_image())
                parsed = parse_instruction(env.instruction, vocab)[1]
                want = [(t.verb, t.target, t.destination) for t in parsed]
                want_avoid = {a for t in parsed for a in t.avoid}
                expert, step, info_success = make_expert(env), 0, False
                while True:
                    checks = await state_checks(
                        gw, env.observe(), goal, env.instruction, want, want_avoid
                    )
                    if step == 0:
                        start.append(checks["plan"])
                        avoid.append(checks.get("avoid", False))
                        if not checks["plan"]:
                            failed.append(seed)
                    for k in ("plan", "localize", "direction", "refused"):
                        along[k].append(checks[k])
                    if "ms" in checks:
                        ms.append(checks["ms"])
                    for _ in range(every):
                        _, _, info = env.act(expert.act())
                        step += 1
                        info_success = bool(info["success"])
                        if info_success:
                            break
                    if info_success or step >= env.step_limit:
                        break
            finally:
                env.close()

        def pc(xs: list[bool]) -> str:
            return f"{100 * sum(xs) / max(1, len(xs)):.1f}%"

        start_acc.append(sum(start) / len(start))
        print(
            f"{task:<15}{pc(start):>12}{pc(avoid):>8}{pc(along['plan']):>14}"
            f"{pc(along['localize']):>11}{pc(along['direction']):>11}"
            f"{sum(along['refused']):>5}/{len(along['refused']):<3}"
            f"{statistics.median(ms) if ms else float('nan'):>8.1f}  {failed}"
        )
    print(
        f"plan accuracy at the first observation: min {100 * min(start_acc):.1f}% over tasks, "
        f"mean {100 * statistics.mean(start_acc):.1f}% (target >= 95% per task)"
    )


async def closed_loop(gw: Gateway, task: str, seed: int, goal_input: bool) -> tuple[bool, str]:
    """One episode steered by φs alone: (success, why it ended)."""
    env = make_env(task, seed, (128, 128))
    try:
        goal, state = encode_png(env.goal_image()), {}  # type: ignore[var-annotated]
        for step in range(env.step_limit):
            obs = env.observe()
            base = inputs(obs, state.get("settled_upto"))
            req = (
                {**base, "goal_image": goal}
                if goal_input
                else {**base, "instruction": env.instruction}
            )
            s1, loc = await ask(gw, "localize", LocalizeRequest(**req))
            s2, d = await ask(gw, "direction", DirectionRequest(**req))
            if s1 != 200 or s2 != 200:
                return False, f"gateway {s1 if s1 != 200 else s2} at step {step}"
            remember_progress(LocalizeResult.model_validate(loc["result"]), state)
            signs = DirectionResult.model_validate(d["result"]).as_list()
            a = cs.mu_vlm(torch.tensor(signs, dtype=torch.float32), W_M, W_R).numpy()
            _, _, info = env.act(a.astype(np.float64))
            if info["success"]:
                return True, f"{step + 1} steps"
        return False, "step limit"
    finally:
        env.close()


async def run_closed_loop(seeds: list[int]) -> None:
    gw = Gateway(GatewaySettings(), LRUStore(), ServiceMetrics("bench"))
    print(f"φs alone in closed loop (μ_VLM, w_m {W_M} m), dev seeds {seeds}: successes")
    print(f"{'task':<15}{'goal input':>12}{'language':>10}  goal-input failures")
    for task in TASKS:
        goal = [await closed_loop(gw, task, s, True) for s in seeds]
        lang = [await closed_loop(gw, task, s, False) for s in seeds]
        fails = [f"{s}: {why}" for s, (ok, why) in zip(seeds, goal, strict=True) if not ok]
        n = len(seeds)
        print(
            f"{task:<15}{sum(ok for ok, _ in goal):>8}/{n:<3}{sum(ok for ok, _ in lang):>6}/{n:<3}"
            f"  {'; '.join(fails)}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--offset", type=int, default=0, help="first dev seed")
    ap.add_argument("--every", type=int, default=10, help="expert steps between checks")
    ap.add_argument("--closed-loop", type=int, default=0, help="seeds for the closed loop")
    ap.add_argument("--skip-plans", action="store_true", help="only the closed loop")
    a = ap.parse_args()
    if not a.skip_plans:
        asyncio.run(run(split_seeds("dev", a.seeds, a.offset), a.every))
    if a.closed_loop:
        asyncio.run(run_closed_loop(split_seeds("dev", a.closed_loop, a.offset)))


if __name__ == "__main__":
    main()
