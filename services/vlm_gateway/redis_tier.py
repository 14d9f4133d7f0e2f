"""The Redis cache tier: short socket timeouts, a breaker for a stalled Redis, an in-process L1.

A dead Redis refuses connections in microseconds; a hung one (paused, swapping, a network
black hole) costs a full socket timeout per operation, and a miss takes three (get, lock, set).
So after any Redis failure :class:`RedisStore` bypasses Redis for ``cooldown_s`` — every
operation answers "nothing here" at once and the in-process tier serves — then lets exactly one
operation try Redis again. A hung Redis costs at most one timeout per cool-down.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Awaitable, Callable
from typing import TypeVar

import redis.asyncio as aioredis
from redis.exceptions import RedisError

from services.vlm_gateway.cache import LRUStore

log = logging.getLogger(__name__)
T = TypeVar("T")


class CacheBreaker:
    """Closed → open for ``cooldown_s`` after a failure → one trial operation → closed/open."""

    def __init__(self, cooldown_s: float) -> None:
        self.cooldown_s = cooldown_s
        self.opened_at: float | None = None
        self.trial = False

    def admit(self) -> bool:
        if self.opened_at is None:
            return True
        if self.trial or time.monotonic() - self.opened_at < self.cooldown_s:
            return False
        self.trial = True
        return True

    def succeeded(self) -> None:
        self.opened_at, self.trial = None, False

    def failed(self) -> None:
        self.opened_at, self.trial = time.monotonic(), False

    def bypass_left_s(self) -> float:
        """Seconds until the next trial (0: closed or due)."""
        if self.opened_at is None:
            return 0.0
        return max(0.0, self.cooldown_s - (time.monotonic() - self.opened_at))


class RedisStore:
    """Redis with short socket timeouts and a cool-down breaker: a sick Redis costs one timeout
    per cool-down, not one per request."""

    kind = "redis"

    def __init__(
        self,
        url: str,
        timeout_s: float = 0.25,
        on_error: Callable[[str], None] | None = None,
        cooldown_s: float = 5.0,
        on_bypass: Callable[[str], None] | None = None,
    ) -> None:
        self._redis = aioredis.Redis.from_url(
            url,
            socket_timeout=timeout_s,
            socket_connect_timeout=timeout_s,
            retry_on_timeout=False,
        )
        self.breaker = CacheBreaker(cooldown_s)
        self._on_error = on_error or (lambda op: None)
        self._on_bypass = on_bypass or (lambda op: None)

    async def _run(self, op: str, call: Callable[[], Awaitable[T]], default: T) -> T:
        if not self.breaker.admit():
            self._on_bypass(op)
            return default
        try:
            result = await call()
        except (RedisError, OSError) as e:
            self.breaker.failed()
            log.warning(
                "redis %s failed; bypassing it for %.1f s", op, self.breaker.cooldown_s,
                extra={"why": type(e).__name__},
            )  # fmt: skip
            self._on_error(op)
            return default
        self.breaker.succeeded()
        return result

    async def get(self, key: str) -> bytes | None:
        return (await self.get_with_ttl(key))[0]

    async def get_with_ttl(self, key: str) -> tuple[bytes | None, float]:
        """(value, seconds it has left), in one round trip."""

        async def call() -> tuple[bytes | None, float]:
            async with self._redis.pipeline(transaction=False) as pipe:
                pipe.get(key)
                pipe.pttl(key)
                value, ttl_ms = await pipe.execute()
            if not isinstance(value, bytes):
                return None, 0.0
            return value, max(0.0, float(ttl_ms) / 1000.0)

        return await self._run("get", call, (None, 0.0))

    async def set(self, key: str, value: bytes, ttl_s: float) -> None:
        async def call() -> None:
            await self._redis.set(key, value, px=max(1, int(ttl_s * 1000)))

        await self._run("set", call, None)

    async def ping(self) -> str | None:
        """None when Redis answers; otherwise why not (a bypassed Redis is not pinged)."""
        left = self.breaker.bypass_left_s()
        if left > 0 or self.breaker.trial:
            return f"bypassed: redis failed; next try in {left:.1f} s (serving in-process)"
        failed = object()

        async def call() -> object:
            return await self._redis.ping()

        if await self._run("ping", call, failed) is failed:
            return "unreachable: serving in-process"
        return None

    async def try_lock(self, key: str, lease_s: float) -> bool | None:
        async def call() -> bool | None:
            return bool(
                await self._redis.set(f"{key}:lock", b"1", nx=True, px=max(1, int(lease_s * 1000)))
            )

        return await self._run("lock", call, None)

    async def unlock(self, key: str) -> None:
        async def call() -> None:
            await self._redis.delete(f"{key}:lock")

        await self._run("unlock", call, None)

    async def has_lock(self, key: str) -> bool:
        async def call() -> bool:
            return bool(await self._redis.exists(f"{key}:lock"))

        return await self._run("lock", call, False)

    async def aclose(self) -> None:
        await self._redis.aclose()


class TieredStore:
    """Redis behind a small in-process LRU: a replica's repeated hits skip the round trip.

    Entries copied from Redis keep the expiry Redis gives them, so TTLs hold; locks, pings and
    writes go to Redis (writes to both)."""

    kind = "redis"

    def __init__(self, redis_store: RedisStore, l1_entries: int = 1024) -> None:
        self.l1 = LRUStore(l1_entries)
        self.l2 = redis_store

    async def get(self, key: str) -> bytes | None:
        value = await self.l1.get(key)
        if value is not None:
            return value
        value, ttl_s = await self.l2.get_with_ttl(key)
        if value is not None and ttl_s > 0:
            await self.l1.set(key, value, ttl_s)
        return value

    async def set(self, key: str, value: bytes, ttl_s: float) -> None:
        await self.l1.set(key, value, ttl_s)
        await self.l2.set(key, value, ttl_s)

    async def ping(self) -> str | None:
        return await self.l2.ping()

    async def try_lock(self, key: str, lease_s: float) -> bool | None:
        return await self.l2.try_lock(key, lease_s)

    async def unlock(self, key: str) -> None:
        await self.l2.unlock(key)

    async def has_lock(self, key: str) -> bool:
        return await self.l2.has_lock(key)

    async def aclose(self) -> None:
        await self.l1.aclose()
        await self.l2.aclose()
