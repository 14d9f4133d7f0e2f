"""The gateway's logic (no FastAPI): backend specs, cache, fallback, and the endpoint handlers."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import orjson

from services.common.gateway_api import ENDPOINTS, GatewayRequest
from services.common.problems import ProblemError
from services.common.service import ServiceMetrics
from services.vlm_gateway import handlers

# importing the modules registers the backends
from services.vlm_gateway.backends import dinox, local, openai, qwen  # noqa: F401
from services.vlm_gateway.backends.base import BACKENDS, Backend
from services.vlm_gateway.cache import SingleFlightCache, Store, cache_key
from services.vlm_gateway.goal_plan import GoalPlanner
from services.vlm_gateway.parser import Parse
from services.vlm_gateway.prepare import key_parts, prepare
from services.vlm_gateway.reliability import CircuitOpenError, MissingKeyError, UpstreamError
from services.vlm_gateway.rules import RuleParams
from services.vlm_gateway.scene import Vocabulary
from services.vlm_gateway.segment import ColourSegmenter
from services.vlm_gateway.settings import GatewaySettings


@dataclass(frozen=True)
class Spec:
    """``reasoner>locator``; a single reasoner name is both, a locator alone pairs with rules."""

    text: str
    reasoner: str | None
    locator: str


class GatewayMetrics:
    def __init__(self, m: ServiceMetrics) -> None:
        self.hits = m.counter("gateway_cache_hits", "answers served from the cache", ["endpoint"])
        self.misses = m.counter("gateway_cache_misses", "answers computed", ["endpoint"])
        self.cache_errors = m.counter(
            "gateway_cache_errors", "Redis failures (each starts a bypass)", ["op"]
        )
        self.cache_bypassed = m.counter(
            "gateway_cache_bypassed", "Redis operations skipped during a bypass", ["op"]
        )
        self.upstream_calls = m.counter(
            "gateway_upstream_calls", "HTTP calls to upstream APIs", ["backend", "outcome"]
        )
        self.upstream_latency = m.histogram(
            "gateway_upstream_latency_seconds",
            "upstream call latency",
            ["backend"],
            buckets=(0.01, 0.03, 0.1, 0.3, 1, 3, 10, 30, 60),
        )
        self.errors = m.counter("gateway_errors", "failed answers by class", ["endpoint", "kind"])
        self.fallbacks = m.counter(
            "gateway_fallbacks", "answers from the fallback backend", ["backend"]
        )


class Gateway:
    def __init__(self, settings: GatewaySettings, store: Store, metrics: ServiceMetrics) -> None:
        self.settings = settings
        self.store = store
        # a replica waits for another's answer at most as long as that one may take upstream
        lease_s = min(300.0, settings.upstream_timeout_s * (settings.upstream_retries + 1))
        self.cache = SingleFlightCache(store, settings.cache_ttl_s, lease_s=lease_s)
        self.metrics = GatewayMetrics(metrics)
        self.vocab = Vocabulary.load(settings.vocabulary_path)
        self.rules = RuleParams()
        self._backends: dict[str, Backend] = {}
        self.plans: dict[tuple[str, str | None], tuple[tuple[str, ...], Parse]] = {}
        self.goal_planner = GoalPlanner(ColourSegmenter(self.vocab))
        for endpoint in ENDPOINTS:  # fail at start-up on a typo, not at the first request
            self.spec(endpoint, None)
        if settings.fallback_backend:
            self.parse_spec(settings.fallback_backend)

    def parse_spec(self, text: str) -> Spec:
        names = [n.strip() for n in text.split(">")]
        unknown = [n for n in names if n not in BACKENDS]
        if unknown or len(names) > 2:
            raise ProblemError(
                422, f"unknown backend spec {text!r}; backends: {', '.join(sorted(BACKENDS))}"
            )
        if len(names) == 2:
            if not self.backend(names[0]).reasons:
                raise ProblemError(422, f"{names[0]!r} cannot reason; a chain is reasoner>locator")
            return Spec(text, names[0], names[1])
        reasoner = names[0] if self.backend(names[0]).reasons else None
        return Spec(text, reasoner, names[0])

    def spec(self, endpoint: str, override: str | None) -> Spec:
        return self.parse_spec(override or self.settings.backend_for(endpoint))

    def backend(self, name: str) -> Backend:
        if name not in self._backends:
            b = BACKENDS[name](self.settings)
            if hasattr(b, "on_call"):
                b.on_call = self._upstream_hook(name)
            self._backends[name] = b
        return self._backends[name]

    def _upstream_hook(self, name: str) -> Any:
        def hook(outcome: str, seconds: float) -> None:
            self.metrics.upstream_calls.labels(name, outcome).inc()
            self.metrics.upstream_latency.labels(name).observe(seconds)

        return hook

    def fingerprint(self, spec: Spec) -> str:
        parts = [self.backend(spec.locator).fingerprint("locate")]
        if spec.reasoner and spec.reasoner != spec.locator:
            parts.insert(0, self.backend(spec.reasoner).fingerprint("reason"))
        return "||".join(parts)

    async def handle(self, endpoint: str, req: GatewayRequest, cache_control: str = "") -> bytes:
        """The JSON body of the endpoint's response."""
        t0 = time.perf_counter()
        spec = self.spec(endpoint, req.backend)
        if req.task is not None and req.task not in self.vocab.tasks:
            known = ", ".join(sorted(self.vocab.tasks))
            raise ProblemError(422, f"unknown task {req.task!r}; known: {known}")
        p = prepare(endpoint, req, self.settings)
        key = cache_key(
            self.settings.cache_namespace, key_parts(p, spec.text, self.fingerprint(spec))
        )
        cc = cache_control.lower()
        no_store = "no-store" in cc
        read, write = not (no_store or "no-cache" in cc), not no_store

        async def compute() -> tuple[bytes, bool]:
            try:
                body = await handlers.HANDLERS[endpoint](self, spec, p)
                return orjson.dumps({**body, "backend": spec.text}), True
            except (UpstreamError, CircuitOpenError) as e:
                fb = self.settings.fallback_backend
                if not fb or fb == spec.text:
                    raise
                self.metrics.fallbacks.labels(fb).inc()
                body = await handlers.HANDLERS[endpoint](self, self.parse_spec(fb), p)
                # a fallback answer is not cached: the next call tries the chosen backend again
                extra = {"backend": fb, "fallback_from": f"{spec.text}: {e}"}
                return orjson.dumps({**body, **extra}), False

        try:
            value, hit = await self.cache.get_or_compute(key, compute, read=read, write=write)
        except UpstreamError as e:
            self.metrics.errors.labels(endpoint, e.kind).inc()
            wait = e.retry_after_s
            retry = wait is not None and e.status == 503
            headers = {"Retry-After": str(max(1, math.ceil(wait or 0)))} if retry else None
            raise ProblemError(
                e.status, e.detail, type_=f"urn:vlmgw:upstream:{e.kind}", headers=headers
            ) from e
        except CircuitOpenError as e:
            self.metrics.errors.labels(endpoint, "circuit_open").inc()
            raise ProblemError(
                503, str(e), headers={"Retry-After": f"{max(1, e.retry_in_s):.0f}"}
            ) from e
        except MissingKeyError as e:
            self.metrics.errors.labels(endpoint, "missing_key").inc()
            raise ProblemError(
                503, str(e), type_="urn:vlmgw:missing-key", variable=e.variable
            ) from e
        (self.metrics.hits if hit else self.metrics.misses).labels(endpoint).inc()
        ms = round((time.perf_counter() - t0) * 1000, 3)
        # splice cache + latency into the stored JSON without re-serialising the body
        tail = (
            b',"cache":"'
            + (b"hit" if hit else b"miss")
            + b'","latency_ms":'
            + str(ms).encode()
            + b"}"
        )
        return value[:-1] + tail

    async def aclose(self) -> None:
        for b in self._backends.values():
            await b.aclose()
        await self.store.aclose()
