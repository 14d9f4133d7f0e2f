"""The evaluation over several planner replicas: round-robin, failover, steps taken once.

Two planner apps in process share one episode store (as replicas share Redis); the pool's
requests alternate between them. A replica that refuses connections, or drops the answer to a
step it committed, costs nothing but a retry on the other one.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import AsyncExitStack
from pathlib import Path

import httpx
import orjson
import pytest

from services.eval.matrix import EpisodeKey, RunDir, build_matrix
from services.eval.pool import PlannerPool, parse_urls
from services.eval.runner import run_matrix
from services.planner.app import create_app
from services.planner.settings import PlannerSettings
from tests.planner.conftest import LocalStack

A, B = "http://planner-a", "http://planner-b"
PROTOCOL = Path(__file__).resolve().parents[2] / "results" / "protocol-v2" / "episodes"
FIELDS = {
    "task", "method", "task_input", "seed", "success", "task_success", "error",
    "interference_moved", "steps", "max_steps", "wall_time_s", "instruction",
    "baseline_chosen_share", "vlm_calls", "cache_hits", "prompts", "latency_ms", "decisions",
    "metrics", "settings",
}  # fmt: skip
OPTIONAL = {"metrics"}  # only tasks with figures of their own (move_blocks_to_areas) have them
KEYS = build_matrix(["push_button"], ["traj-straight", "vlmpc-prior"], ["language"], [1, 2])


class Down(httpx.AsyncBaseTransport):
    """A replica that is not there."""

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("connection refused", request=request)


class DropsFirstStepAnswer(httpx.AsyncBaseTransport):
    """Passes requests on, but loses the answer to the first step after the replica took it."""

    def __init__(self, inner: httpx.AsyncBaseTransport) -> None:
        self.inner, self.dropped = inner, 0

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        response = await self.inner.handle_async_request(request)
        if request.url.path.endswith("/step") and not self.dropped:
            self.dropped += 1
            await response.aread()
            raise httpx.RemoteProtocolError("server disconnected", request=request)
        return response


@pytest.fixture
async def replicas(local_stack: LocalStack, tmp_path: Path) -> AsyncIterator[dict[str, object]]:
    """Transports of two planner apps sharing ``local_stack``'s episode store."""
    other = create_app(PlannerSettings(runs_dir=tmp_path / "runs-b"), local_stack.clients)
    async with AsyncExitStack() as stack:
        await stack.enter_async_context(other.router.lifespan_context(other))
        other.state.store.states = local_stack.app.state.store.states  # one store: shared
        yield {A: httpx.ASGITransport(local_stack.app), B: httpx.ASGITransport(other)}


def _saved(run: RunDir) -> dict[str, dict[str, object]]:
    return {f"{e['method']}/{e['seed']}": e for e in run.results()}


async def test_urls_parse_from_commas_and_repeats() -> None:
    assert parse_urls(["a,b", " c "]) == ["a", "b", "c"] and parse_urls("a") == ["a"]
    with pytest.raises(ValueError):
        PlannerPool([])


async def test_the_matrix_runs_over_both_replicas_in_the_saved_format(
    replicas: dict[str, httpx.AsyncBaseTransport], tmp_path: Path
) -> None:
    run = RunDir(tmp_path, "pool")
    async with PlannerPool([A, B], transports=replicas) as pool:
        counts = await run_matrix(KEYS, run, pool, max_steps=4, gifs_per_cell=0)
    assert counts == {"done": 4, "skipped": 0, "failed": 0}
    assert pool.served[A] > 4 and pool.served[B] > 4 and not pool.retries
    saved = _saved(run)
    assert len(saved) == 4 and all(0 < e["steps"] <= 4 for e in saved.values())
    assert all(set(e) == FIELDS - OPTIONAL for e in saved.values())  # push_button: no figures
    assert all(e["settings"]["w_sub"] == PlannerSettings().w_sub for e in saved.values())
    if PROTOCOL.is_dir():  # what the report reads: the protocol's episodes have these fields
        for path in sorted(PROTOCOL.glob("*.json"))[:20]:
            assert set(orjson.loads(path.read_bytes())) <= FIELDS


async def test_a_replica_down_or_dropping_an_answer_changes_no_episode(
    replicas: dict[str, httpx.AsyncBaseTransport], tmp_path: Path
) -> None:
    clean = RunDir(tmp_path, "clean")
    async with PlannerPool([A, B], transports=replicas) as pool:
        await run_matrix(KEYS, clean, pool, max_steps=4, gifs_per_cell=0)
    lossy = DropsFirstStepAnswer(replicas[A])
    for name, transports in (("down", {A: Down(), B: replicas[B]}),
                             ("lossy", {A: lossy, B: replicas[B]})):  # fmt: skip
        run = RunDir(tmp_path, name)
        async with PlannerPool([A, B], transports=transports, backoff_s=0.01) as pool:
            counts = await run_matrix(KEYS, run, pool, max_steps=4, gifs_per_cell=0)
        assert counts["done"] == 4 and pool.retries["unreachable"] > 0
        for k, e in _saved(run).items():
            want = _saved(clean)[k]
            assert (e["steps"], e["success"], e["decisions"]["chosen"]) == (
                want["steps"], want["success"], want["decisions"]["chosen"]
            ), (name, k)  # fmt: skip
    assert lossy.dropped == 1


def test_keys_are_what_the_matrix_builds() -> None:
    assert all(isinstance(k, EpisodeKey) for k in KEYS) and len(KEYS) == 4
