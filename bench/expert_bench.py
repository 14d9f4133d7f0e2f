"""Scripted expert success rate per task over many seeds (proves every task is solvable).

python -m bench.expert_bench [--seeds 20] [--tasks push_button,...]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from services.sim.core import TASKS, make_env, run_expert


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument(
        "--random-start", type=int, default=0, help="random actions before the expert takes over"
    )
    args = ap.parse_args(argv)
    print(
        f"{'task':<16}{'success':>9}{'interf.':>9}{'steps':>8}{'limit':>7}{'s/ep':>7}  failed seeds"
    )
    for task in args.tasks.split(","):
        ok, interf, steps, failed = 0, 0, [], []
        t0 = time.perf_counter()
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            env = make_env(task, seed, (64, 64))
            rng = np.random.default_rng(seed)
            for _ in range(args.random_start):
                a = rng.uniform(-0.05, 0.05, 7)
                a[3:6], a[6] = 0.0, float(rng.random() > 0.5)
                env.act(a)
            info = run_expert(env, env.step_limit - env.step_count)
            good = bool(info["success"]) and not info["interference_moved"]
            ok += good
            interf += bool(info["interference_moved"])
            steps.append(int(info["step"]))  # type: ignore[call-overload]
            if not good:
                failed.append(seed)
            limit = env.step_limit
            env.close()
        per = (time.perf_counter() - t0) / args.seeds
        rate = 100.0 * ok / args.seeds
        mean = float(np.mean(steps))
        print(f"{task:<16}{rate:>8.1f}%{interf:>9}{mean:>8.1f}{limit:>7}{per:>7.2f}  {failed}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
