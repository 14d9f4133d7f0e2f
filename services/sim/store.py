"""The environments a sim process holds: ids, per-env locks, a cap, blocking work in threads."""

from __future__ import annotations

import asyncio
import contextlib
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import anyio.to_thread

from services.sim.env import SimEnv

T = TypeVar("T")


class EnvNotFound(KeyError):
    pass


class TooManyEnvs(RuntimeError):
    pass


@dataclass
class Entry:
    env: SimEnv
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    owner: str | None = None
    closed: bool = False
    last_used_s: float = field(default_factory=time.monotonic)


class EnvStore:
    """Each env is used by one request at a time (its lock); pybullet work runs off the loop."""

    def __init__(
        self, max_envs: int, factory: Callable[..., SimEnv], idle_s: float = float("inf")
    ) -> None:
        self.max_envs = max_envs
        self.factory = factory
        self.idle_s = idle_s
        self.entries: dict[str, Entry] = {}
        self._reserved = 0  # creations in flight count against the cap

    def __len__(self) -> int:
        return len(self.entries)

    async def evict_idle(self) -> list[str]:
        """Delete envs nobody has used for ``idle_s`` (clients that went away without DELETE)."""
        now = time.monotonic()
        stale = [
            k
            for k, e in self.entries.items()
            if now - e.last_used_s > self.idle_s and not e.lock.locked()
        ]
        for env_id in stale:
            await self.delete(env_id)
        return stale

    async def create(self, owner: str | None = None, **kw: Any) -> tuple[str, Entry]:
        if len(self.entries) + self._reserved >= self.max_envs:
            await self.evict_idle()
        if len(self.entries) + self._reserved >= self.max_envs:
            raise TooManyEnvs(
                f"this sim holds {len(self.entries)} of at most {self.max_envs} environments; "
                "delete one (DELETE /envs/{id}) or raise SIM_MAX_ENVS"
            )
        self._reserved += 1
        try:
            env = await anyio.to_thread.run_sync(lambda: self.factory(**kw))
        finally:
            self._reserved -= 1
        env_id = secrets.token_hex(8)
        entry = Entry(env, owner=owner)
        self.entries[env_id] = entry
        return env_id, entry

    def get_or_none(self, env_id: str) -> Entry | None:
        entry = self.entries.get(env_id)
        return None if entry is None or entry.closed else entry

    def get(self, env_id: str) -> Entry:
        entry = self.entries.get(env_id)
        if entry is None or entry.closed:
            raise EnvNotFound(f"no environment {env_id!r} (never created, or deleted)")
        return entry

    async def run(self, env_id: str, fn: Callable[[SimEnv], T]) -> T:
        """Run ``fn(env)`` in a worker thread while holding the env's lock."""
        entry = self.get(env_id)
        async with entry.lock:
            if entry.closed:  # deleted while this request waited for the lock
                raise EnvNotFound(f"no environment {env_id!r} (deleted)")
            entry.last_used_s = time.monotonic()
            try:
                return await anyio.to_thread.run_sync(lambda: fn(entry.env))
            finally:
                entry.last_used_s = time.monotonic()

    async def delete(self, env_id: str) -> None:
        entry = self.get(env_id)
        async with entry.lock:
            entry.closed = True
            self.entries.pop(env_id, None)
            await anyio.to_thread.run_sync(entry.env.close)

    async def delete_owned(self, owner: str) -> list[str]:
        """Delete every env of ``owner`` (a client that restarted frees what it lost track of)."""
        freed = []
        for env_id in [k for k, e in self.entries.items() if e.owner == owner]:
            with contextlib.suppress(EnvNotFound):  # deleted meanwhile by a DELETE /envs/{id}
                await self.delete(env_id)
                freed.append(env_id)
        return freed

    async def close_all(self) -> None:
        for env_id in list(self.entries):
            await self.delete(env_id)
