"""Settings of the vlm_gateway service (environment prefix ``GATEWAY_``).

API keys are never settings: each backend names the environment variable it reads the key from
(``GATEWAY_OPENAI_KEY_ENV=OPENAI_API_KEY``), so keys never appear in a settings dump or a log.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.common.settings import ServiceSettings
from services.vlm_gateway.scene import DEFAULT_VOCABULARY

QwenFormat = Literal["qwen_vl", "qwen2_vl", "qwen2_5_vl", "qwen3_vl"]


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

    # OpenAI-compatible chat completions (GPT-4V/4o, or any model behind vLLM)
    openai_base_url: str = "https://api.openai.com/v1"
    openai_model: str = "gpt-4o"
    openai_key_env: str = "OPENAI_API_KEY"
    openai_structured_output: bool = True
    openai_image_detail: Literal["low", "high", "auto"] = "auto"
    temperature: float = Field(default=0.0, ge=0, le=2)
    max_tokens: int = Field(default=512, ge=16)

    # Qwen-VL behind an OpenAI-compatible server (vLLM); the key is optional there
    qwen_base_url: str = "http://127.0.0.1:8010/v1"
    qwen_model: str = "Qwen/Qwen2.5-VL-7B-Instruct"
    qwen_key_env: str = Field(default="", description="empty: the server needs no key")
    qwen_format: QwenFormat = "qwen2_5_vl"
    qwen_min_pixels: int = Field(default=4 * 28 * 28, ge=28 * 28)
    qwen_max_pixels: int = Field(default=16384 * 28 * 28, ge=28 * 28)

    # DINO-X cloud detection API
    dinox_base_url: str = "https://api.deepdataspace.com"
    dinox_model: str = "DINO-X-1.0"
    dinox_key_env: str = "DINOX_API_TOKEN"
    dinox_poll_s: float = Field(default=0.5, gt=0)
    dinox_deadline_s: float = Field(default=60.0, gt=0)
    dinox_iou_threshold: float = Field(default=0.8, ge=0, le=1)

    def backend_for(self, endpoint: str) -> str:
        chosen: str | None = getattr(self, f"{endpoint}_backend", None)
        return chosen or self.backend
