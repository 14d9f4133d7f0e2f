"""The per-episode step lock: a lease in the state store, renewed while the step runs."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from services.planner.state_store import EpisodeStateStore


class EpisodeConflict(Exception):
    """The episode cannot take this step now (finished, or another step is running: ``busy``)."""

    def __init__(self, detail: str, busy: bool = False) -> None:
        super().__init__(detail)
        self.busy = busy


@contextlib.asynccontextmanager
async def step_lease(states: EpisodeStateStore, eid: str, ttl_s: float) -> AsyncIterator[str]:
    """The episode's lock for one step (409, busy, when another replica holds it); its token."""
    token = await states.acquire(eid)
    if token is None:
        raise EpisodeConflict(f"episode {eid} is already taking a step", busy=True)

    stop = asyncio.Event()

    async def keep() -> None:  # renew the lease while the step runs
        while True:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), ttl_s / 3)
            if stop.is_set() or not await states.renew(eid, token):
                return

    # stopped by the event, not cancelled: a cancel landing inside a Redis call can be
    # swallowed by the client, and the loop would then renew the lease for ever
    renewing = asyncio.create_task(keep())
    try:
        yield token
    finally:
        stop.set()
        await renewing
        await states.release(eid, token)
