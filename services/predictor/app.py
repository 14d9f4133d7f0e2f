"""FastAPI app of the predictor service: ``POST /predict``, ``GET /model``."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated

import numpy as np
from anyio import to_thread
from fastapi import APIRouter, Depends, FastAPI, Request, Response

from services.common import codecs
from services.common.openapi import problems
from services.common.predictor_api import (
    ModelInfo,
    PredictJSONRequest,
    PredictJSONResponse,
    predict_spec,
)
from services.common.problems import ProblemError
from services.common.schemas import ACTION_DIM
from services.common.service import create_service_app
from services.predictor.engine import Engine, RequestError
from services.predictor.settings import PredictorSettings

log = logging.getLogger(__name__)
DESCRIPTION = "DMVFN-Act action-conditioned video prediction on the CPU."
NPZ = codecs.NPZ_MEDIA_TYPE


def get_engine(request: Request) -> Engine:
    engine: Engine | None = request.app.state.engine
    if engine is None:
        reason = request.app.state.engine_error or "the model is not loaded"
        raise ProblemError(503, reason, headers={"Retry-After": "5"})
    return engine


EngineDep = Annotated[Engine, Depends(get_engine)]
router = APIRouter(tags=["predictor"])


async def _run(
    request: Request, engine: Engine, frames: np.ndarray, past: np.ndarray, actions: np.ndarray
) -> tuple[np.ndarray, float]:
    state = request.app.state
    if state.pending >= state.settings.max_pending:
        raise ProblemError(
            503, "the predictor is busy; retry shortly", headers={"Retry-After": "1"}
        )
    state.pending += 1
    try:
        out, ms = await to_thread.run_sync(engine.timed_predict, frames, past, actions)
    except RequestError as e:
        raise ProblemError(e.status, e.detail) from e
    finally:
        state.pending -= 1
    n, t = out.shape[:2]
    state.frames_total.inc(n * t)
    state.predict_seconds.observe(ms / 1000.0)
    return out, ms


def _decode_json(body: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        req = PredictJSONRequest.model_validate_json(body)
    except ValueError as e:
        raise ProblemError(422, f"invalid JSON request: {str(e)[:400]}") from e
    frames = np.stack([codecs.decode_png(f) for f in req.frames])
    try:
        past = np.asarray(req.past_actions, np.float32)
        actions = np.asarray(req.actions, np.float32)
    except ValueError as e:
        raise ProblemError(422, "actions must be a regular N×T×7 array of numbers") from e
    codecs.check_array(past, np.float32, name="past_actions")
    codecs.check_array(actions, np.float32, name="actions")
    return frames, past, actions


@router.post(
    "/predict",
    response_class=Response,
    responses={
        200: {
            "content": {
                NPZ: {"schema": {"type": "string", "format": "binary"}},
                "application/json": {"schema": PredictJSONResponse.model_json_schema()},
            }
        },
        413: {"description": "N×T beyond PREDICTOR_MAX_FRAMES"},
        415: {"description": "body neither application/x-npz nor application/json"},
        422: {"description": "bad shapes, dtypes, NaN/inf, undecodable body"},
        503: {"description": "the model is not loaded, or the predictor is busy"},
    },
    openapi_extra={
        "requestBody": {
            "content": {
                NPZ: {"schema": {"type": "string", "format": "binary"}},
                "application/json": {"schema": PredictJSONRequest.model_json_schema()},
            },
            "required": True,
        }
    },
)
async def predict(request: Request, engine: EngineDep) -> Response:
    """Predict N candidate videos of T frames from two history frames and actions (Eq. 5-7)."""
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    body = await request.body()
    if ctype == NPZ:
        h, w = engine.image_size
        most = (2 * h * w * 3) + (2 + engine.max_frames) * ACTION_DIM * 4
        arrays = codecs.decode_tensors(body, predict_spec(), max_bytes=most)
        frames, past, actions = arrays["frames"], arrays["past_actions"], arrays["actions"]
        if frames.shape[1:3] != (h, w):
            raise ProblemError(422, f"frames: expected 2×{h}×{w}×3, got {frames.shape}")
        out, ms = await _run(request, engine, frames, past, actions)
        return Response(
            codecs.encode_tensors({"frames": out}),
            media_type=NPZ,
            headers={"X-Predict-Ms": f"{ms:.1f}"},
        )
    if ctype == "application/json":
        out, ms = await _run(request, engine, *_decode_json(body))
        resp = PredictJSONResponse(
            frames=[[codecs.encode_png(f) for f in video] for video in out],
            mode=engine.mode,
            elapsed_ms=round(ms, 2),
        )
        return Response(resp.model_dump_json(), media_type="application/json")
    raise ProblemError(415, f"content-type must be {NPZ} or application/json, got {ctype!r}")


@router.get("/model", responses=problems(503))
async def model(engine: EngineDep) -> ModelInfo:
    """The served model: architecture, parameters, resolution, checkpoint hash, metrics."""
    return ModelInfo(**engine.info())


def create_app(settings: PredictorSettings | None = None) -> FastAPI:
    settings = settings or PredictorSettings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        def load() -> Engine:
            engine = Engine.load(
                settings.weights,
                threads=settings.threads,
                max_frames=settings.max_frames,
                mode=settings.mode,
                chunk=settings.chunk,
                rollout=settings.rollout,
                shards=settings.shards,
            )
            engine.warm_up(settings.warmup_candidates)  # before /readyz turns ready
            return engine

        try:
            app.state.engine = await to_thread.run_sync(load)
            log.info("model loaded", extra={"weights": str(settings.weights)})
        except (OSError, ValueError, RuntimeError, KeyError) as e:
            app.state.engine_error = f"cannot load weights {settings.weights}: {e}"
            log.error(app.state.engine_error)
        yield
        engine, app.state.engine = app.state.engine, None
        if engine is not None:
            engine.close()

    async def model_loaded(app: FastAPI) -> str | None:
        return None if app.state.engine is not None else (app.state.engine_error or "loading")

    app = create_service_app(
        "predictor",
        settings,
        routers=[router],
        readiness=[model_loaded],
        lifespan=lifespan,
        description=DESCRIPTION,
    )
    app.state.engine = None
    app.state.engine_error = None
    app.state.pending = 0
    metrics = app.state.metrics
    app.state.frames_total = metrics.counter("predictor_frames", "frames predicted")
    app.state.predict_seconds = metrics.histogram(
        "predictor_predict_seconds",
        "model time per /predict request",
        buckets=(0.01, 0.03, 0.1, 0.3, 0.6, 1, 2, 5, 10),
    )
    return app
