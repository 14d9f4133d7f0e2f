"""The README's main job (``make demo``): bring the stack up and run a short VLMPC episode.

Starts the four services as local processes (``local`` VLM backend; Redis if ``REDIS_URL``
answers, the in-process cache otherwise), checks every ``/readyz``, runs one episode per
``--methods`` entry on ``--task`` through the planner's REST API, writes each episode's GIF (boxes
drawn) and trace plus a ``summary.json`` under ``--out``, prints a table, and stops the services.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from services.common.planner_api import EpisodeCreate, PlannerClient, PlannerError
from services.common.sim_api import SimClient
from services.launcher import SERVICES, Stack


async def run_episode(
    urls: dict[str, str], out: Path, task: str, method: str, seed: int, steps: int,
    params: dict[str, Any],
) -> dict[str, Any]:  # fmt: skip
    async with PlannerClient(urls["planner"]) as planner, SimClient(urls["sim"]) as sim:
        t0 = time.perf_counter()
        ep = await planner.create_episode(
            EpisodeCreate(task=task, method=method, seed=seed, max_steps=steps, params=params)
        )
        print(f"{method}: {ep.instruction!r} (episode {ep.id}, up to {ep.max_steps} steps)")
        gt0 = await sim.ground_truth(ep.env_id)
        step_ms = []
        while True:
            r = await planner.step(ep.id)
            step_ms.append(r.timings.total_ms)
            a = np.round(r.actions[0][:3], 3).tolist()
            print(f"  step {r.step:>2}: a[:3]={a} status={r.status} {r.timings.total_ms:.0f} ms")
            if r.done:
                break
        gt1 = await sim.ground_truth(ep.env_id)
        (out / f"{method}_{task}.gif").write_bytes(await planner.video(ep.id))
        trace = await planner.trace(ep.id)
        (out / f"{method}_{task}_trace.json").write_text(trace.model_dump_json())
        status = await planner.status(ep.id)
        moved = float(np.linalg.norm(np.subtract(gt1.ee_position_m, gt0.ee_position_m)))
        return {
            "method": method, "task": task, "seed": seed, "instruction": ep.instruction,
            "status": status.status, "success": status.success, "steps": status.steps,
            "interference_moved": status.interference_moved,
            "subgoal_progress": gt1.info.subgoal_progress,
            "end_effector_travel_m": round(moved, 3),
            "median_step_ms": round(float(np.median(step_ms)), 1),
            "episode_s": round(time.perf_counter() - t0, 1),
            "gif": str(out / f"{method}_{task}.gif"),
        }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    ap.add_argument("--task", default="push_button")
    ap.add_argument("--methods", default="vlmpc,traj-vlmpc", help="comma-separated planner methods")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=20, help="step limit per episode")
    ap.add_argument("--samples", type=int, default=32, help="N candidate sequences")
    ap.add_argument("--horizon", type=int, default=3, help="T actions per candidate")
    ap.add_argument("--base-port", type=int, default=8000, help="planner's port; others follow")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    ports = {name: port - 8000 + args.base_port for name, port in SERVICES.items()}
    env = {"GATEWAY_BACKEND": "local", "PLANNER_RUNS_DIR": str(args.out / "runs")}
    stack = Stack(ports=ports, env=env, log_dir=args.out / "logs", ready_timeout_s=180.0)
    print("starting sim, vlm_gateway, predictor, planner ...", flush=True)
    with stack:
        print(f"cache: {stack.cache}")
        urls = stack.urls()
        with httpx.Client(timeout=10.0) as client:
            for name, url in urls.items():
                r = client.get(f"{url}/readyz")
                print(f"  {name:<12} {url}/readyz -> {r.status_code} {r.json().get('checks')}")
                if r.status_code != 200:
                    return 1
        params = {"num_samples": args.samples, "horizon": args.horizon}
        rows = []
        for method in [m.strip() for m in args.methods.split(",") if m.strip()]:
            try:
                rows.append(asyncio.run(run_episode(
                    urls, args.out, args.task, method, args.seed, args.steps, params
                )))  # fmt: skip
            except PlannerError as e:
                print(f"{method}: failed: {e}", file=sys.stderr)
                return 1
    (args.out / "summary.json").write_text(json.dumps(rows, indent=2))
    print(f"\n{'method':<14} {'status':<8} {'steps':>5} {'progress':>8} {'ms/step':>8}  gif")
    for row in rows:
        print(
            f"{row['method']:<14} {row['status']:<8} {row['steps']:>5} "
            f"{row['subgoal_progress']:>8.2f} {row['median_step_ms']:>8.0f}  {row['gif']}"
        )
    print(f"summary: {args.out / 'summary.json'}; services stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
