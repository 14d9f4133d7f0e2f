"""A local cluster survives losing a planner and a sim mid-run, with every episode unchanged.

Redis (the real one, under a key prefix of its own), two planners sharing their episodes in it,
two sims, the gateway and the predictor as processes on loopback; the evaluation's round-robin
pool (services.eval.pool) in front of the planners, so each episode's steps alternate between
them. Ten short episodes (dev seeds) run twice: fault-free, then with one planner and one sim
killed (SIGKILL) mid-run and restarted a little later. Every episode must finish, with no step
lost or repeated, and with the same outcome — success, steps, every action — as without faults.
"""

from __future__ import annotations

import asyncio
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest

from services.common.planner_api import EpisodeCreate
from services.common.seeds import split_seeds
from services.eval.pool import PlannerPool
from services.launcher import Stack
from tests.redis_keys import REDIS_URL, delete_keys, redis_up

PORTS = {"sim": 18501, "sim-2": 18502, "vlm_gateway": 18503, "predictor": 18504,
         "planner": 18505, "planner-2": 18506}  # fmt: skip
SEEDS = split_seeds("dev", 10)
TASK, METHOD, MAX_STEPS = "push_button", "vlmpc-prior", 12  # one action per step, no predictor
IN_FLIGHT = 4


pytestmark = pytest.mark.skipif(not redis_up(), reason=f"no Redis at {REDIS_URL}")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    tmp = tmp_path_factory.mktemp("cluster")
    prefix = f"vlmpc-test:cluster:{uuid.uuid4().hex[:8]}"
    env = {
        "REDIS_URL": REDIS_URL,
        "PLANNER_STATE_STORE": "redis",
        "PLANNER_REDIS_PREFIX": f"{prefix}:planner:",
        "GATEWAY_CACHE_NAMESPACE": f"{prefix}:gateway",
        "PLANNER_LOCK_TTL_S": "3",  # a killed planner's lock is free again after 3 s
        "PLANNER_RUNS_DIR": str(tmp / "runs"),  # shared, like the runs volume
    }
    with Stack(ports=PORTS, env=env, log_dir=tmp / "logs", ready_timeout_s=300) as stack:
        yield stack
    delete_keys(f"{prefix}:*")


@dataclass
class Outcome:
    seen: list[int] = field(default_factory=list)  # StepResult.step, as the client saw them
    actions: list[list[list[float]]] = field(default_factory=list)
    success: bool = False
    steps: int = 0
    moved_env: bool = False
    trace_steps: list[int] = field(default_factory=list)
    trace_actions: list[Any] = field(default_factory=list)


async def _episode(
    pool: PlannerPool, seed: int, progress: list[int], live: dict[int, str]
) -> Outcome:
    req = EpisodeCreate(task=TASK, method=METHOD, seed=seed, max_steps=MAX_STEPS)
    ep = await pool.create_episode(req)
    live[seed] = ep.env_id
    out = Outcome()
    done = ep.done
    while not done:
        r = await pool.step(ep.id, expect=len(out.seen))
        out.seen.append(r.step)
        out.actions.append(r.actions)
        progress[0] += 1
        done = r.done
    live.pop(seed)
    status = await pool.status(ep.id)
    trace = await pool.trace(ep.id)
    await pool.delete(ep.id)
    out.success, out.steps, out.moved_env = status.success, status.steps, status.env_id != ep.env_id
    out.trace_steps = [s["step"] for s in trace.steps]
    out.trace_actions = [s["actions"] for s in trace.steps]
    return out


async def _run(stack: Stack, faults: bool) -> tuple[dict[int, Outcome], PlannerPool, list[str]]:
    events: list[str] = []
    progress = [0]
    live: dict[int, str] = {}  # seed → env id at creation, while the episode runs
    sem = asyncio.Semaphore(IN_FLIGHT)
    async with PlannerPool(stack.replicas("planner"), timeout_s=120.0, retry_s=90.0) as pool:

        async def one(seed: int) -> tuple[int, Outcome]:
            async with sem:
                return seed, await _episode(pool, seed, progress, live)

        def waiting(steps: int) -> bool:  # and episodes are still running
            return progress[0] < steps and any(not t.done() for t in tasks[: len(SEEDS)])

        async def chaos() -> None:
            while waiting(12):
                await asyncio.sleep(0.05)
            sim = await _holder(stack, list(live.values()))
            stack.kill("planner")  # mid-step: IN_FLIGHT episodes are being stepped
            stack.kill(sim)
            events.append(f"killed planner and {sim} after {progress[0]} steps")
            at = progress[0]
            while waiting(at + 10):  # the survivors carry every episode on
                await asyncio.sleep(0.05)
            for name in (sim, "planner"):
                secs = await asyncio.to_thread(stack.restart, name)
                events.append(f"{name} back after {progress[0]} steps ({secs:.1f} s to ready)")

        tasks: list[asyncio.Task[Any]] = [asyncio.create_task(one(s)) for s in SEEDS]
        if faults:
            tasks.append(asyncio.create_task(chaos()))
        done = await asyncio.gather(*tasks)
    return dict(x for x in done if x is not None), pool, events


async def _holder(stack: Stack, env_ids: list[str]) -> str:
    """The sim process holding the most of these envs (so its loss matters)."""
    import httpx

    held = dict.fromkeys([n for n in stack.ports if n.startswith("sim")], 0)
    async with httpx.AsyncClient(timeout=5.0) as c:
        for name in held:
            for env_id in env_ids:
                r = await c.get(f"{stack.urls()[name]}/envs/{env_id}")
                held[name] += r.status_code == 200
    return max(held, key=lambda n: held[n])


def _restores(stack: Stack) -> float:
    import httpx

    total = 0.0
    for url in stack.replicas("planner"):
        for line in httpx.get(f"{url}/metrics", timeout=5).text.splitlines():
            if line.startswith("planner_env_restores_total{"):
                total += float(line.split()[-1])
    return total


def test_a_planner_and_a_sim_killed_mid_run_change_no_episode(cluster: Stack) -> None:
    clean, clean_pool, _ = asyncio.run(_run(cluster, faults=False))
    faulted, pool, events = asyncio.run(_run(cluster, faults=True))
    for run in (clean, faulted):
        assert sorted(run) == SEEDS  # every episode finished
        for out in run.values():
            n = out.steps
            assert 0 < n <= MAX_STEPS
            assert out.seen == list(range(1, n + 1))  # none lost, none repeated
            assert out.trace_steps == list(range(n)) and out.trace_actions == out.actions
    for seed in SEEDS:
        a, b = clean[seed], faulted[seed]
        assert (b.success, b.steps, b.actions) == (a.success, a.steps, a.actions), seed
    # the faults happened and were survived, not avoided
    assert len(events) == 3, events
    assert all(clean_pool.served[u] > 0 for u in clean_pool.urls)
    assert all(pool.served[u] > 0 for u in pool.urls)
    assert sum(pool.retries.values()) > 0
    moved = sum(o.moved_env for o in faulted.values())
    assert moved > 0
    steps = sum(o.steps for o in faulted.values())
    print(
        f"\ncluster: {len(faulted)} episodes, {steps} steps, "
        f"{sum(o.success for o in faulted.values())} successes, identical to the fault-free run; "
        f"{'; '.join(events)}; client retries {dict(pool.retries)}; "
        f"answers per planner {dict(pool.served)}; envs moved {moved}; "
        f"planner env restores (since restart) {_restores(cluster):.0f}"
    )
