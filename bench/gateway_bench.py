"""VLM gateway benchmark: cache-hit latency over HTTP, local latency per endpoint, local accuracy.

    .venv/bin/python -m bench.gateway_bench [--scenes 240] [--hits 300] [--port 18190]
    .venv/bin/python -m bench.gateway_bench --parts hits          # the cache figures only

1. Cache-hit latency over HTTP (p50/p95): a real gateway process on loopback, one identical
   ``/v1/localize`` call repeated — in-process LRU, Redis + L1, Redis alone, and during a Redis
   stall (SIGSTOP of a private redis-server); see :mod:`bench.gateway_cache`.
2. ``local`` backend latency per endpoint at 128×128 (target ≤ 20 ms), computed every time
   (``no-store``), with depth and camera sent, in process.
3. ``local`` accuracy against the sim's ground-truth boxes over random scenes of all tasks
   (random seeds, 0–40 scripted-expert steps so the arm moves, occludes and carries objects):
   detection rate and mean IoU per class (targets ≥ 95 %, ≥ 0.7). The task is *not* given: the
   gateway infers the scene from the instruction, as it must for a plain language request.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import time
from collections import defaultdict

import numpy as np
import orjson

from bench import gateway_cache
from services.common.codecs import encode_png
from services.common.gateway_api import (
    ENDPOINTS,
    RESULTS,
    DetectRequest,
    DirectionRequest,
    LocalizeRequest,
)
from services.common.schemas import Box
from services.common.service import ServiceMetrics
from services.sim.core import TASKS, make_env, make_expert
from services.vlm_gateway.cache import LRUStore
from services.vlm_gateway.gateway import Gateway
from services.vlm_gateway.handlers import display
from services.vlm_gateway.settings import GatewaySettings


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q))


def sim_observation(task: str, seed: int, steps: int, size: int = 128) -> tuple[object, object]:
    env = make_env(task, seed, (size, size))
    try:
        expert = make_expert(env)
        for _ in range(steps):
            env.act(expert.act())
        return env.observe(), env.ground_truth_boxes()
    finally:
        env.close()


async def local_latency(repeats: int) -> None:
    gw = Gateway(GatewaySettings(), LRUStore(), ServiceMetrics("bench"))
    print(f"local backend latency per endpoint at 128x128 (no-store, depth+camera, n={repeats}):")
    scenes = [sim_observation(t, 5, 10)[0] for t in TASKS]
    instructions = {t: make_env(t, 5, (32, 32)).instruction for t in TASKS}
    for endpoint, (req_type, _) in ENDPOINTS.items():
        times = []
        for obs, task in zip(scenes, TASKS, strict=True):
            extra = {"prompt": "gripper . cube . bowl"} if endpoint == "detect" else {}
            req = req_type(
                image=obs.rgb,  # type: ignore[attr-defined]
                instruction=instructions[task],
                depth=obs.depth,  # type: ignore[attr-defined]
                intrinsics=obs.intrinsics,  # type: ignore[attr-defined]
                world_T_cam=obs.world_T_cam,  # type: ignore[attr-defined]
                **extra,
            )
            for _ in range(repeats):
                t0 = time.perf_counter()
                await gw.handle(endpoint, req, "no-store")
                times.append((time.perf_counter() - t0) * 1000)
        assert endpoint in RESULTS
        print(
            f"  {endpoint:<10} p50 {pct(times, 50):6.2f} ms  p95 {pct(times, 95):6.2f} ms  "
            f"target <= 20 ms"
        )


async def accuracy(scenes: int, seed: int) -> None:
    gw = Gateway(GatewaySettings(), LRUStore(), ServiceMetrics("bench"))
    rng = np.random.default_rng(seed)
    ious: dict[str, list[float]] = defaultdict(list)
    found: dict[str, list[int]] = defaultdict(list)
    tasks = list(TASKS)
    t0 = time.perf_counter()
    for i in range(scenes):
        task = tasks[i % len(tasks)]
        env = make_env(task, int(rng.integers(1 << 30)), (128, 128))
        try:
            expert = make_expert(env)
            for _ in range(int(rng.integers(0, 41))):
                env.act(expert.act())
            rgb, _ = env.render()
            truth = env.ground_truth_boxes()
            instruction = env.instruction
        finally:
            env.close()
        phrases = {display(gw, c): c for c in truth}
        req = DetectRequest(
            image=encode_png(rgb), instruction=instruction, prompt=" . ".join(phrases)
        )
        body = await gw.handle("detect", req, "no-store")
        boxes = {b["label"]: Box(**b) for b in orjson.loads(body)["result"]["boxes"]}
        for phrase, cls in phrases.items():
            got = boxes.get(phrase)
            found[cls].append(int(got is not None))
            ious[cls].append(got.iou(truth[cls]) if got is not None else 0.0)
    secs = time.perf_counter() - t0
    print(f"local accuracy vs sim ground truth: {scenes} random scenes, all {len(tasks)} tasks "
          f"({secs:.0f} s), task inferred from the instruction")  # fmt: skip
    print(f"  {'class':<14} {'n':>4} {'detected':>9} {'IoU>=0.5':>9} {'mean IoU':>9}")
    for cls in sorted(ious):
        n = len(ious[cls])
        hit50, det, miou = (
            np.mean([x >= 0.5 for x in ious[cls]]),
            np.mean(found[cls]),
            np.mean(ious[cls]),
        )
        print(f"  {cls:<14} {n:>4} {det:>9.1%} {hit50:>9.1%} {miou:>9.3f}")
    all_found = [x for v in found.values() for x in v]
    all_iou = [x for v in ious.values() for x in v]
    print(f"  {'all':<14} {len(all_iou):>4} {np.mean(all_found):>9.1%} "
          f"{np.mean([x >= 0.5 for x in all_iou]):>9.1%} {np.mean(all_iou):>9.3f}"
          "   targets: detected >= 95 %, mean IoU >= 0.7")  # fmt: skip
    worst = min(ious, key=lambda c: statistics.fmean(ious[c]))
    print(f"  weakest class: {worst} (mean IoU {statistics.fmean(ious[worst]):.3f})")


async def sub_goal_agreement(episodes: int, every: int = 3) -> None:
    """put_in_bowl along expert episodes: does localize name the sim's next sub-goal?"""
    gw = Gateway(GatewaySettings(), LRUStore(), ServiceMetrics("bench"))
    agree: list[int] = []
    for seed in range(episodes):
        env = make_env("put_in_bowl", 1000 + seed, (128, 128))
        try:
            expert = make_expert(env)
            for step in range(env.step_limit):
                env.act(expert.act())
                if step % every:
                    continue
                obs = env.observe()
                want = 1 if env.task.subgoals()[0] else 0  # type: ignore[attr-defined]
                req = LocalizeRequest(
                    image=obs.rgb, instruction=env.instruction, depth=obs.depth,
                    intrinsics=obs.intrinsics, world_T_cam=obs.world_T_cam,
                    achieved=[{"gripper_closed": obs.gripper_closed}],  # proprioception
                )  # fmt: skip
                got = orjson.loads(await gw.handle("localize", req, "no-store"))["result"]
                agree.append(int(got["subtask_index"] == want))
        finally:
            env.close()
    print(
        f"next sub-goal agreement with the sim (put_in_bowl, {episodes} expert episodes, "
        f"{len(agree)} frames, hint: gripper_closed from the observation): {np.mean(agree):.1%}"
    )


