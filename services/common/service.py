"""The FastAPI factory every service uses: health, readiness, metrics, errors, request ids.

A service passes its name, settings, routers and readiness checks; everything else — the
``/healthz``, ``/readyz`` and ``/metrics`` endpoints, problem+json handlers (with the problem
responses declared in the OpenAPI document and a true ``Allow`` header), the body-size limit,
``X-Request-ID`` handling and per-route Prometheus metrics — is the same everywhere.
"""

from __future__ import annotations

import logging
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from contextlib import AbstractAsyncContextManager, asynccontextmanager
from typing import Any

from fastapi import APIRouter, FastAPI, Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Histogram,
    generate_latest,
)
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.common.context import REQUEST_ID_HEADER, new_request_id, request_id_var
from services.common.openapi import install_openapi
from services.common.problems import install_problem_handlers, problem_response
from services.common.schemas import Health, Readiness
from services.common.settings import ServiceSettings

log = logging.getLogger(__name__)

ReadinessCheck = Callable[[FastAPI], Awaitable[str | None]]
"""Returns ``None`` when ready, or a short reason when not."""


class ServiceMetrics:
    """A per-app Prometheus registry (so several apps can live in one test process)."""

    def __init__(self, service: str) -> None:
        self.registry = CollectorRegistry()
        self.service = service
        self.requests = Counter(
            "http_requests",
            "HTTP requests served",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "http_request_duration_seconds",
            "HTTP request latency",
            ["method", "route"],
            registry=self.registry,
            buckets=(0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1, 3, 10, 30),
        )

    def counter(self, name: str, doc: str, labels: Sequence[str] = ()) -> Counter:
        return Counter(name, doc, list(labels), registry=self.registry)

    def histogram(
        self,
        name: str,
        doc: str,
        labels: Sequence[str] = (),
        buckets: Sequence[float] | None = None,
    ) -> Histogram:
        kw: dict[str, Any] = {"buckets": tuple(buckets)} if buckets else {}
        return Histogram(name, doc, list(labels), registry=self.registry, **kw)


class RequestContextMiddleware:
    """Pure-ASGI middleware: request id, body-size limit, metrics and one log line per request."""

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics, max_body_bytes: int) -> None:
        self.app = app
        self.metrics = metrics
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = {k.decode().lower(): v.decode() for k, v in scope.get("headers", [])}
        rid = headers.get(REQUEST_ID_HEADER.lower()) or new_request_id()
        token = request_id_var.set(rid)
        start = time.perf_counter()
        status = {"code": 500}
        limit = self.max_body_bytes

        async def send_wrapper(message: Message) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
                message.setdefault("headers", [])
                message["headers"] = [
                    *message["headers"],
                    (REQUEST_ID_HEADER.lower().encode(), rid.encode()),
                ]
            await send(message)

        try:
            declared = headers.get("content-length")
            if declared is not None and declared.isdigit() and int(declared) > limit:
                resp = problem_response(
                    413,
                    f"request body of {declared} bytes exceeds the limit of {limit} bytes",
                    instance=scope.get("path"),
                )
                await resp(scope, receive, send_wrapper)
                return
            if declared is None or not declared.isdigit():
                # chunked: read it here, so an oversize body is a 413 rather than a parse error
                body = await _read_limited(receive, limit)
                if body is None:
                    resp = problem_response(
                        413,
                        f"request body exceeds the limit of {limit} bytes",
                        instance=scope.get("path"),
                    )
                    await resp(scope, receive, send_wrapper)
                    return
                receive = _replay(body, receive)
            await self.app(scope, receive, send_wrapper)
        finally:
            elapsed = time.perf_counter() - start
            route = scope.get("route")
            route_path = getattr(route, "path", None) or "unmatched"
            method = scope.get("method", "")
            self.metrics.requests.labels(method, route_path, str(status["code"])).inc()
            self.metrics.latency.labels(method, route_path).observe(elapsed)
            if route_path not in ("/healthz", "/readyz", "/metrics"):
                log.info(
                    "request",
                    extra={
                        "method": method,
                        "path": scope.get("path"),
                        "status": status["code"],
                        "ms": round(elapsed * 1000, 2),
                    },
                )
            request_id_var.reset(token)


async def _read_limited(receive: Receive, limit: int) -> bytes | None:
    """The whole request body, or None as soon as it grows beyond ``limit`` bytes."""
    chunks: list[bytes] = []
    size = 0
    while True:
        message = await receive()
        if message["type"] != "http.request":
            break
        chunk = message.get("body", b"")
        size += len(chunk)
        if size > limit:
            return None
        chunks.append(chunk)
        if not message.get("more_body", False):
            break
    return b"".join(chunks)


def _replay(body: bytes, receive: Receive) -> Receive:
    """A ``receive`` that hands the app the body already read, then waits for disconnect."""
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay


def create_service_app(
    name: str,
    settings: ServiceSettings,
    routers: Sequence[APIRouter] = (),
    readiness: Sequence[ReadinessCheck] = (),
    lifespan: Callable[[FastAPI], AbstractAsyncContextManager[None]] | None = None,
    description: str = "",
    version: str = "0.1.0",
) -> FastAPI:
    """Build a service app with the shared endpoints and behaviour."""

    @asynccontextmanager
    async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
        if lifespan is None:
            yield
        else:
            async with lifespan(app):
                yield

    app = FastAPI(
        title=f"vlmpc {name}", description=description, version=version, lifespan=_lifespan
    )
    metrics = ServiceMetrics(name)
    app.state.settings = settings
    app.state.metrics = metrics
    app.state.service_name = name
    install_problem_handlers(app)
    install_openapi(app)

    @app.get("/healthz", tags=["ops"])
    async def healthz() -> Health:
        """Liveness: the process answers."""
        return Health(service=name)

    @app.get("/readyz", tags=["ops"], responses={503: {"model": Readiness}})
    async def readyz() -> Response:
        """Readiness: dependencies and models are ready (503 with reasons otherwise)."""
        checks: dict[str, str] = {}
        for check in readiness:
            reason = await check(app)
            checks[getattr(check, "__name__", "check")] = reason or "ok"
        ready = all(v == "ok" for v in checks.values())
        body = Readiness(ready=ready, service=name, checks=checks)
        return JSONResponse(body.model_dump(), status_code=200 if ready else 503)

    @app.get("/metrics", tags=["ops"], response_class=Response)
    async def metrics_endpoint() -> Response:
        """Prometheus metrics in the text exposition format."""
        return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    for router in routers:
        app.include_router(router)
    app.add_middleware(
        RequestContextMiddleware,
        metrics=metrics,
        max_body_bytes=settings.max_body_bytes,
    )
    return app


def get_state(request: Request, key: str) -> Any:
    return getattr(request.app.state, key)
