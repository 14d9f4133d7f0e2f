"""Collect training episodes for DMVFN-Act from the simulator core (no HTTP).

``python -m services.predictor.collect --out data/episodes --seeds 10000:10040`` (train seeds)
records, for every task and seed, one episode per behaviour policy: the scripted expert with
noise, an exploratory random walk of the end effector with gripper toggles, and a mix of the
two. Each episode is a fixed number of steps at the predictor's resolution; a shard (one
``.npz`` per task and seed block) holds

* ``frames``  uint8   [E, L+1, H, W, 3]  O_0 … O_L
* ``actions`` float32 [E, L, 7]          a_1 … a_L as commanded (a_k moves O_{k-1} → O_k)
* ``ee``      float32 [E, L+1, 3]        end-effector position (evaluation only)
* ``K``, ``world_T_cam``                 the camera (fixed per scene), for the evaluation
* ``task``, ``seed``, ``policy``         per-episode labels
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

MAX_STEP_M = 0.05  # the sim's per-step translation limit (services.sim Limits.max_step_m)
WORKSPACE_LO = np.array([0.38, -0.25, 0.02])  # the part of the workspace the camera sees
WORKSPACE_HI = np.array([0.76, 0.25, 0.25])


@dataclass
class Explorer:
    """Random walk of the end effector: smooth velocity, gripper toggles, pulled off the walls."""

    rng: np.random.Generator
    speed_m: float = 0.03
    smooth: float = 0.6
    toggle_p: float = 0.08
    rot_p: float = 0.15

    def __post_init__(self) -> None:
        self.v = self.rng.normal(0, self.speed_m, 3)
        self.g = float(self.rng.integers(0, 2))

    def act(self, ee: np.ndarray) -> np.ndarray:
        kick = self.rng.normal(0, self.speed_m, 3)
        if self.rng.random() < 0.1:  # occasional still or abrupt steps
            kick *= self.rng.choice([0.0, 3.0])
        self.v = self.smooth * self.v + (1 - self.smooth) * kick * 1.6
        # steer back inside the workspace instead of grinding against its walls
        self.v += np.clip(WORKSPACE_LO - (ee + self.v), 0, None) * 1.5
        self.v -= np.clip((ee + self.v) - WORKSPACE_HI, 0, None) * 1.5
        step = self.v * min(1.0, float(MAX_STEP_M / (np.linalg.norm(self.v) + 1e-9)))
        if self.rng.random() < self.toggle_p:
            self.g = 1.0 - self.g
        rot = self.rng.normal(0, 0.08, 3) if self.rng.random() < self.rot_p else np.zeros(3)
        return np.concatenate([step, rot, [self.g]]).astype(np.float32)


def _noisy(a: np.ndarray, rng: np.random.Generator, sigma_m: float) -> np.ndarray:
    a = np.asarray(a, np.float64).copy()
    a[:3] += rng.normal(0, sigma_m, 3)
    n = np.linalg.norm(a[:3])
    if n > MAX_STEP_M:
        a[:3] *= MAX_STEP_M / n
    return a.astype(np.float32)


PolicyStep = Callable[[Any, int], np.ndarray]


def _policy(name: str, rng: np.random.Generator) -> PolicyStep:
    from services.sim.core import expert_action

    explorer = Explorer(rng)
    period = int(rng.integers(4, 10))

    def expert_noisy(env: Any, k: int) -> np.ndarray:
        return _noisy(expert_action(env), rng, 0.008)

    def explore(env: Any, k: int) -> np.ndarray:
        return explorer.act(env.ee_position())

    def mixed(env: Any, k: int) -> np.ndarray:
        if (k // period) % 2 == 0:
            return _noisy(expert_action(env), rng, 0.012)
        return explorer.act(env.ee_position())

    table: dict[str, PolicyStep] = {"expert": expert_noisy, "explore": explore, "mixed": mixed}
    return table[name]


POLICIES = ("expert", "explore", "mixed")


def record_episode(
    task: str, seed: int, policy: str, steps: int, size: tuple[int, int]
) -> dict[str, np.ndarray]:
    """One episode of ``steps`` actions; once the expert is done, the explorer takes over."""
    from services.sim.core import make_env

    rng = np.random.default_rng([seed, POLICIES.index(policy), zlib.crc32(task.encode()) % 10_000])
    env = make_env(task, seed, image_size=size)
    try:
        act = _policy(policy, rng)
        fallback = Explorer(rng)
        frames, actions, ee = [env.render()[0]], [], [env.ee_position()]
        done = False
        for k in range(steps):
            a = fallback.act(env.ee_position()) if done else act(env, k)
            _, done_now, _ = env.act(a)
            done = done or done_now
            frames.append(env.render()[0])
            actions.append(a)
            ee.append(env.ee_position())
        cam = env.camera()
        return {
            "frames": np.stack(frames).astype(np.uint8),
            "actions": np.stack(actions).astype(np.float32),
            "ee": np.stack(ee).astype(np.float32),
            "K": cam.K.astype(np.float32),
            "world_T_cam": cam.world_T_cam.astype(np.float32),
        }
    finally:
        env.close()


def record_shard(path: Path, task: str, seeds: list[int], steps: int, size: tuple[int, int]) -> int:
    eps, labels = [], []
    for seed in seeds:
        for policy in POLICIES:
            eps.append(record_episode(task, seed, policy, steps, size))
            labels.append((task, seed, policy))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(
        tmp,
        frames=np.stack([e["frames"] for e in eps]),
        actions=np.stack([e["actions"] for e in eps]),
        ee=np.stack([e["ee"] for e in eps]),
        K=eps[0]["K"],
        world_T_cam=eps[0]["world_T_cam"],
        task=np.array([t for t, _, _ in labels]),
        seed=np.array([s for _, s, _ in labels], np.int64),
        policy=np.array([p for _, _, p in labels]),
    )
    tmp.rename(path)  # a shard exists only once complete, so a rerun resumes where it stopped
    return len(eps)


def _job(args: tuple[Path, str, list[int], int, tuple[int, int]]) -> tuple[str, int]:
    path, task, seeds, steps, size = args
    if path.exists():
        return path.name, 0
    return path.name, record_shard(path, task, seeds, steps, size)


def parse_range(text: str) -> list[int]:
    """``"0:40"`` → 0…39; ``"1000:1010"``; ``"3"`` → [3]."""
    if ":" in text:
        lo, hi = (int(x) for x in text.split(":", 1))
        return list(range(lo, hi))
    return [int(text)]


def main(argv: list[str] | None = None) -> None:
    from services.sim.core import TASKS

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=Path("data/episodes"))
    p.add_argument(
        "--seeds", default="10000:10040", help="START:STOP, train seeds (held-out: dev 1000:1005)"
    )
    p.add_argument("--tasks", default="all", help="comma-separated task names, or all")
    p.add_argument("--steps", type=int, default=32, help="actions per episode")
    p.add_argument("--size", type=int, default=64, help="image side in pixels")
    p.add_argument("--seeds-per-shard", type=int, default=5)
    p.add_argument("--workers", type=int, default=1)
    a = p.parse_args(argv)
    tasks = sorted(TASKS) if a.tasks == "all" else a.tasks.split(",")
    seeds = parse_range(a.seeds)
    jobs = []
    for task in tasks:
        for i in range(0, len(seeds), a.seeds_per_shard):
            block = seeds[i : i + a.seeds_per_shard]
            name = f"{task}_s{block[0]:05d}-{block[-1]:05d}_L{a.steps}_{a.size}px.npz"
            jobs.append((a.out / name, task, block, a.steps, (a.size, a.size)))
    t0, total = time.perf_counter(), 0
    with mp.get_context("spawn").Pool(a.workers) as pool:
        for name, n in pool.imap_unordered(_job, jobs):
            total += n
            print(f"{name}: {n} episodes ({time.perf_counter() - t0:.0f} s)", flush=True)
    print(f"done: {total} new episodes in {time.perf_counter() - t0:.0f} s -> {a.out}")


if __name__ == "__main__":
    main()
