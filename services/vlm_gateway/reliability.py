"""Upstream reliability: error classes, retries with backoff + jitter, and a circuit breaker.

Retried: 429 rate limits (honouring ``Retry-After``), 5xx, timeouts and connection errors.
Not retried: other 4xx, and 429 ``insufficient_quota`` (waiting does not buy credit).
"""

from __future__ import annotations

import asyncio
import logging
import random
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from email.utils import parsedate_to_datetime
from typing import TYPE_CHECKING, TypeVar

import httpx

if TYPE_CHECKING:
    from services.vlm_gateway.settings import GatewaySettings

T = TypeVar("T")
log = logging.getLogger(__name__)


class UpstreamError(Exception):
    """An upstream call that failed; ``status`` is what the gateway answers with."""

    def __init__(
        self,
        kind: str,
        detail: str,
        status: int = 502,
        retryable: bool = False,
        retry_after_s: float | None = None,
    ) -> None:
        super().__init__(detail)
        self.kind = kind
        self.detail = detail
        self.status = status
        self.retryable = retryable
        self.retry_after_s = retry_after_s


class MissingKeyError(Exception):
    """A backend's API key is not in the environment (503 naming the variable)."""

    def __init__(self, variable: str, backend: str) -> None:
        super().__init__(f"backend {backend!r} needs the environment variable {variable}")
        self.variable = variable


def retry_after_s(value: str | None) -> float | None:
    """``Retry-After`` as seconds (delta-seconds or an HTTP date)."""
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        return max(0.0, parsedate_to_datetime(value).timestamp() - time.time())
    except (TypeError, ValueError):
        return None


def classify_response(r: httpx.Response, service: str) -> UpstreamError | None:
    """None for 2xx, otherwise the error class of an upstream answer."""
    if r.status_code < 300:
        return None
    code = _error_code(r)
    if r.status_code == 429 and code == "insufficient_quota":
        return UpstreamError("quota", f"{service}: quota exhausted (insufficient_quota)", 502)
    if r.status_code == 429:
        wait = retry_after_s(r.headers.get("retry-after"))
        return UpstreamError(
            "rate_limit", f"{service}: rate limited (429)", 503, True, retry_after_s=wait
        )
    if r.status_code >= 500:
        return UpstreamError("server", f"{service}: upstream error {r.status_code}", 502, True)
    if r.status_code in (401, 403):
        return UpstreamError("auth", f"{service}: API key rejected ({r.status_code})", 502)
    return UpstreamError("client", f"{service}: upstream refused the request ({r.status_code})")


def _error_code(r: httpx.Response) -> str | None:
    try:
        err = r.json().get("error")
    except (ValueError, AttributeError):
        return None
    if isinstance(err, dict):
        return str(err.get("code") or err.get("type") or "") or None
    return None


def classify_exception(e: Exception, service: str) -> UpstreamError:
    if isinstance(e, httpx.TimeoutException):
        return UpstreamError("timeout", f"{service}: upstream timed out", 504, True)
    if isinstance(e, httpx.TransportError):
        return UpstreamError(
            "connect", f"{service}: cannot reach upstream ({type(e).__name__})", 502, True
        )
    return UpstreamError("server", f"{service}: unusable upstream answer ({type(e).__name__})")


@dataclass
class RetryPolicy:
    retries: int = 3
    backoff_s: float = 0.5
    max_backoff_s: float = 8.0
    max_retry_after_s: float = 30.0
    """A ``Retry-After`` longer than this is not waited for: the caller gets a 503 at once."""

    @classmethod
    def from_settings(cls, s: GatewaySettings) -> RetryPolicy:
        return cls(
            s.upstream_retries,
            s.upstream_backoff_s,
            s.upstream_max_backoff_s,
            s.upstream_max_retry_after_s,
        )

    def delay_s(self, attempt: int, err: UpstreamError) -> float:
        base = float(min(self.max_backoff_s, self.backoff_s * 2**attempt))
        jittered = base * (0.5 + random.random() / 2)  # "equal jitter": spread retries out
        if err.retry_after_s is not None:
            return float(err.retry_after_s) + 0.1 * jittered  # the server's wait, de-synchronised
        return jittered


class CircuitOpenError(Exception):
    def __init__(self, service: str, retry_in_s: float) -> None:
        super().__init__(
            f"{service}: circuit open after repeated failures; retry in {retry_in_s:.0f} s"
        )
        self.retry_in_s = retry_in_s


class CircuitBreaker:
    """Closed → open after ``threshold`` consecutive failures → one trial call after ``reset_s``."""

    def __init__(self, name: str, threshold: int = 5, reset_s: float = 30.0) -> None:
        self.name = name
        self.threshold = threshold
        self.reset_s = reset_s
        self.failures = 0
        self.opened_at: float | None = None

    @classmethod
    def from_settings(cls, name: str, s: GatewaySettings) -> CircuitBreaker:
        return cls(name, s.breaker_threshold, s.breaker_reset_s)

    @property
    def state(self) -> str:
        if self.opened_at is None:
            return "closed"
        return "half-open" if time.monotonic() - self.opened_at >= self.reset_s else "open"

    def check(self) -> None:
        if self.state == "open":
            assert self.opened_at is not None
            raise CircuitOpenError(self.name, self.reset_s - (time.monotonic() - self.opened_at))

    def success(self) -> None:
        self.failures, self.opened_at = 0, None

    def failure(self) -> None:
        self.failures += 1
        if self.failures >= self.threshold or self.state == "half-open":
            self.opened_at = time.monotonic()


async def call_with_retries(
    call: Callable[[], Awaitable[T]],
    policy: RetryPolicy,
    breaker: CircuitBreaker,
    on_retry: Callable[[UpstreamError], None] | None = None,
) -> T:
    """Run ``call`` (which raises :class:`UpstreamError`) under the policy and the breaker."""
    attempt = 0
    while True:
        breaker.check()
        try:
            result = await call()
        except UpstreamError as err:
            if err.kind not in ("client", "auth", "quota", "bad_output"):
                breaker.failure()
            too_long = (err.retry_after_s or 0.0) > policy.max_retry_after_s
            if not err.retryable or attempt >= policy.retries or too_long:
                raise
            if on_retry is not None:
                on_retry(err)
            delay = policy.delay_s(attempt, err)
            log.warning(
                "upstream call failed; retrying",
                extra={"upstream": breaker.name, "kind": err.kind, "attempt": attempt + 1,
                       "delay_s": round(delay, 3)},
            )  # fmt: skip
            await asyncio.sleep(delay)
            attempt += 1
        else:
            breaker.success()
            return result
