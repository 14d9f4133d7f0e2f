"""End-to-end: Traj-VLMPC on test paraphrases against the sim's own templates, same seeds.

    .venv/bin/python -m bench.parse_e2e_bench [--per-case 1] [--split test]

Each paraphrase of ``tests/vlm_gateway/data/paraphrases.psv`` that expects a plan (refusals
have no episode) runs on test seeds (20000+) whose scene it describes: a push_button paraphrase
of the red button gets a seed whose target is the red button, a move_to_area one a seed whose
area is the one it names. The same seed then runs with the sim's own template instruction. The
episodes run in process as ``bench.traj_bench`` runs them (local backend, default settings,
the instruction given as the planner's override). Prints success per task on both.
"""

from __future__ import annotations

import argparse
import asyncio
import os
from collections import defaultdict

import torch

from bench.parse_bench import Case, load
from bench.traj_bench import local_gateway, safe_episode
from services.common.seeds import SPLITS
from services.planner.traj.config import TrajConfig
from services.sim.core import make_env


def _fits(case: Case, env: object) -> bool:
    """The seed's scene is the one the paraphrase describes (button colour, board area)."""
    last = case.plan[-1]
    if case.task == "push_button":
        return last.target == f"{env.task.target}_button"  # type: ignore[attr-defined]
    if case.task == "move_to_area":
        area = str(env.task.area).removesuffix(" corner").replace(" ", "_")  # type: ignore[attr-defined]
        return last.destination == f"board:{area}"
    return True


def seeds_for(cases: list[Case], per_case: int, split: str) -> list[tuple[Case, int]]:
    out, next_seed = [], defaultdict(lambda: SPLITS[split].start)
    for c in cases:
        found = 0
        while found < per_case:
            seed = next_seed[c.task]
            next_seed[c.task] += 1
            env = make_env(c.task, seed, image_size=(32, 32))
            try:
                ok = _fits(c, env)
            finally:
                env.close()
            if ok:
                out.append((c, seed))
                found += 1
    return out


async def run(pairs: list[tuple[Case, int]], size: int) -> None:
    cfg = TrajConfig(trace_picture=False)
    tally: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0])
    async with local_gateway() as gw:
        for c, seed in pairs:
            para = await safe_episode(c.task, seed, cfg, gw, size, instruction=c.text)
            tmpl = await safe_episode(c.task, seed, cfg, gw, size)
            for key in (c.task, "all"):
                tally[key][0] += int(para["success"])
                tally[key][1] += int(tmpl["success"])
                tally[key][2] += 1
            if para["success"] != tmpl["success"]:
                print(f"    seed {seed} {c.task}: paraphrase {para['success']}, "
                      f"template {tmpl['success']}: {c.text!r}", flush=True)  # fmt: skip
    for key, (p, t, n) in sorted(tally.items(), key=lambda kv: kv[0] == "all"):
        print(f"  {key:<15} paraphrase {p:>2}/{n} = {100 * p / n:5.1f} %   "
              f"template {t:>2}/{n} = {100 * t / n:5.1f} %")  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", choices=("dev", "test"), default="test")
    ap.add_argument("--per-case", type=int, default=1, help="seeds per paraphrase")
    ap.add_argument("--size", type=int, default=128, help="camera image size")
    args = ap.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("PLANNER_TORCH_THREADS", "1")))
    cases = [c for c in load() if c.split == args.split and c.refusal is None]
    pairs = seeds_for(cases, args.per_case, args.split)
    lo, hi = min(s for _, s in pairs), max(s for _, s in pairs)
    print(f"traj-vlmpc, local backend, {len(pairs)} {args.split} paraphrases, seeds {lo}-{hi}")
    asyncio.run(run(pairs, args.size))


if __name__ == "__main__":
    main()
