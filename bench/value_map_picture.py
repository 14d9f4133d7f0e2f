"""The value-map picture of one Traj-VLMPC plan: an in-process episode run until the first plan
of a given phase, its trace's ``value_map_png`` written to a file (the README's picture).

    .venv/bin/python -m bench.value_map_picture --task put_in_bowl+obstacles --seed 103 \\
        --phase carry --out docs/value_map_obstructed.png
"""

from __future__ import annotations

import argparse
import asyncio
import base64
from pathlib import Path
from typing import Any

import numpy as np

from bench.traj_bench import local_gateway
from services.common.schemas import TaskSpec
from services.planner.base import Clients, EpisodeContext
from services.planner.settings import PlannerSettings
from services.planner.traj.config import TrajConfig
from services.planner.traj.planner import TrajVLMPC


async def picture(task: str, seed: int, phase: str, size: int, after: int) -> dict[str, Any]:
    from services.sim.core import make_env

    env = make_env(task, seed, image_size=(size, size))
    settings = PlannerSettings()
    planner = TrajVLMPC(settings, TrajConfig(trace_picture=True))
    spec = TaskSpec(task=task, instruction=env.instruction)
    state: dict[str, Any] = {}
    seen = 0
    try:
        async with local_gateway() as gw:
            for n in range(env.step_limit):
                ctx = EpisodeContext.from_observation(
                    env.observe(), spec, Clients(gateway=gw), settings, seed=seed * 1000 + n,
                    state=state,
                )  # fmt: skip
                decision = await planner.step(ctx)
                trace = decision.trace
                if trace.get("phase") == phase and "value_map_png" in trace:
                    seen += 1
                    if seen > after:
                        return trace
                for a in decision.actions:
                    if env.step(np.asarray(a)).done:
                        break
    finally:
        env.close()
    raise SystemExit(f"no plan of phase {phase!r} in {task} seed {seed}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--task", default="put_in_bowl+obstacles")
    ap.add_argument("--seed", type=int, default=103, help="a dev seed")
    ap.add_argument("--phase", default="carry", help="hover, carry, …")
    ap.add_argument("--after", type=int, default=0, help="skip this many plans of the phase")
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--out", type=Path, default=Path("docs/value_map_obstructed.png"))
    args = ap.parse_args(argv)
    trace = asyncio.run(picture(args.task, args.seed, args.phase, args.size, args.after))
    args.out.write_bytes(base64.b64decode(trace["value_map_png"]))
    print(
        f"{args.out}: {args.task} seed {args.seed}, phase {trace['phase']}, "
        f"interference {trace['interference']}, chosen candidate {trace['chosen_index']} "
        f"(0 = straight), from {trace['p_init']} to {trace['p_end']}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
