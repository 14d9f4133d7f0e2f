"""Latency of one VLMPC step, broken down; prints figures (no assertions).

Two modes:

* ``compute`` (default): the planner's own work on one step — sampling (Eqs. 1-3), tracking
  (Eq. 11), pixel cost (Eq. 8), VLM cost (Eq. 12), switcher + selection (Eq. 15) — on frames
  rendered by the real sim (oracle rollout in-process), N = 64, T = 5 by default. This is the
  planner-side overhead the issue targets at ≤ 50 ms (predictor and VLM excluded).
* ``stack``: the four services as processes (``services.launcher.Stack``, ports 18040-18043
  and on, four per stack), a ``vlmpc`` episode of a few ``/step`` calls, and the per-step
  breakdown from the trace: gateway, predictor, tracking, costs, sim (observe + act), planner
  overhead. One stack per ``--rollouts`` entry (the predictor's ``PREDICTOR_ROLLOUT``, and
  after ``@`` its ``PREDICTOR_SHARDS``), their episodes stepped in turn so that all see the same
  load: before/after in one run.

    python -m bench.planner_bench                 # compute
    python -m bench.planner_bench --mode stack --steps 5 --rollouts fast,fast@2
    python -m bench.planner_bench --mode stack --steps 20 \
        --rollouts fast+vlm_cost_space=image,fast+vlm_cost_space=world
    python -m bench.planner_bench --mode success --seeds 10 --tasks push_button,put_in_bowl \
        --methods vlmpc,vlmpc-rs,vlmpc-pd,vlmpc-vs,vlmpc-oracle

``success`` runs whole episodes (ports 18050-18053) and prints success rates per method and task;
results are appended to ``runs/bench/success.jsonl`` as they come, so a cut-short run still counts.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import os
import signal
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from services.planner import conditional_sampling as cs
from services.planner.pixel_cost import pixel_cost
from services.planner.settings import PlannerSettings
from services.planner.switcher import switch_costs
from services.planner.tracker import TrackerConfig, centres, track_boxes
from services.planner.vlm_cost import vlm_cost
from services.planner.vlmpc import resize_rgb


def _median_ms(fn: Callable[[], Any], repeat: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000.0)
    return statistics.median(times)


def compute_mode(n: int, t: int, repeat: int, task: str) -> None:
    from services.sim.env import make_env

    s = PlannerSettings(num_samples=n, horizon=t)
    torch.set_num_threads(s.torch_threads)  # as the service does
    env = make_env(task, seed=0)
    rgb, _ = env.render()
    o_t = resize_rgb(rgb, s.image_size)
    gen = torch.Generator().manual_seed(0)
    cfg = cs.SamplingConfig(
        num_samples=n, horizon=t, sigma=(s.sigma_m,) * 3 + (s.sigma_r,) * 3,
        max_step_m=s.max_step_m, max_rot_rad=s.max_rot_rad,
    )  # fmt: skip
    mu = cs.blend_mean(
        cs.mu_vlm(torch.tensor([1, 0, -1, 0, 0, 0, 0]), s.w_m, s.w_r), None, 0.5, 0.5
    )
    seq = cs.sample_sequences(mu, cfg, gen)
    t0 = time.perf_counter()
    frames_np = env.rollout(seq.numpy(), size=(s.image_size, s.image_size))
    rollout_ms = (time.perf_counter() - t0) * 1000.0
    frames = torch.from_numpy(frames_np)
    goal = torch.from_numpy(o_t.copy())
    # boxes of the gripper, a goal and two interference objects from the sim's ground truth
    boxes = _boxes(env.ground_truth_boxes(), s.image_size / rgb.shape[1])
    colours: list[tuple[float, float, float] | None] = [(230.0, 40.0, 230.0)] + [None] * (
        len(boxes) - 1
    )
    tcfg = TrackerConfig(method=s.tracker, stride=s.tracker_stride)
    ot = torch.from_numpy(o_t)
    tracked = track_boxes(ot, frames, boxes, colours, tcfg)
    c = centres(tracked)
    c_pix = pixel_cost(frames, goal)
    c_vlm = vlm_cost(c[0], c[1], c[2:].permute(1, 2, 0, 3), 1.0, 12.0)
    parts = {
        "sampling": lambda: cs.sample_sequences(mu, cfg, gen),
        f"tracking ({len(boxes)} boxes, {s.tracker}, stride {s.tracker_stride})": lambda: (
            track_boxes(ot, frames, boxes, colours, tcfg)
        ),
        "tracking (colour, stride 1)": lambda: track_boxes(
            ot, frames, boxes, colours, TrackerConfig(stride=1)
        ),
        "tracking (ncc)": lambda: track_boxes(
            ot, frames, boxes, colours, TrackerConfig(method="ncc")
        ),
        "pixel cost": lambda: pixel_cost(frames, goal),
        "vlm cost": lambda: vlm_cost(c[0], c[1], c[2:].permute(1, 2, 0, 3), 1.0, 12.0),
        "switch + argmin + mu_sub": lambda: cs.mu_sub_from_best(
            seq[int(torch.argmin(switch_costs(c_pix, c_vlm, 0.5)[0]))]
        ),
        "resize O_t and G": lambda: (resize_rgb(rgb, 64), resize_rgb(rgb, 64)),
    }
    print(f"compute mode: N={n} T={t}, {s.image_size}² frames, torch threads "
          f"{torch.get_num_threads()}, median of {repeat}")  # fmt: skip
    total = 0.0
    for name, fn in parts.items():
        ms = _median_ms(fn, repeat)
        if not name.startswith("tracking (") or name.startswith(f"tracking ({len(boxes)}"):
            total += ms
        print(f"  {name:<44} {ms:8.2f} ms")
    print(f"  {'planner-side overhead (default tracker)':<44} {total:8.2f} ms  (target <= 50 ms)")
    print(f"  {'oracle rollout in-process (for reference)':<44} {rollout_ms:8.1f} ms")
    env.close()


def _boxes(gt: dict[str, Any], scale: float) -> torch.Tensor:
    out = []
    for key in ["gripper", *sorted(k for k in gt if k != "gripper")]:
        b = gt.get(key)
        if b is not None:
            out.append([(v + 0.5) * scale - 0.5 for v in b.as_xyxy()])
    return torch.tensor(out[:4])


def _step_row(r: Any) -> dict[str, float]:
    p = r.timings.planner
    return {
        "gateway": p.get("gateway_ms", 0.0),
        "predictor": p.get("predictor_ms", 0.0),
        "oracle rollout (sim)": p.get("sim_ms", 0.0),
        "tracking": p.get("tracking_ms", 0.0),
        "costs": p.get("pixel_cost_ms", 0.0) + p.get("vlm_cost_ms", 0.0),
        "sim (observe + act)": r.timings.observe_ms + r.timings.act_ms,
        "planner overhead": p["total_ms"] - p.get("gateway_ms", 0.0)
        - p.get("predictor_ms", 0.0) - p.get("sim_ms", 0.0),
        "step total": r.timings.total_ms,
    }  # fmt: skip


def _tree(pid: int) -> list[int]:
    """``pid`` and its live descendants (the predictor's shard workers)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        for task in Path(f"/proc/{p}/task").glob("*"):  # a child belongs to the thread forking it
            with contextlib.suppress(OSError):
                todo += [int(c) for c in (task / "children").read_text().split()]
    return out


def _stack_cpu_s(pids: dict[str, int]) -> dict[str, float]:
    """CPU seconds (user + system) each service, its worker processes included, has used so
    far (Linux /proc)."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for name, pid in pids.items():
        total = 0
        for p in _tree(pid):
            with contextlib.suppress(OSError):
                fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
                total += int(fields[11]) + int(fields[12])  # utime, stime
        out[name] = total / tick
    return out


def predictor_env(spec: str) -> dict[str, str]:
    """A ``--rollouts`` entry, ``ROLLOUT[@SHARDS][+KEY=VALUE...]``, as the predictor's env."""
    rollout, _, shards = spec.split("+")[0].partition("@")
    return {"PREDICTOR_ROLLOUT": rollout, "PREDICTOR_SHARDS": shards or "1"}


def episode_params(spec: str) -> dict[str, str]:
    """The planner settings a ``--rollouts`` entry overrides for its episode, after ``+``
    (e.g. ``fast+vlm_cost_space=image``): two forms of one step compared under one load."""
    pairs = [p.partition("=") for p in spec.split("+")[1:]]
    bad = [k for k, sep, _ in pairs if not sep]
    if bad:
        raise SystemExit(f"--rollouts: {bad[0]!r} is not KEY=VALUE")
    return {k: v for k, _, v in pairs}


async def stack_mode(
    steps: int, task: str, n: int, t: int, method: str, rollouts: list[str], base_port: int
) -> None:
    """One stack per predictor rollout (``PREDICTOR_ROLLOUT``), stepped in turn.

    The CPU is shared and its load drifts, so the stacks' episodes advance one step each in
    round-robin (never concurrently): every rollout sees the same load, and the ratio between
    them is the figure to trust.
    """
    from services.common.planner_api import EpisodeCreate, PlannerClient
    from services.launcher import Stack

    load0 = os.getloadavg()[0]
    rows: dict[str, list[dict[str, float]]] = {r: [] for r in rollouts}
    with contextlib.ExitStack() as stacks:
        async with contextlib.AsyncExitStack() as conns:
            episodes: dict[str, tuple[PlannerClient, str]] = {}
            procs: dict[str, dict[str, int]] = {}
            for i, rollout in enumerate(rollouts):
                base = base_port + 4 * i
                ports = {"planner": base, "vlm_gateway": base + 1, "predictor": base + 2,
                         "sim": base + 3}  # fmt: skip
                env = {"PLANNER_RUNS_DIR": "runs/bench", **predictor_env(rollout)}
                log_dir = Path(f"runs/bench/logs_{i}_{rollout.split('+')[0].replace('@', '_')}")
                stack = stacks.enter_context(Stack(ports=ports, env=env, log_dir=log_dir))
                procs[rollout] = {name: p.pid for name, p in stack.procs.items()}
                pc = await conns.enter_async_context(PlannerClient(stack.urls()["planner"]))
                ep = await pc.create_episode(
                    EpisodeCreate(task=task, method=method, seed=0, max_steps=steps,
                                  params={"num_samples": n, "horizon": t,
                                          **episode_params(rollout)})
                )  # fmt: skip
                episodes[rollout] = (pc, ep.id)
            cpu0 = {r: _stack_cpu_s(procs[r]) for r in rollouts}
            live = list(rollouts)
            for _ in range(steps):
                for rollout in list(live):
                    pc, ep_id = episodes[rollout]
                    r = await pc.step(ep_id)
                    rows[rollout].append(_step_row(r))
                    if r.done:
                        live.remove(rollout)
            cpu = {
                r: {k: v - cpu0[r][k] for k, v in _stack_cpu_s(procs[r]).items()} for r in rollouts
            }
    load1 = os.getloadavg()[0]
    print(f"stack mode: {method} on {task}, N={n} T={t}, load average {load0:.1f} -> {load1:.1f}"
          f" (1 min), median ms per step (min, max)")  # fmt: skip
    for rollout in rollouts:
        print(f"  stack {rollout} ({len(rows[rollout])} steps)")
        for key in rows[rollout][0]:
            vals = [row[key] for row in rows[rollout]]
            print(
                f"    {key:<24} {statistics.median(vals):9.1f}   ({min(vals):.1f}, {max(vals):.1f})"
            )
        step = statistics.median(row["step total"] for row in rows[rollout])
        pred = statistics.median(row["predictor"] for row in rows[rollout])
        print(f"    => VLMPC step {step:.0f} ms, predictor {pred:.0f} ms ({pred / step:.0%})"
              f"  (target: step <= 600 ms)")  # fmt: skip
        steps_done = len(rows[rollout])
        per_step = {k: v / steps_done * 1000 for k, v in cpu[rollout].items()}
        total = sum(per_step.values())
        print(f"    CPU time per step (less distorted by the load): predictor "
              f"{per_step['predictor']:.0f} ms, all four services {total:.0f} ms")  # fmt: skip
    if len(rollouts) > 1:
        ref = statistics.median(row["step total"] for row in rows[rollouts[0]])
        for rollout in rollouts[1:]:
            step = statistics.median(row["step total"] for row in rows[rollout])
            print(f"  step {rollout} / {rollouts[0]}: {step / ref:.2f}")


async def success_mode(
    methods: list[str],
    tasks: list[str],
    seeds: int,
    n: int,
    t: int,
    max_steps: int | None,
    base_port: int,
) -> None:
    import json

    from services.common.planner_api import EpisodeCreate, PlannerClient
    from services.launcher import Stack

    ports = {"planner": base_port, "vlm_gateway": base_port + 1, "predictor": base_port + 2,
             "sim": base_port + 3}  # fmt: skip
    out = Path("runs/bench")
    out.mkdir(parents=True, exist_ok=True)
    results: list[dict[str, Any]] = []
    env = {"PLANNER_RUNS_DIR": str(out / "success_runs")}
    log_dir = out / f"logs_{base_port}"
    with Stack(ports=ports, env=env, log_dir=log_dir) as stack:
        async with PlannerClient(stack.urls()["planner"]) as pc:
            # seed-major, so a run cut short still covers every method and task evenly
            for seed in range(seeds):
                for task, method in itertools.product(tasks, methods):
                    t0 = time.perf_counter()
                    ep = await pc.create_episode(
                        EpisodeCreate(
                            task=task,
                            method=method,
                            seed=seed,
                            max_steps=max_steps,
                            params={"num_samples": n, "horizon": t},
                        )
                    )
                    while not (r := await pc.step(ep.id)).done:
                        pass
                    st = await pc.status(ep.id)
                    await pc.delete(ep.id)
                    row = {"task": task, "method": method, "seed": seed,
                           "success": st.success, "steps": st.steps,
                           "interference_moved": st.interference_moved,
                           "episode_s": round(time.perf_counter() - t0, 1),
                           "last_step_ms": round(r.timings.total_ms, 1)}  # fmt: skip
                    results.append(row)
                    with (out / "success.jsonl").open("a") as f:
                        f.write(json.dumps({**row, "N": n, "T": t}) + "\n")
                    print(json.dumps(row), flush=True)
    print(f"\nsuccess rates (N={n}, T={t}; episodes up to each task's step limit or {max_steps})")
    print(f"{'task':<14} {'method':<14} {'seeds':>5} {'success':>8} {'steps':>6} {'s/ep':>6}")
    for task in tasks:
        for method in methods:
            rows = [r for r in results if r["task"] == task and r["method"] == method]
            if rows:
                rate = sum(r["success"] for r in rows) / len(rows)
                steps = statistics.mean(r["steps"] for r in rows)
                secs = statistics.mean(r["episode_s"] for r in rows)
                print(
                    f"{task:<14} {method:<14} {len(rows):>5} {rate:>8.0%}"
                    f" {steps:>6.1f} {secs:>6.0f}"
                )


def _terminate(*_: object) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second TERM must not cut the clean-up short
    sys.exit(143)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--mode", choices=["compute", "stack", "success"], default="compute")
    ap.add_argument("--methods", default="vlmpc,vlmpc-rs,vlmpc-pd,vlmpc-vs,vlmpc-oracle")
    ap.add_argument("--tasks", default="push_button,put_in_bowl")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--max-steps", type=int, default=None, help="default: the planner's")
    ap.add_argument("--base-port", type=int, default=18050, help="success mode: first of 4 ports")
    ap.add_argument("-n", type=int, default=64, help="N candidate sequences")
    ap.add_argument("-t", type=int, default=5, help="T horizon")
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--task", default="push_button")
    ap.add_argument("--method", default="vlmpc", help="stack mode's planner")
    ap.add_argument(
        "--rollouts",
        default="fast,fast@2",
        help="stack mode: each stack's predictor, PREDICTOR_ROLLOUT[@PREDICTOR_SHARDS] "
        "(no @: in-process), then +KEY=VALUE planner settings for its episode "
        "(fast+vlm_cost_space=image); 4 ports each from --stack-port",
    )
    ap.add_argument("--stack-port", type=int, default=18040, help="stack mode: first port")
    args = ap.parse_args()
    # a terminated run still stops the services it started (Stack's __exit__ runs)
    signal.signal(signal.SIGTERM, _terminate)
    if args.mode == "compute":
        compute_mode(args.n, args.t, args.repeat, args.task)
    elif args.mode == "stack":
        asyncio.run(stack_mode(args.steps, args.task, args.n, args.t, args.method,
                               args.rollouts.split(","), args.stack_port))  # fmt: skip
    else:
        asyncio.run(success_mode(args.methods.split(","), args.tasks.split(","), args.seeds,
                                 args.n, args.t, args.max_steps, args.base_port))  # fmt: skip


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
