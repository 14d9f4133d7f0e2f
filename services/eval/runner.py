"""Run the evaluation matrix against the planner service: parallel, resumable, with progress."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import defaultdict
from collections.abc import Iterator, Sequence
from typing import Any

import httpx
import orjson
from tqdm import tqdm

from services.common.planner_api import EpisodeCreate, PlannerError
from services.eval.matrix import EpisodeKey, RunDir
from services.eval.pool import PlannerPool, parse_urls


def _gateway_meta(node: Any) -> Iterator[dict[str, Any]]:
    """Every gateway answer recorded in a step trace (dicts carrying ``backend`` and ``cache``)."""
    if isinstance(node, dict):
        if "backend" in node and "cache" in node:
            yield node
        for v in node.values():
            yield from _gateway_meta(v)
    elif isinstance(node, list):
        for v in node:
            yield from _gateway_meta(v)


def summarise_steps(steps: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """VLM calls, cache hits, the prompt versions answering (``local-rules.v7``: which rules
    an episode ran under) and the mean latency per component over an episode's steps."""
    calls = hits = 0
    prompts: set[str] = set()
    lat: dict[str, float] = defaultdict(float)
    for s in steps:
        for meta in _gateway_meta(s.get("trace", s)):
            calls += 1
            hits += meta.get("cache") == "hit"
            if "prompt_id" in meta:
                prompts.add(f"{meta['prompt_id']}.v{meta.get('prompt_version')}")
        timings = s.get("timings") or {}
        for k in ("observe_ms", "act_ms"):
            lat[k.removesuffix("_ms")] += float(timings.get(k, 0.0))
        for k, v in (timings.get("planner") or {}).items():
            lat[k.removesuffix("_ms")] += float(v)
    n = max(1, len(steps))
    return {
        "vlm_calls": calls,
        "cache_hits": hits,
        "prompts": sorted(prompts),
        "latency_ms": {k: round(v / n, 2) for k, v in lat.items()},
    }


def decision_columns(steps: Sequence[dict[str, Any]]) -> dict[str, list[Any]]:
    """Each step's decision record (``trace["decision"]``) and timings, as columns: the compact
    audit trail of an episode (which candidate, the baseline or not, cost spreads, timings)."""
    cols: dict[str, list[Any]] = defaultdict(list)
    records = [(s.get("trace") or {}).get("decision") or {} for s in steps]
    terms = sorted({t for d in records for t in d.get("costs") or {}})
    timing_keys = sorted({k for s in steps for k in (s.get("timings") or {}).get("planner") or {}})
    for s, d in zip(steps, records, strict=True):
        cols["chosen"].append(d.get("chosen"))
        cols["baseline_chosen"].append(d.get("baseline_chosen"))
        cols["candidates"].append(d.get("candidates"))
        cols["subtask"].append(d.get("subtask"))
        for t in terms:
            cols[f"cost_{t}"].append((d.get("costs") or {}).get(t))
        timings = s.get("timings") or {}
        cols["step_ms"].append(round(float(timings.get("total_ms", 0.0)), 1))
        for k in timing_keys:
            v = (timings.get("planner") or {}).get(k)
            cols[f"planner_{k}"].append(None if v is None else round(float(v), 1))
    return dict(cols)


def baseline_share(decisions: dict[str, list[Any]]) -> float | None:
    """Fraction of the steps with a choice where the baseline candidate was the one chosen."""
    flags = [b for b in decisions.get("baseline_chosen", []) if b is not None]
    return round(sum(flags) / len(flags), 4) if flags else None


PIPELINE_FAULTS = (409, 422, 502)
"""A step answered with one of these failed for good (a component of the pipeline refused what
it was given, deterministically): the episode is saved as failed with the error. 503 / 504 and
connection errors are outages: the episode is not saved and runs again next time."""


