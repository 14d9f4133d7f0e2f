"""Where episodes live between steps: one interface, in process memory or in Redis.

An episode is a few byte fields (``meta``: what never changes; ``live``: status, planner state,
history, the env's replica and id; ``prev_rgb``; ``env_state``: the sim env's portable state after
the last committed step), a trace list and a frame list. A step is committed with
:meth:`EpisodeStateStore.commit`: the fields, the new trace entry and frames in one atomic write,
accepted only at the version the step started from and only while the step holds the episode's
lock — so a step is committed once, whatever replica took it and whatever died on the way.

``memory`` (the default): one process, nothing to run — the laptop mode. ``redis``
(``PLANNER_STATE_STORE=redis`` with ``REDIS_URL``): every planner replica sees every episode, and
a restart loses nothing; the per-episode lock is a lease in Redis (``SET NX PX``), renewed while a
step runs, so a replica killed mid-step holds it only ``lock_ttl_s`` longer.
"""

from __future__ import annotations

import secrets
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

import redis.asyncio as aioredis
from redis.exceptions import RedisError

from services.planner.idempotency import CreateKeys, MemoryKeys, RedisKeys
from services.planner.settings import PlannerSettings

Fields = dict[str, bytes]


class EpisodeStateStore(Protocol):
    shared: bool
    """True where other processes see the same episodes (nothing to free on start or stop)."""
    create_keys: CreateKeys
    """The ``Idempotency-Key`` claims of creates, kept beside the episodes."""

    async def create(self, eid: str, fields: Fields) -> None: ...
    async def load(self, eid: str) -> tuple[int, Fields] | None: ...
    async def commit(
        self, eid: str, version: int, token: str, fields: Fields, trace: list[bytes],
        frames: list[bytes], done: bool,
    ) -> bool: ...  # fmt: skip
    async def trace(self, eid: str) -> list[bytes]: ...
    async def frames(self, eid: str) -> list[bytes]: ...
    async def delete(self, eid: str) -> bool: ...
    async def ids(self) -> list[str]: ...
    async def acquire(self, eid: str) -> str | None: ...
    async def renew(self, eid: str, token: str) -> bool: ...
    async def release(self, eid: str, token: str) -> None: ...
    async def evict(self, keep: int) -> None: ...
    async def problem(self) -> str | None: ...
    async def aclose(self) -> None: ...


@dataclass
class _Held:
    version: int
    fields: Fields
    done: bool = False
    trace: list[bytes] = field(default_factory=list)
    frames: list[bytes] = field(default_factory=list)


class MemoryStateStore:
    """Episodes in this process; the oldest finished ones go beyond ``max_episodes``."""

    shared = False

    def __init__(self, settings: PlannerSettings) -> None:
        self.held: OrderedDict[str, _Held] = OrderedDict()
        self.locks: dict[str, str] = {}
        self.create_keys: CreateKeys = MemoryKeys(settings.episode_ttl_s)

    async def create(self, eid: str, fields: Fields) -> None:
        self.held[eid] = _Held(0, dict(fields))

    async def load(self, eid: str) -> tuple[int, Fields] | None:
        h = self.held.get(eid)
        return None if h is None else (h.version, dict(h.fields))

    async def commit(
        self, eid: str, version: int, token: str, fields: Fields, trace: list[bytes],
        frames: list[bytes], done: bool,
    ) -> bool:  # fmt: skip
        h = self.held.get(eid)
        if h is None or h.version != version or self.locks.get(eid) != token:
            return False
        h.fields.update(fields)
        h.trace += trace
        h.frames += frames
        h.version, h.done = version + 1, done
        return True

    async def trace(self, eid: str) -> list[bytes]:
        h = self.held.get(eid)
        return [] if h is None else list(h.trace)

    async def frames(self, eid: str) -> list[bytes]:
        h = self.held.get(eid)
        return [] if h is None else list(h.frames)

    async def delete(self, eid: str) -> bool:
        self.locks.pop(eid, None)
        return self.held.pop(eid, None) is not None

    async def ids(self) -> list[str]:
        return list(self.held)

    async def acquire(self, eid: str) -> str | None:
        if eid in self.locks:
            return None
        self.locks[eid] = token = secrets.token_hex(8)
        return token

    async def renew(self, eid: str, token: str) -> bool:
        return self.locks.get(eid) == token

    async def release(self, eid: str, token: str) -> None:
        if self.locks.get(eid) == token:
            del self.locks[eid]

    async def evict(self, keep: int) -> None:
        while len(self.held) > keep:
            old = next((k for k, h in self.held.items() if h.done), None)
            if old is None:
                break
            await self.delete(old)

    async def problem(self) -> str | None:
        return None

    async def aclose(self) -> None:
        return None


# KEYS: hash, trace, frames, lock. ARGV: version, token, ttl_ms, done, n_fields, k1, v1, ...,
# n_trace, t1, ..., then the frames. Atomic: a step is committed whole, once, by the lock holder.
COMMIT = """
if redis.call('HGET', KEYS[1], 'version') ~= ARGV[1] then return 0 end
if redis.call('GET', KEYS[4]) ~= ARGV[2] then return -1 end
local i = 6
for _ = 1, tonumber(ARGV[5]) do
  redis.call('HSET', KEYS[1], ARGV[i], ARGV[i + 1])
  i = i + 2
end
local n_trace = tonumber(ARGV[i])
i = i + 1
for _ = 1, n_trace do
  redis.call('RPUSH', KEYS[2], ARGV[i])
  i = i + 1
end
while i <= #ARGV do
  redis.call('RPUSH', KEYS[3], ARGV[i])
  i = i + 1
end
redis.call('HSET', KEYS[1], 'version', tonumber(ARGV[1]) + 1, 'done', ARGV[4])
if tonumber(ARGV[3]) > 0 then
  for k = 1, 3 do redis.call('PEXPIRE', KEYS[k], ARGV[3]) end
end
return 1
"""
RELEASE = "if redis.call('GET', KEYS[1]) == ARGV[1] then return redis.call('DEL', KEYS[1]) end"
RENEW = (
    "if redis.call('GET', KEYS[1]) == ARGV[1] then "
    "return redis.call('PEXPIRE', KEYS[1], ARGV[2]) end return 0"
)


