"""Settings of the predictor service (environment prefix ``PREDICTOR_``)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.common.settings import ServiceSettings
from services.predictor.checkpoint import DEFAULT_WEIGHTS


class PredictorSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="PREDICTOR_", extra="ignore")

    port: int = 8002
    weights: Path = Field(default=DEFAULT_WEIGHTS, description="DMVFN-Act checkpoint (.pt)")
    threads: int = Field(
        default=2, ge=1, le=64, description="torch intra-op threads (shared out over the shards)"
    )
    shards: int = Field(
        default=2,
        ge=1,
        le=16,
        description="worker processes the candidates are split over (1: roll out in-process); "
        "faster than intra-op threads for this model (docs/predictor.md)",
    )
    mode: Literal["routed", "dense"] = Field(
        default="routed", description="routed: each sample runs only the blocks its route picks"
    )
    rollout: Literal["fast", "reference"] = Field(
        default="fast",
        description="fast: the serving rewrite of the rollout; reference: DMVFNAct.rollout "
        "(same function, kept to measure against)",
    )
    warmup_candidates: int = Field(
        default=64, ge=0, description="one rollout step of this many candidates at start (0: none)"
    )
    max_frames: int = Field(default=2048, ge=1, description="largest N×T per request (413)")
    chunk: int = Field(default=64, ge=1, le=1024, description="samples per sub-batch")
    max_pending: int = Field(
        default=8, ge=1, description="requests queued for the model before 503 + Retry-After"
    )
