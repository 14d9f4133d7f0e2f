"""FastAPI app of the vlm_gateway service: one POST route per prompt of the paper."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated

from fastapi import APIRouter, FastAPI, Header, Request, Response

from services.common.gateway_api import (
    DecomposeRequest,
    DecomposeResponse,
    DetectRequest,
    DetectResponse,
    DirectionRequest,
    DirectionResponse,
    GatewayRequest,
    LocalizeRequest,
    LocalizeResponse,
    SwitchRequest,
    SwitchResponse,
)
from services.common.schemas import Problem
from services.common.service import create_service_app
from services.common.settings import ServiceURLs
from services.vlm_gateway.cache import LRUStore, Store
from services.vlm_gateway.gateway import Gateway
from services.vlm_gateway.redis_tier import RedisStore, TieredStore
from services.vlm_gateway.settings import GatewaySettings

DESCRIPTION = (
    "VLM gateway: the paper's prompts (φs direction, φC localize, φD switch, decompose, detect) "
    "over OpenAI/Qwen/DINO-X/local/oracle backends, cached in Redis or in process."
)
CacheControl = Annotated[str, Header(description="no-cache: skip lookup; no-store: no cache")]
ERRORS: dict[int | str, dict[str, object]] = {
    s: {"model": Problem, "description": d}
    for s, d in {
        413: "image too large (bytes or pixels)",
        422: "invalid input (image does not decode, unknown backend, text too long)",
        502: "upstream failed, refused the request, refused to answer, was cut off, or answered "
        "invalid output (a box outside the image included); the detail carries its reason",
        503: "missing API key, circuit open, upstream 503 or rate limit (with Retry-After)",
        504: "upstream timed out",
    }.items()
}
router = APIRouter(prefix="/v1", tags=["vlm"], responses=ERRORS)


async def _answer(request: Request, endpoint: str, req: GatewayRequest, cc: str) -> Response:
    gw: Gateway = request.app.state.gateway
    return Response(await gw.handle(endpoint, req, cc), media_type="application/json")


@router.post("/direction", response_model=DirectionResponse)
async def direction(
    request: Request, req: DirectionRequest, cache_control: CacheControl = ""
) -> Response:
    """φs (paper Eq. 1): per-axis direction {-1,0,1} of dx..rz and the gripper g."""
    return await _answer(request, "direction", req, cache_control)


@router.post("/localize", response_model=LocalizeResponse)
async def localize(
    request: Request, req: LocalizeRequest, cache_control: CacheControl = ""
) -> Response:
    """φC (paper Eq. 10): boxes of the end effector, the next sub-goal and interference objects."""
    return await _answer(request, "localize", req, cache_control)


@router.post("/switch", response_model=SwitchResponse)
async def switch(
    request: Request, req: SwitchRequest, cache_control: CacheControl = ""
) -> Response:
    """φD (paper Eq. 14): the switcher weight w_D ∈ {0, 0.5, 1} of the pixel cost."""
    return await _answer(request, "switch", req, cache_control)


@router.post("/decompose", response_model=DecomposeResponse)
async def decompose(
    request: Request, req: DecomposeRequest, cache_control: CacheControl = ""
) -> Response:
    """A long instruction → ordered sub-tasks {verb, target, destination, avoid}."""
    return await _answer(request, "decompose", req, cache_control)


@router.post("/detect", response_model=DetectResponse)
async def detect(
    request: Request, req: DetectRequest, cache_control: CacheControl = ""
) -> Response:
    """Open-vocabulary detection: "red cube . blue bowl" → scored boxes."""
    return await _answer(request, "detect", req, cache_control)


def create_app(settings: GatewaySettings | None = None, redis_url: str | None = "") -> FastAPI:
    """``redis_url=""`` (default) reads ``REDIS_URL``; ``None`` forces the in-process cache."""
    settings = settings or GatewaySettings()
    url = ServiceURLs().redis_url if redis_url == "" else redis_url
    holder: dict[str, Store] = {}

    async def cache(app: FastAPI) -> str | None:
        store = holder.get("store")
        if store is None:
            return "not started"
        reason = await store.ping()
        # the check's name says which cache serves; Redis down or bypassed (after a failure,
        # for the cool-down) is degraded, still ready: the in-process tier answers
        state = f"_{reason.split(':', 1)[0]}_degraded" if reason else ""
        cache.__name__ = f"cache_{store.kind}{state}"
        return None

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store: Store
        if url:
            shared = RedisStore(
                url,
                settings.redis_timeout_s,
                on_error=lambda op: errors(op),
                cooldown_s=settings.redis_cooldown_s,
                on_bypass=lambda op: bypassed(op),
            )
            l1 = settings.cache_l1_entries
            store = TieredStore(shared, l1) if l1 else shared
        else:
            store = LRUStore(settings.cache_lru_entries)
        holder["store"] = store
        gw = Gateway(settings, store, app.state.metrics)
        app.state.gateway = gw
        try:
            yield
        finally:
            await gw.aclose()

    def errors(op: str) -> None:
        app.state.gateway.metrics.cache_errors.labels(op).inc()

    def bypassed(op: str) -> None:
        app.state.gateway.metrics.cache_bypassed.labels(op).inc()

    app = create_service_app(
        "vlm_gateway",
        settings,
        routers=[router],
        readiness=[cache],
        lifespan=lifespan,
        description=DESCRIPTION,
    )
    return app