async def run_episode(
    planner: PlannerPool, key: EpisodeKey, max_steps: int | None, keep_gif: bool, run: RunDir
) -> dict[str, Any]:
    t0 = time.perf_counter()
    ep = await planner.create_episode(
        EpisodeCreate(
            task=key.task,
            method=key.method,
            seed=key.seed,
            max_steps=max_steps,
            task_input=key.task_input,
        )
    )
    steps: list[dict[str, Any]] = []
    error = None
    try:
        done = ep.done
        while not done:
            try:
                res = await planner.step(ep.id, expect=len(steps))
            except PlannerError as e:
                if e.status not in PIPELINE_FAULTS:
                    raise  # a dependency down or slow: not saved, rerun by the next run
                error = f"step {len(steps)}: {e}"  # the pipeline refused: the episode failed
                break
            steps.append(res.model_dump(mode="json"))
            done = res.done
        status = await planner.status(ep.id)
        if keep_gif:
            (run.gifs / f"{key.slug}.gif").write_bytes(await planner.video(ep.id))
    finally:
        await planner.delete(ep.id)
    decisions = decision_columns(steps)
    return {
        "task": key.task,
        "method": key.method,
        "task_input": key.task_input,
        "seed": key.seed,
        "success": status.success and error is None,
        "task_success": status.task_success and error is None,
        "error": error,
        "interference_moved": status.interference_moved,
        **({"metrics": status.metrics} if status.metrics else {}),
        "steps": status.steps,
        "max_steps": status.max_steps,
        "wall_time_s": round(time.perf_counter() - t0, 3),
        "instruction": status.instruction,
        "settings": status.settings,
        "baseline_chosen_share": baseline_share(decisions),
        **summarise_steps(steps),
        "decisions": decisions,
    }


async def run_matrix(
    keys: Sequence[EpisodeKey],
    run: RunDir,
    planner_url: str | Sequence[str] | PlannerPool,
    parallel: int | None = None,
    max_steps: int | None = None,
    gifs_per_cell: int = 1,
) -> dict[str, int]:
    """Run every key not finished yet; returns counts of done / skipped / failed episodes.

    ``planner_url``: one URL, several (a list or ``"a,b"``) or a pool: every request goes to the
    next replica (services.eval.pool). ``parallel``: episodes in flight, 2 per replica by default.
    """
    given = planner_url if isinstance(planner_url, PlannerPool) else None
    urls = given.urls if given else parse_urls(planner_url)  # type: ignore[arg-type]
    parallel = parallel or 2 * len(urls)
    # seed-major: a run cut short still has every task × method at the seeds it reached
    pending = sorted((k for k in keys if not run.done(k)), key=lambda k: (k.seed, k.task, k.method))
    skipped = len(keys) - len(pending)
    seeds_by_cell: dict[tuple[str, str, str], list[int]] = defaultdict(list)
    for k in sorted(keys):
        seeds_by_cell[(k.task, k.method, k.task_input)].append(k.seed)
    sem = asyncio.Semaphore(max(1, parallel))
    counts = {"done": 0, "skipped": skipped, "failed": 0}
    errors = run.path / "errors.jsonl"
    bar = tqdm(total=len(pending), desc=f"eval {run.path.name}", unit="ep", dynamic_ncols=True)
    if skipped:
        tqdm.write(f"resuming: {skipped} finished episodes kept, {len(pending)} to run")

    async with contextlib.AsyncExitStack() as stack:
        planner = given
        if planner is None:
            planner = await stack.enter_async_context(PlannerPool(urls, timeout_s=600.0))

        async def one(key: EpisodeKey) -> None:
            async with sem:
                keep = (
                    key.seed
                    in seeds_by_cell[(key.task, key.method, key.task_input)][:gifs_per_cell]
                )
                try:
                    result = await run_episode(planner, key, max_steps, keep, run)
                except (PlannerError, httpx.HTTPError) as e:
                    # not saved: a failed episode is rerun by the next (resumed) run
                    counts["failed"] += 1
                    with errors.open("ab") as f:
                        f.write(orjson.dumps({"episode": key.slug, "error": repr(e)}) + b"\n")
                    tqdm.write(f"{key.slug}: {e!r}")
                else:
                    run.save(key, result)
                    counts["done"] += 1
                    bar.set_postfix_str(f"{key.slug} {'ok' if result['success'] else 'fail'}")
                bar.update(1)

        # a task group: on Ctrl-C / SIGTERM every episode in flight is cancelled and awaited
        # before the client closes (gather left them to fail on a closed client)
        async with asyncio.TaskGroup() as tg:
            for k in pending:
                tg.create_task(one(k))
    bar.close()
    print(f"finished: {counts['done']} run, {counts['skipped']} kept, {counts['failed']} failed")
    return counts
