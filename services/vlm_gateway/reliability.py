"""Upstream reliability: error classes, retries with backoff + jitter, and a circuit breaker.

Retried: 429 rate limits (honouring ``Retry-After``), 5xx, timeouts and connection errors.
Not retried: other 4xx, and 429 ``insufficient_quota`` (waiting does not buy credit). The
openai and qwen backends retry inside the official SDK (:mod:`backends.sdk` feeds it these
rules); DINO-X retries with :func:`call_with_retries`.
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


def retry_after_s(value: str | None, ms: bool = False) -> float | None:
    """``Retry-After`` as seconds (delta-seconds or an HTTP date; ``retry-after-ms`` with ms)."""
    if not value:
        return None
    try:
        return max(0.0, float(value) / (1000.0 if ms else 1.0))
    except ValueError:
        if ms:
            return None
    try:
        return max(0.0, parsedate_to_datetime(value).timestamp() - time.time())
    except (TypeError, ValueError):
        return None


# status → (kind, gateway status, retried); 503 keeps its status so Retry-After stays meaningful
STATUS_KINDS: dict[int, tuple[str, int, bool]] = {
    401: ("auth", 502, False),
    403: ("auth", 502, False),
    429: ("rate_limit", 503, True),
    503: ("unavailable", 503, True),
}
NOT_RETRIED_CODES = frozenset({"insufficient_quota"})
"""429 codes that waiting does not fix (no credit left)."""


def classify_status(
    status: int, headers: httpx.Headers | dict[str, str], body: object, service: str
) -> UpstreamError:
    """The error class of a non-2xx upstream answer; the detail carries the upstream's reason."""
    code, message = error_fields(body)
    reason = f": {message}" if message else ""
    label = f"{status} {code}" if code else str(status)
    wait = retry_after_s(headers.get("retry-after-ms"), ms=True) or retry_after_s(
        headers.get("retry-after")
    )
    if status == 429 and code in NOT_RETRIED_CODES:
        return UpstreamError("quota", f"{service}: quota exhausted ({code}){reason}", 502)
    kind, out, retried = STATUS_KINDS.get(
        status, ("server", 502, True) if status >= 500 else ("client", 502, False)
    )
    what = {
        "auth": "API key rejected",
        "rate_limit": "rate limited",
        "unavailable": "upstream unavailable",
        "server": "upstream error",
        "client": "upstream refused the request",
    }[kind]
    return UpstreamError(kind, f"{service}: {what} ({label}){reason}", out, retried, wait)


def error_fields(body: object) -> tuple[str | None, str | None]:
    """(code, message) of an error body: OpenAI's ``{"error": {...}}`` or ``{"code", "msg"}``."""
    if isinstance(body, dict) and isinstance(body.get("error"), dict):
        body = body["error"]
    if not isinstance(body, dict):
        return None, (body.strip()[:300] or None) if isinstance(body, str) else None
    code = body.get("code") or body.get("type")
    message = body.get("message") or body.get("msg")
    return (str(code) if code else None), (str(message)[:500] if message else None)


def classify_response(r: httpx.Response, service: str) -> UpstreamError | None:
    """None for 2xx, otherwise the error class of an upstream answer."""
    if r.status_code < 300:
        return None
    try:
        body: object = r.json()
    except ValueError:
        body = r.text
    return classify_status(r.status_code, r.headers, body, service)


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
    """Closed → open after ``threshold`` consecutive failures → after ``reset_s`` exactly one
    trial call is let through (half-open); the others get :class:`CircuitOpenError` until it
    ends: success closes, failure re-opens for another ``reset_s``."""

    def __init__(self, name: str, threshold: int = 5, reset_s: float = 30.0) -> None:
        self.name = name
        self.threshold = threshold
        self.reset_s = reset_s
        self.failures = 0
        self.opened_at: float | None = None
        self.trial = False

    @classmethod
    def from_settings(cls, name: str, s: GatewaySettings) -> CircuitBreaker:
        return cls(name, s.breaker_threshold, s.breaker_reset_s)

    @property
    def state(self) -> str:
        if self.opened_at is None:
            return "closed"
        return "half-open" if time.monotonic() - self.opened_at >= self.reset_s else "open"

    def check(self) -> None:
        """Admit a call or raise; a half-open admission is the trial and must be ended by
        :meth:`success`, :meth:`failure` or :meth:`release`."""
        state = self.state
        if state == "closed":
            return
        assert self.opened_at is not None
        if state == "open":
            raise CircuitOpenError(self.name, self.reset_s - (time.monotonic() - self.opened_at))
        if self.trial:  # one trial at a time; the others come back in about one reset
            raise CircuitOpenError(self.name, self.reset_s)
        self.trial = True

    def success(self) -> None:
        self.failures, self.opened_at, self.trial = 0, None, False

    def failure(self) -> None:
        self.failures += 1
        if self.failures >= self.threshold or self.opened_at is not None:
            self.opened_at = time.monotonic()
        self.trial = False

    def release(self) -> None:
        """The call ended saying nothing about the upstream's health (cancelled, bad input)."""
        self.trial = False


NEUTRAL_KINDS = frozenset({"client", "auth", "quota", "bad_output", "refusal", "truncated"})
"""Errors that show the upstream answering: they neither trip nor heal the breaker."""


async def guarded(call: Callable[[], Awaitable[T]], breaker: CircuitBreaker) -> T:
    """One call under the breaker (retries, if any, happen inside ``call``)."""
    breaker.check()
    try:
        result = await call()
    except UpstreamError as err:
        if err.kind in NEUTRAL_KINDS:
            breaker.success()  # the upstream answered: it is up
        else:
            breaker.failure()
        raise
    except BaseException:
        breaker.release()
        raise
    breaker.success()
    return result


async def call_with_retries(
    call: Callable[[], Awaitable[T]],
    policy: RetryPolicy,
    breaker: CircuitBreaker,
    on_retry: Callable[[UpstreamError], None] | None = None,
) -> T:
    """Run ``call`` (which raises :class:`UpstreamError`) under the policy and the breaker."""
    attempt = 0
    while True:
        try:
            return await guarded(call, breaker)
        except UpstreamError as err:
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
