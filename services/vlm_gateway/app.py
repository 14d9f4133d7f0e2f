"""FastAPI app of the vlm_gateway service."""

from __future__ import annotations

from fastapi import FastAPI

from services.common.service import create_service_app
from services.vlm_gateway.settings import GatewaySettings

DESCRIPTION = (
    "VLM gateway: the paper's prompts over OpenAI/Qwen/DINO-X/local backends, cached in Redis."
)


def create_app(settings: GatewaySettings | None = None) -> FastAPI:
    settings = settings or GatewaySettings()
    return create_service_app(
        "vlm_gateway",
        settings,
        description=DESCRIPTION,
    )
