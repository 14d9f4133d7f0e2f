"""Several planner replicas behind the calls the evaluation makes: round-robin, with failover.

Every request goes to the next replica in turn, so the episodes in flight keep all of them busy
and one episode's steps alternate between them (any replica can step any episode when the
planners share a Redis state store). A request that finds its replica gone (connection refused
or dropped), busy (409 with ``busy``: the episode's lock is still held by a replica that died
mid-step) or a dependency down (503/504) is sent again — to the next replica — for up to
``retry_s``. A step is sent with ``expect`` (the steps seen), so a retry of a step that was
committed but whose answer was lost returns that step instead of taking another; a create is
sent with an ``Idempotency-Key``, so a retried create returns the episode the first one made.
"""

from __future__ import annotations

import asyncio
import collections
import itertools
import time
import uuid
from collections.abc import Awaitable, Callable, Mapping, Sequence
from typing import Any, Self, TypeVar

import httpx

from services.common.planner_api import (
    EpisodeCreate,
    EpisodeStatus,
    PlannerClient,
    PlannerError,
    StepResult,
)

T = TypeVar("T")
RETRIED_STATUSES = (503, 504)


def parse_urls(values: Sequence[str] | str | None) -> list[str]:
    """``["a,b", "c"]`` or ``"a,b"`` → ``["a", "b", "c"]``."""
    items = [values] if isinstance(values, str) else list(values or [])
    return [u.strip() for v in items for u in v.split(",") if u.strip()]


def _retryable(e: Exception) -> str | None:
    """Why ``e`` is worth another try on another replica, or None."""
    if isinstance(e, httpx.TransportError):
        return "unreachable"
    if isinstance(e, PlannerError):
        if e.status == 409 and e.body.get("busy"):
            return "busy"
        if e.status in RETRIED_STATUSES:
            return str(e.status)
    return None


class PlannerPool:
    """The :class:`PlannerClient` calls of the runner, spread over ``urls``."""

    def __init__(
        self, urls: Sequence[str], timeout_s: float = 600.0, retry_s: float = 60.0,
        backoff_s: float = 0.5, transports: Mapping[str, httpx.AsyncBaseTransport] | None = None,
    ) -> None:  # fmt: skip
        if not urls:
            raise ValueError("a planner pool needs at least one URL")
        self.urls = list(urls)
        self.clients = {
            u: PlannerClient(u, timeout_s=timeout_s, transport=(transports or {}).get(u))
            for u in self.urls
        }
        self.retry_s, self.backoff_s = retry_s, backoff_s
        self._turn = itertools.cycle(self.urls)
        self.served: collections.Counter[str] = collections.Counter()  # answers per replica
        self.retries: collections.Counter[str] = collections.Counter()  # by reason

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        for c in self.clients.values():
            await c.aclose()

    async def _call(self, fn: Callable[[PlannerClient], Awaitable[T]]) -> T:
        deadline = time.monotonic() + self.retry_s
        while True:
            url = next(self._turn)
            try:
                out = await fn(self.clients[url])
            except (httpx.TransportError, PlannerError) as e:
                why = _retryable(e)
                if why is None or time.monotonic() > deadline:
                    raise
                self.retries[why] += 1
                await asyncio.sleep(self.backoff_s)
                continue
            self.served[url] += 1
            return out

    async def create_episode(self, req: EpisodeCreate) -> EpisodeStatus:
        key = uuid.uuid4().hex  # one per episode, kept over the retries: one episode is made
        return await self._call(lambda c: c.create_episode(req, idempotency_key=key))

    async def step(self, episode_id: str, expect: int | None = None) -> StepResult:
        return await self._call(lambda c: c.step(episode_id, expect=expect))

    async def status(self, episode_id: str) -> EpisodeStatus:
        return await self._call(lambda c: c.status(episode_id))

    async def trace(self, episode_id: str) -> Any:
        return await self._call(lambda c: c.trace(episode_id))

    async def video(self, episode_id: str) -> bytes:
        return await self._call(lambda c: c.video(episode_id))

    async def delete(self, episode_id: str) -> None:
        try:
            await self._call(lambda c: c.delete(episode_id))
        except PlannerError as e:
            if e.status != 404:  # a retried delete may find it gone: what it wanted
                raise