class RedisStateStore:
    """Episodes in Redis under ``redis_prefix``, shared by every planner replica."""

    shared = True

    def __init__(self, settings: PlannerSettings, url: str | None) -> None:
        if not url:
            raise ValueError("PLANNER_STATE_STORE=redis needs REDIS_URL")
        self.r = aioredis.Redis.from_url(url, socket_timeout=settings.redis_timeout_s)
        self.prefix = settings.redis_prefix
        self.ttl_ms = int(settings.episode_ttl_s * 1000)
        self.lock_ms = int(settings.lock_ttl_s * 1000)
        self._commit = self.r.register_script(COMMIT)
        self._release = self.r.register_script(RELEASE)
        self._renew = self.r.register_script(RENEW)
        self.create_keys: CreateKeys = RedisKeys(self.r, self.prefix, settings.episode_ttl_s)

    def _keys(self, eid: str) -> list[str]:
        base = f"{self.prefix}ep:{eid}"
        return [base, f"{base}:trace", f"{base}:frames", f"{base}:lock"]

    @property
    def _index(self) -> str:
        return f"{self.prefix}episodes"

    async def create(self, eid: str, fields: Fields) -> None:
        h = self._keys(eid)[0]
        async with self.r.pipeline(transaction=True) as p:
            mapping: dict[str, bytes] = {**fields, "version": b"0", "done": b"0"}
            p.hset(h, mapping=mapping)  # type: ignore[arg-type]
            if self.ttl_ms:  # 0: kept until deleted or evicted as finished (max_episodes)
                p.pexpire(h, self.ttl_ms)
            p.zadd(self._index, {eid: time.time()})
            await p.execute()

    async def load(self, eid: str) -> tuple[int, Fields] | None:
        raw = cast(dict[bytes, bytes], await self.r.hgetall(self._keys(eid)[0]))  # no decoding
        if not raw:
            return None
        fields = {k.decode(): v for k, v in raw.items()}
        return int(fields.pop("version")), fields

    async def commit(
        self, eid: str, version: int, token: str, fields: Fields, trace: list[bytes],
        frames: list[bytes], done: bool,
    ) -> bool:  # fmt: skip
        args: list[Any] = [version, token, self.ttl_ms, int(done), len(fields)]
        for k, v in fields.items():
            args += [k, v]
        args += [len(trace), *trace, *frames]
        return int(await self._commit(keys=self._keys(eid), args=args)) == 1

    async def trace(self, eid: str) -> list[bytes]:
        return [bytes(x) for x in cast(list[bytes], await self.r.lrange(self._keys(eid)[1], 0, -1))]

    async def frames(self, eid: str) -> list[bytes]:
        return [bytes(x) for x in cast(list[bytes], await self.r.lrange(self._keys(eid)[2], 0, -1))]

    async def delete(self, eid: str) -> bool:
        async with self.r.pipeline(transaction=True) as p:
            p.delete(*self._keys(eid)[:3])
            p.zrem(self._index, eid)
            gone, _ = await p.execute()
        return int(gone) > 0

    async def ids(self) -> list[str]:
        raw = await self.r.zrange(self._index, 0, -1)
        return [x.decode() if isinstance(x, bytes) else str(x) for x in raw]

    async def acquire(self, eid: str) -> str | None:
        token = secrets.token_hex(8)
        ok = await self.r.set(self._keys(eid)[3], token, nx=True, px=self.lock_ms)
        return token if ok else None

    async def renew(self, eid: str, token: str) -> bool:
        return bool(await self._renew(keys=[self._keys(eid)[3]], args=[token, self.lock_ms]))

    async def release(self, eid: str, token: str) -> None:
        await self._release(keys=[self._keys(eid)[3]], args=[token])

    async def evict(self, keep: int) -> None:
        """Beyond ``keep`` episodes, drop the oldest finished ones (and index entries whose
        episode expired)."""
        ids = await self.ids()
        excess = len(ids) - keep
        for eid in ids:
            if excess <= 0:
                break
            done = await self.r.hget(self._keys(eid)[0], "done")
            if done is None or done == b"1":
                await self.delete(eid)
                excess -= 1

    async def problem(self) -> str | None:
        try:
            await self.r.ping()
        except (RedisError, OSError) as e:
            return f"redis: {e!r}"
        return None

    async def aclose(self) -> None:
        await self.r.aclose()


STATE_STORES: dict[str, Callable[[PlannerSettings, str | None], EpisodeStateStore]] = {
    "memory": lambda settings, url: MemoryStateStore(settings),
    "redis": RedisStateStore,
}


def make_state_store(settings: PlannerSettings, redis_url: str | None) -> EpisodeStateStore:
    return STATE_STORES[settings.state_store](settings, redis_url)
