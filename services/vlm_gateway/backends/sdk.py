"""The official ``openai`` SDK (``AsyncOpenAI``) as the transport of the openai and qwen backends.

The SDK owns the HTTP exchange: timeouts, retries (``Retry-After``, ``retry-after-ms``,
``x-should-retry``), typed errors and the ``finish_reason`` checks of ``parse``. What it does not
know is said to it through the headers it obeys, by :class:`GatewayTransport` under its client:

* 429 ``insufficient_quota`` and a ``Retry-After`` beyond ``upstream_max_retry_after_s`` get
  ``x-should-retry: false`` (waiting buys no credit; a long wait is the caller's to decide);
* a retryable answer without ``Retry-After`` gets ``retry-after-ms`` from the gateway's backoff
  (``upstream_backoff_s`` …), so the SDK waits what the settings say.

Every HTTP attempt is counted and timed for ``gateway_upstream_calls_total``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import httpx
import openai
import orjson

from services.vlm_gateway.reliability import (
    NOT_RETRIED_CODES,
    RetryPolicy,
    UpstreamError,
    classify_status,
    error_fields,
    retry_after_s,
)

# the SDK's DEBUG records carry whole request bodies (base64 images); its INFO ones say retries
logging.getLogger("openai").setLevel(logging.INFO)

OnCall = Callable[[str, float], None]
RETRYABLE = frozenset({408, 409, 429}) | frozenset(range(500, 600))
"""What the SDK retries (its ``_should_retry``); only these answers are read here."""


class GatewayTransport(httpx.AsyncBaseTransport):
    """Counts each attempt and writes the gateway's retry rules as headers the SDK obeys."""

    def __init__(self, policy: RetryPolicy, on_call: Callable[[], OnCall]) -> None:
        self.inner = httpx.AsyncHTTPTransport()
        self.policy = policy
        self.on_call = on_call  # looked up per call: the gateway sets the hook after creation

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        t0 = time.perf_counter()
        try:
            r = await self.inner.handle_async_request(request)
        except BaseException:
            self.on_call()("error", time.perf_counter() - t0)
            raise
        self.on_call()("ok" if r.status_code < 300 else "error", time.perf_counter() - t0)
        if r.status_code not in RETRYABLE:
            return r
        content = await r.aread()  # small error bodies; decoded, so drop the encoding headers
        await r.aclose()
        dropped = ("content-encoding", "content-length")
        headers = httpx.Headers([(k, v) for k, v in r.headers.multi_items() if k not in dropped])
        attempt = int(request.headers.get("x-stainless-retry-count", "0") or 0)
        self._advise(headers, content, r.status_code, attempt)
        return httpx.Response(r.status_code, headers=headers, content=content, request=request)

    def _advise(self, headers: httpx.Headers, content: bytes, status: int, attempt: int) -> None:
        try:
            code, _ = error_fields(orjson.loads(content))
        except orjson.JSONDecodeError:
            code = None
        wait = retry_after_s(headers.get("retry-after-ms"), ms=True)
        if wait is None:
            wait = retry_after_s(headers.get("retry-after"))
        if (status == 429 and code in NOT_RETRIED_CODES) or (
            wait is not None and wait > self.policy.max_retry_after_s
        ):
            headers["x-should-retry"] = "false"
        elif not wait:  # none given (or 0): the gateway's backoff with jitter
            err = UpstreamError("server", "", retryable=True)
            headers["retry-after-ms"] = f"{self.policy.delay_s(attempt, err) * 1000:.0f}"

    async def aclose(self) -> None:
        await self.inner.aclose()


def make_client(
    base_url: str, timeout_s: float, policy: RetryPolicy, on_call: Callable[[], OnCall]
) -> openai.AsyncOpenAI:
    """A client with no key of its own (each call passes one) and no environment defaults."""
    http = httpx.AsyncClient(transport=GatewayTransport(policy, on_call), timeout=timeout_s)
    return openai.AsyncOpenAI(
        api_key="unset",  # replaced per call; the environment's OPENAI_API_KEY is never read
        base_url=base_url,
        organization=None,
        project=None,
        timeout=timeout_s,
        max_retries=policy.retries,
        http_client=http,
    )


def with_key(
    client: openai.AsyncOpenAI, key: str | None
) -> tuple[openai.AsyncOpenAI, dict[str, Any]]:
    """(client, extra headers) of one call: ``Bearer <key>``, or no Authorization header at all
    for keyless hosts (the SDK wants that omission said per request)."""
    if key:
        return client.with_options(api_key=key), {}
    return client, {"Authorization": openai.omit}


def upstream_error(e: Exception, service: str) -> UpstreamError:
    """An SDK exception as the gateway's error class (the upstream's reason kept)."""
    if isinstance(e, openai.APITimeoutError):
        return UpstreamError("timeout", f"{service}: upstream timed out", 504, True)
    if isinstance(e, openai.APIConnectionError):
        why = type(e.__cause__).__name__ if e.__cause__ else "connection error"
        return UpstreamError("connect", f"{service}: cannot reach upstream ({why})", 502, True)
    if isinstance(e, openai.APIStatusError):
        body: Any = e.body if e.body is not None else e.response.text
        return classify_status(e.status_code, e.response.headers, body, service)
    if isinstance(e, openai.LengthFinishReasonError):
        usage = e.completion.usage
        used = f", {usage.completion_tokens} completion tokens" if usage else ""
        return UpstreamError(
            "truncated",
            f"{service}: answer cut off at the token limit (finish_reason=length{used})",
        )
    if isinstance(e, openai.ContentFilterFinishReasonError):
        return UpstreamError(
            "refusal", f"{service}: answer withheld by the content filter (finish_reason="
            "content_filter)",
        )  # fmt: skip
    return UpstreamError("bad_output", f"{service}: malformed completion body ({type(e).__name__})")
