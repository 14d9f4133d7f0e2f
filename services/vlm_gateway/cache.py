"""Response cache: Redis (shared by replicas) or an in-process LRU, with single-flight.

The key is a sha256 over everything that can change an answer (see :func:`cache_key`), so the
same frame with another instruction, prompt version or model never collides, and a base64 text
difference that decodes to the same pixels still hits. The Redis tier (with its own breaker
for a stalled Redis) lives in :mod:`redis_tier`.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import time
from collections import OrderedDict
from collections.abc import Awaitable, Callable, Iterable
from typing import Protocol

log = logging.getLogger(__name__)


def cache_key(namespace: str, parts: Iterable[bytes | str]) -> str:
    """``<namespace>:<sha256>``; each part is length-prefixed so boundaries cannot shift."""
    h = hashlib.sha256()
    for part in parts:
        b = part.encode() if isinstance(part, str) else part
        h.update(len(b).to_bytes(8, "big"))
        h.update(b)
    return f"{namespace}:{h.hexdigest()}"


class Store(Protocol):
    kind: str

    async def get(self, key: str) -> bytes | None: ...

    async def set(self, key: str, value: bytes, ttl_s: float) -> None: ...

    async def ping(self) -> str | None: ...

    async def try_lock(self, key: str, lease_s: float) -> bool | None:
        """Claim the computation of ``key`` across replicas: True (ours), False (another
        replica's), None (no shared lock here)."""
        ...

    async def unlock(self, key: str) -> None: ...

    async def has_lock(self, key: str) -> bool: ...

    async def aclose(self) -> None: ...


class LRUStore:
    """In-process LRU with per-entry expiry (used when no Redis is configured)."""

    kind = "in-process"

    def __init__(self, max_entries: int = 4096) -> None:
        self.max_entries = max_entries
        self._data: OrderedDict[str, tuple[float, bytes]] = OrderedDict()

    async def get(self, key: str) -> bytes | None:
        item = self._data.get(key)
        if item is None:
            return None
        expires, value = item
        if time.monotonic() >= expires:
            del self._data[key]
            return None
        self._data.move_to_end(key)
        return value

    async def set(self, key: str, value: bytes, ttl_s: float) -> None:
        self._data[key] = (time.monotonic() + ttl_s, value)
        self._data.move_to_end(key)
        while len(self._data) > self.max_entries:
            self._data.popitem(last=False)

    async def ping(self) -> str | None:
        return None

    async def try_lock(self, key: str, lease_s: float) -> bool | None:
        return None  # one process: the in-process single-flight is enough

    async def unlock(self, key: str) -> None:
        return None

    async def has_lock(self, key: str) -> bool:
        return False

    async def aclose(self) -> None:
        self._data.clear()


class SingleFlightCache:
    """Cache lookups plus single-flight: concurrent identical misses share one computation —
    in this process through a shared future, across replicas through a Redis lock."""

    def __init__(
        self, store: Store, ttl_s: float, lease_s: float = 120.0, poll_s: float = 0.02
    ) -> None:
        self.store = store
        self.ttl_s = ttl_s
        self.lease_s = lease_s
        self.poll_s = poll_s
        self._inflight: dict[str, asyncio.Future[bytes]] = {}

    async def get_or_compute(
        self,
        key: str,
        compute: Callable[[], Awaitable[tuple[bytes, bool]]],
        read: bool = True,
        write: bool = True,
    ) -> tuple[bytes, bool]:
        """(value, hit). ``compute`` gives (value, cacheable); ``read=False`` is ``no-cache``,
        ``write=False`` as well is ``no-store``."""
        if read:
            cached = await self.store.get(key)
            if cached is not None:
                return cached, True
            shared = self._inflight.get(key)
            if shared is not None:
                return await asyncio.shield(shared), True
        if not read:
            return await self._compute_and_store(key, compute, write, unlock=False), False
        future: asyncio.Future[bytes] = asyncio.get_running_loop().create_future()
        self._inflight[key] = future
        try:
            claim = await self.store.try_lock(key, self.lease_s) if write else None
            if claim is False:  # another replica is computing it: wait for its answer
                other = await self._wait_for_other_replica(key)
                if other is not None:
                    future.set_result(other)
                    return other, True
            value = await self._compute_and_store(key, compute, write, unlock=claim is True)
        except asyncio.CancelledError:
            future.cancel()
            raise
        except BaseException as e:
            future.set_exception(e)
            future.exception()  # followers re-raise it; mark it retrieved for the leader
            raise
        else:
            future.set_result(value)
            return value, False
        finally:
            self._inflight.pop(key, None)

    async def _wait_for_other_replica(self, key: str) -> bytes | None:
        """The answer another replica is computing (None: it failed, compute here)."""
        deadline = time.monotonic() + self.lease_s
        while time.monotonic() < deadline:
            await asyncio.sleep(self.poll_s)
            value = await self.store.get(key)
            if value is not None:
                return value
            if not await self.store.has_lock(key):  # it failed or did not store: our turn
                return await self.store.get(key)
        return None

    async def _compute_and_store(
        self,
        key: str,
        compute: Callable[[], Awaitable[tuple[bytes, bool]]],
        write: bool,
        unlock: bool,
    ) -> bytes:
        try:
            value, cacheable = await compute()
            if write and cacheable:
                await self.store.set(key, value, self.ttl_s)
        finally:
            if unlock:
                await self.store.unlock(key)
        return value
