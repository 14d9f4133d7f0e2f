"""FastAPI app of the predictor service."""

from __future__ import annotations

from fastapi import FastAPI

from services.common.service import create_service_app
from services.predictor.settings import PredictorSettings

DESCRIPTION = "DMVFN-Act action-conditioned video prediction on the CPU."


def create_app(settings: PredictorSettings | None = None) -> FastAPI:
    settings = settings or PredictorSettings()
    return create_service_app(
        "predictor",
        settings,
        description=DESCRIPTION,
    )
