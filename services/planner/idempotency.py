"""``Idempotency-Key`` for ``POST /episodes``: a retried create answers the episode it made.

A create whose answer was lost (a timeout, a dropped connection, a replica killed after creating)
is retried by careful clients; without a key, each retry makes another episode and leaves the
first one's sim env held until its idle eviction. With a key (the IETF httpapi
``Idempotency-Key`` header), the first request claims it, and the key then names the episode:

* a retry after the episode exists gets it again (200 instead of 201), on any replica;
* a retry while the first request is still creating gets 409 ``busy`` (try again shortly);
* the same key with a different body is the caller's mistake: 422;
* a create that failed frees its key, so the retry creates.

Keys live beside the episodes (process memory or Redis) for ``episode_ttl_s`` (a day when that
is 0); a claim being created expires after ``PENDING_S``, should its replica die mid-create.
"""

from __future__ import annotations

import hashlib
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Protocol

import orjson
from pydantic import BaseModel

PENDING_S = 600.0  # longer than any create (admission included) takes
SETTLED_S = 86_400.0  # where episodes themselves never expire
MEMORY_KEYS = 4096  # the oldest beyond this are forgotten


def fingerprint(body: BaseModel) -> str:
    """What tells one request body from another under the same key."""
    return hashlib.sha256(body.model_dump_json().encode()).hexdigest()


@dataclass(frozen=True)
class Claim:
    """What a key already names: the body's fingerprint and the episode (None: being created)."""

    fingerprint: str
    episode_id: str | None


class CreateKeys(Protocol):
    async def claim(self, key: str, fingerprint: str) -> Claim | None:
        """Take ``key`` for a new create (None), or what an earlier request holds it for."""
        ...

    async def settle(self, key: str, fingerprint: str, episode_id: str) -> None: ...
    async def release(self, key: str) -> None: ...


class MemoryKeys:
    def __init__(self, settled_s: float) -> None:
        self.held: OrderedDict[str, tuple[Claim, float]] = OrderedDict()
        self.settled_s = settled_s or SETTLED_S

    def _put(self, key: str, claim: Claim, ttl_s: float) -> None:
        self.held[key] = (claim, time.monotonic() + ttl_s)
        self.held.move_to_end(key)
        while len(self.held) > MEMORY_KEYS:
            self.held.popitem(last=False)

    async def claim(self, key: str, fingerprint: str) -> Claim | None:
        held = self.held.get(key)
        if held is not None and held[1] > time.monotonic():
            return held[0]
        self._put(key, Claim(fingerprint, None), PENDING_S)
        return None

    async def settle(self, key: str, fingerprint: str, episode_id: str) -> None:
        self._put(key, Claim(fingerprint, episode_id), self.settled_s)

    async def release(self, key: str) -> None:
        self.held.pop(key, None)


class RedisKeys:
    """Keys as ``{prefix}idem:{key}`` strings; the claim is a ``SET NX``, so one request wins."""

    def __init__(self, r: Any, prefix: str, settled_s: float) -> None:
        self.r, self.prefix = r, prefix
        self.settled_ms = int((settled_s or SETTLED_S) * 1000)

    def _key(self, key: str) -> str:
        return f"{self.prefix}idem:{key}"

    @staticmethod
    def _value(claim: Claim) -> bytes:
        return orjson.dumps({"fp": claim.fingerprint, "eid": claim.episode_id})

    async def claim(self, key: str, fingerprint: str) -> Claim | None:
        for _ in range(3):  # the holder's claim may expire between SET and GET
            value = self._value(Claim(fingerprint, None))
            if await self.r.set(self._key(key), value, nx=True, px=int(PENDING_S * 1000)):
                return None
            raw = await self.r.get(self._key(key))
            if raw is not None:
                held = orjson.loads(raw)
                return Claim(held["fp"], held["eid"])
        raise RuntimeError(f"Idempotency-Key {key!r} could not be claimed")  # pragma: no cover

    async def settle(self, key: str, fingerprint: str, episode_id: str) -> None:
        value = self._value(Claim(fingerprint, episode_id))
        await self.r.set(self._key(key), value, px=self.settled_ms)

    async def release(self, key: str) -> None:
        await self.r.delete(self._key(key))
