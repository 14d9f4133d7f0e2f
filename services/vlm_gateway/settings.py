"""Settings of the vlm_gateway service (environment prefix ``GATEWAY_``).

API keys are never settings: each backend names the environment variable it reads the key from
(``GATEWAY_OPENAI_KEY_ENV=OPENAI_API_KEY``), so keys never appear in a settings dump or a log.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from services.common.settings import ServiceSettings
from services.vlm_gateway.hosts import HOSTS, Host
from services.vlm_gateway.scene import DEFAULT_VOCABULARY

QwenFormat = Literal["qwen_vl", "qwen2_vl", "qwen2_5_vl", "qwen3_vl"]
ImageDetail = Literal["low", "high", "auto"]


class GatewaySettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="GATEWAY_", extra="ignore")

    port: int = 8001

    # which backend answers each endpoint: a name, or a chain "reasoner>locator"
    backend: str = Field(default="local", description="default for every endpoint")
    direction_backend: str | None = None
    localize_backend: str | None = None
    switch_backend: str | None = None
    decompose_backend: str | None = None
    detect_backend: str | None = None
    fallback_backend: str | None = Field(
        default=None, description='answer with this backend when the chosen one fails ("local")'
    )
    prompt_versions: dict[str, int] = Field(
        default_factory=dict, description='pin template versions, e.g. {"direction": 1}'
    )
    vocabulary_path: Path = DEFAULT_VOCABULARY

    # cache
    cache_ttl_s: float = Field(default=3600.0, gt=0)
    cache_namespace: str = Field(default="vlmgw:v1", min_length=1)
    cache_lru_entries: int = Field(default=4096, ge=1)
    cache_l1_entries: int = Field(
        default=1024, ge=0, description="in-process LRU in front of Redis (0: none)"
    )
    redis_timeout_s: float = Field(default=0.25, gt=0)
    redis_cooldown_s: float = Field(
        default=5.0, gt=0, description="after a Redis failure, skip it this long (then one trial)"
    )

    # input limits (413 beyond the size limits, 422 for what does not decode or is too long)
    max_image_bytes: int = Field(default=8 * 1024 * 1024, ge=1024)
    max_image_pixels: int = Field(default=2048 * 2048, ge=64)
    max_image_side: int = Field(default=4096, ge=8)
    max_text_chars: int = Field(default=2000, ge=1)

    # upstream reliability
    upstream_timeout_s: float = Field(default=60.0, gt=0)
    upstream_retries: int = Field(default=3, ge=0, le=10)
    upstream_backoff_s: float = Field(default=0.5, ge=0)
    upstream_max_backoff_s: float = Field(default=8.0, ge=0)
    upstream_max_retry_after_s: float = Field(default=30.0, ge=0)
    breaker_threshold: int = Field(default=5, ge=1)
    breaker_reset_s: float = Field(default=30.0, gt=0)

    # OpenAI-compatible chat completions: a host preset (hosts.py), each value overridable
    openai_host: str = Field(default="openai", description="preset of hosts.HOSTS")
    openai_base_url: str | None = None
    openai_model: str | None = None
    openai_key_env: str | None = Field(default=None, description="empty: the server needs none")
    openai_structured_output: bool = True
    openai_image_detail: ImageDetail | None = Field(
        default=None, description="None: the preset's (only OpenAI's host sends one)"
    )
    openai_reasoning: bool | None = Field(
        default=None, description="reasoning-model rules; None: decided by the model's family"
    )
    reasoning_effort: Literal["minimal", "low", "medium", "high"] | None = None
    temperature: float = Field(default=0.0, ge=0, le=2)
    max_tokens: int = Field(default=512, ge=16)
    max_completion_tokens: int = Field(
        default=4096, ge=16, description="reasoning models: the budget includes reasoning tokens"
    )

    # Qwen-VL behind an OpenAI-compatible server: a host preset, each value overridable
    qwen_host: str = Field(default="vllm", description="preset of hosts.HOSTS")
    qwen_base_url: str | None = None
    qwen_model: str | None = None
    qwen_key_env: str | None = None
    qwen_image_detail: ImageDetail | None = None
    qwen_format: QwenFormat = "qwen2_5_vl"
    qwen_min_pixels: int | None = Field(default=None, ge=28 * 28)
    qwen_max_pixels: int | None = Field(default=None, ge=28 * 28)

    # DINO-X cloud detection API
    dinox_base_url: str = "https://api.deepdataspace.com"
    dinox_model: str = "DINO-X-1.0"
    dinox_key_env: str = "DINOX_API_TOKEN"
    dinox_poll_s: float = Field(default=0.5, gt=0)
    dinox_deadline_s: float = Field(default=60.0, gt=0)
    dinox_iou_threshold: float = Field(default=0.8, ge=0, le=1)
    dinox_max_side: int = Field(
        default=1536, ge=64, description="longer sides are downscaled first, as the DINO-X SDK does"
    )

    @field_validator("openai_host", "qwen_host")
    @classmethod
    def _known_host(cls, v: str) -> str:
        if v not in HOSTS:
            raise ValueError(f"unknown host preset {v!r}; presets: {', '.join(sorted(HOSTS))}")
        return v

    def upstream_host(self, backend: str) -> Host:
        """The preset of ``backend`` ("openai" or "qwen") with the values set by hand over it."""
        preset = HOSTS[getattr(self, f"{backend}_host")]
        fields = ("base_url", "key_env", "model", "image_detail", "min_pixels", "max_pixels")
        given = {f: getattr(self, f"{backend}_{f}", None) for f in fields}
        return replace(preset, **{f: v for f, v in given.items() if v is not None})

    def backend_for(self, endpoint: str) -> str:
        chosen: str | None = getattr(self, f"{endpoint}_backend", None)
        return chosen or self.backend
