"""Async HTTP client factory: timeouts, bounded retries with backoff, ``X-Request-ID`` propagation.

Retries happen in the transport, so every call made with the client gets them:

* connection errors (the request never reached the server) are retried for every method;
* 5xx answers and read timeouts are retried only for idempotent methods (GET, HEAD, PUT,
  DELETE, OPTIONS) unless ``retry_post=True`` — a retried POST must not apply twice.
"""

from __future__ import annotations

import logging
from typing import Any, Self

import httpx
from tenacity import (
    AsyncRetrying,
    RetryCallState,
    retry_if_exception,
    stop_after_attempt,
    wait_exponential_jitter,
)

from services.common.context import REQUEST_ID_HEADER, current_request_id

log = logging.getLogger(__name__)
IDEMPOTENT = frozenset({"GET", "HEAD", "PUT", "DELETE", "OPTIONS"})


class _RetryableStatus(Exception):
    def __init__(self, response: httpx.Response) -> None:
        self.response = response


class RetryingTransport(httpx.AsyncBaseTransport):
    def __init__(
        self,
        inner: httpx.AsyncBaseTransport | None = None,
        retries: int = 2,
        backoff_s: float = 0.1,
        max_backoff_s: float = 2.0,
        retry_post: bool = False,
    ) -> None:
        self.inner = inner or httpx.AsyncHTTPTransport()
        self.retries = retries
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self.retry_post = retry_post

    def _retryable(self, method: str) -> bool:
        return method in IDEMPOTENT or self.retry_post

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        method = request.method.upper()

        def should_retry(exc: BaseException) -> bool:
            if isinstance(exc, httpx.ConnectError | httpx.ConnectTimeout):
                return True
            if isinstance(exc, httpx.ReadTimeout | httpx.RemoteProtocolError):
                return self._retryable(method)
            return isinstance(exc, _RetryableStatus)

        def before_sleep(state: RetryCallState) -> None:
            exc = state.outcome.exception() if state.outcome else None
            log.warning(
                "retrying upstream call",
                extra={"url": str(request.url), "attempt": state.attempt_number, "why": repr(exc)},
            )

        async for attempt in AsyncRetrying(
            stop=stop_after_attempt(self.retries + 1),
            wait=wait_exponential_jitter(
                multiplier=self.backoff_s, max=self.max_backoff_s, jitter=self.backoff_s
            ),
            retry=retry_if_exception(should_retry),
            before_sleep=before_sleep,
            reraise=True,
        ):
            with attempt:
                response = await self.inner.handle_async_request(request)
                if response.status_code >= 500 and self._retryable(method):
                    last = attempt.retry_state.attempt_number > self.retries
                    if not last:
                        await response.aclose()
                        raise _RetryableStatus(response)
                return response
        raise AssertionError("unreachable")  # pragma: no cover

    async def aclose(self) -> None:
        await self.inner.aclose()


async def _add_request_id(request: httpx.Request) -> None:
    rid = current_request_id()
    if rid and REQUEST_ID_HEADER not in request.headers:
        request.headers[REQUEST_ID_HEADER] = rid


def make_client(
    base_url: str = "",
    timeout_s: float = 30.0,
    retries: int = 2,
    retry_post: bool = False,
    transport: httpx.AsyncBaseTransport | None = None,
    headers: dict[str, str] | None = None,
) -> httpx.AsyncClient:
    """An ``httpx.AsyncClient`` for calling another service (or an upstream API)."""
    return httpx.AsyncClient(
        base_url=base_url,
        timeout=httpx.Timeout(timeout_s, connect=min(5.0, timeout_s)),
        transport=RetryingTransport(transport, retries=retries, retry_post=retry_post),
        event_hooks={"request": [_add_request_id]},
        headers=headers,
    )


class ServiceClient:
    """Base of the typed clients of our services: one ``httpx`` client, problem+json → ``error``.

    Subclasses set ``error`` (an exception built from the status and the problem body) and
    ``retry_post`` (True only where a POST has no side effects, so a retry is harmless).
    """

    error: type[Exception] = Exception
    retry_post: bool = False

    def __init__(
        self,
        base_url: str,
        timeout_s: float = 60.0,
        retries: int = 2,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self.http = make_client(
            base_url,
            timeout_s=timeout_s,
            retries=retries,
            retry_post=self.retry_post,
            transport=transport,
        )

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self.http.aclose()

    async def _call(self, method: str, path: str, **kw: Any) -> httpx.Response:
        r = await self.http.request(method, path, **kw)
        if r.status_code >= 400:
            try:
                body = r.json()
            except ValueError:
                body = None
            if not isinstance(body, dict):
                body = {"status": r.status_code, "detail": r.text[:500]}
            raise self.error(r.status_code, body)
        return r