async def direction_agreement(episodes: int, every: int = 2) -> None:
    """Does φs (local rules) point where the scripted expert moves? Per axis, where it moves."""
    gw = Gateway(GatewaySettings(), LRUStore(), ServiceMetrics("bench"))
    agree: dict[str, list[int]] = defaultdict(list)
    for task in ("push_button", "put_in_bowl", "move_to_area"):
        for seed in range(episodes):
            env = make_env(task, 2000 + seed, (128, 128))
            try:
                expert = make_expert(env)
                for step in range(env.step_limit):
                    obs = env.observe()
                    action = expert.act()
                    if step % every == 0:
                        req = DirectionRequest(
                            image=obs.rgb, instruction=env.instruction, depth=obs.depth,
                            intrinsics=obs.intrinsics, world_T_cam=obs.world_T_cam,
                            achieved=[{"gripper_closed": obs.gripper_closed}],
                        )  # fmt: skip
                        got = orjson.loads(await gw.handle("direction", req, "no-store"))["result"]
                        for axis, key in enumerate(("dx", "dy", "dz")):
                            if abs(action[axis]) > 0.004:  # the expert clearly moves on this axis
                                agree[f"{task}.{key}"].append(
                                    int(got[key] == int(np.sign(action[axis])))
                                )
                    env.act(action)
                    if env.task.success():  # type: ignore[attr-defined]
                        break
            finally:
                env.close()
    print(
        f"direction (local rules) vs the scripted expert's motion sign, {episodes} episodes/task:"
    )
    for key in sorted(agree):
        print(f"  {key:<18} {np.mean(agree[key]):6.1%}  (n={len(agree[key])})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenes", type=int, default=240)
    ap.add_argument("--hits", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--port", type=int, default=18190)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument(
        "--parts", default="hits,latency,accuracy,subgoal,direction", help="what to measure"
    )
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"machine: {os.cpu_count()} CPUs, load average {load} (latencies scale with it)")
    if "hits" in parts:
        gateway_cache.run(args.port, args.hits)
    if "latency" in parts:
        asyncio.run(local_latency(args.repeats))
    if "accuracy" in parts:
        asyncio.run(accuracy(args.scenes, args.seed))
    if "subgoal" in parts:
        asyncio.run(sub_goal_agreement(args.episodes))
    if "direction" in parts:
        asyncio.run(direction_agreement(max(2, args.episodes // 2)))


if __name__ == "__main__":
    main()
