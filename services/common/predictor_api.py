"""Wire contracts of the predictor service (``/predict``, ``/model``) and its typed async client.

``POST /predict`` takes the history and the candidate actions of paper Eq. 5–7 and answers the
predicted videos:

* binary (the fast path): body ``application/x-npz`` with ``frames`` uint8 [2, H, W, 3]
  (O_{t-1}, O_t), ``past_actions`` float32 [2, 7] (a_{t-1}, a_t) and ``actions`` float32
  [N, T, 7]; answer ``application/x-npz`` with ``frames`` uint8 [N, T, H, W, 3];
* JSON (small requests): :class:`PredictJSONRequest` → :class:`PredictJSONResponse`, frames as
  base64 PNG.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import Field

from services.common import codecs
from services.common.http import ServiceClient
from services.common.schemas import ACTION_DIM, ActionValue, PngB64, Strict

ActionRow = Annotated[list[ActionValue], Field(min_length=ACTION_DIM, max_length=ACTION_DIM)]


def predict_spec(height: int | None = None, width: int | None = None) -> codecs.TensorSpec:
    """The arrays of a binary ``/predict`` body and their dtypes/shapes (``None`` = any)."""
    return {
        "frames": (np.uint8, (2, height, width, 3)),
        "past_actions": (np.float32, (2, ACTION_DIM)),
        "actions": (np.float32, (None, None, ACTION_DIM)),
    }


class PredictJSONRequest(Strict):
    """The JSON variant of ``/predict`` (the binary one is faster for many candidates)."""

    frames: list[PngB64] = Field(min_length=2, max_length=2, description="O_{t-1}, O_t")
    past_actions: list[ActionRow] = Field(min_length=2, max_length=2, description="a_{t-1}, a_t")
    actions: list[list[ActionRow]] = Field(min_length=1, description="[N][T][7] candidates")


class PredictJSONResponse(Strict):
    frames: list[list[PngB64]] = Field(description="[N][T] predicted frames, base64 PNG")
    mode: str
    elapsed_ms: float


class ModelInfo(Strict):
    """``GET /model``: what is being served."""

    architecture: str = "DMVFN-Act"
    config_name: str
    widths: list[int]
    scales: list[int]
    parameters: int
    image_size: list[int] = Field(description="[H, W] the model takes and returns")
    mode: str = Field(description="routed (per-sample block skipping) or dense")
    rollout: str = Field(default="reference", description="fast or reference evaluation")
    threads: int
    shards: int = Field(default=1, description="worker processes the candidates are split over")
    max_frames: int = Field(description="largest N×T accepted (413 beyond)")
    checkpoint: str
    checkpoint_sha256: str
    training: dict[str, Any] = Field(default_factory=dict)
    metrics: dict[str, Any] = Field(default_factory=dict, description="held-out evaluation")


class PredictorError(Exception):
    """A non-2xx answer of the predictor, with its problem+json body."""

    def __init__(self, status: int, problem: dict[str, Any]) -> None:
        super().__init__(f"predictor answered {status}: {problem.get('detail')}")
        self.status = status
        self.problem = problem


class PredictorClient(ServiceClient):
    """Typed async client (``async with PredictorClient(url) as p: await p.predict(...)``)."""

    error = PredictorError
    retry_post = True  # /predict has no side effects, so a POST may be retried like a GET

    async def predict(
        self, history_frames: np.ndarray, past_actions: np.ndarray, actions: np.ndarray
    ) -> np.ndarray:
        """uint8 [2, H, W, 3], float32 [2, 7], float32 [N, T, 7] → uint8 [N, T, H, W, 3]."""
        body = codecs.encode_tensors(
            {
                "frames": np.asarray(history_frames, np.uint8),
                "past_actions": np.asarray(past_actions, np.float32),
                "actions": np.asarray(actions, np.float32),
            }
        )
        r = await self._call(
            "POST", "/predict", content=body, headers={"content-type": codecs.NPZ_MEDIA_TYPE}
        )
        n, t = np.shape(actions)[:2]
        h, w = np.shape(history_frames)[1:3]
        spec = {"frames": (np.uint8, (n, t, h, w, 3))}
        out = codecs.decode_tensors(r.content, spec, max_bytes=None)
        return out["frames"]

    async def predict_json(self, request: PredictJSONRequest) -> PredictJSONResponse:
        r = await self._call("POST", "/predict", json=request.model_dump())
        return PredictJSONResponse.model_validate(r.json())

    async def model(self) -> ModelInfo:
        return ModelInfo.model_validate((await self._call("GET", "/model")).json())
