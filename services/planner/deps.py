"""Calls to the other services, with their failures turned into one exception the app maps.

Down (connection refused, 5xx after the client's retries) → 503; slow (timeout) → 504; a 4xx
answer (we sent something the dependency rejected) → 502, since the planner's caller cannot fix it.
"""

from __future__ import annotations

import time
from collections.abc import Awaitable
from typing import Any, TypeVar

import httpx

T = TypeVar("T")


class DependencyError(Exception):
    def __init__(self, service: str, status: int, detail: str) -> None:
        super().__init__(f"{service}: {detail}")
        self.service = service
        self.status = status
        self.detail = detail


async def call(service: str, awaitable: Awaitable[T], timings: dict[str, float] | None = None) -> T:
    """Await a client call; map its failure to :class:`DependencyError`; add its ms to timings."""
    t0 = time.perf_counter()
    try:
        return await awaitable
    except httpx.TimeoutException as e:
        raise DependencyError(service, 504, f"{service} did not answer in time ({e!r})") from e
    except httpx.TransportError as e:
        raise DependencyError(service, 503, f"{service} is unreachable ({e!r})") from e
    except Exception as e:
        status = getattr(e, "status", None)
        if not isinstance(status, int):
            raise
        code = 503 if status >= 500 else 502
        raise DependencyError(service, code, f"{service} answered {status}: {_detail(e)}") from e
    finally:
        if timings is not None:
            ms = (time.perf_counter() - t0) * 1000.0
            timings[f"{service}_ms"] = timings.get(f"{service}_ms", 0.0) + ms


def _detail(e: Exception) -> str:
    body: Any = getattr(e, "body", None) or getattr(e, "problem", None)
    if isinstance(body, dict):
        return str(body.get("detail") or body.get("title") or body)[:300]
    return str(e)[:300]
