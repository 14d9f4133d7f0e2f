"""FastAPI app of the sim service."""

from __future__ import annotations

from fastapi import FastAPI

from services.common.service import create_service_app
from services.sim.settings import SimSettings

DESCRIPTION = "PyBullet Franka Panda simulator: tasks, cameras, success checks, oracle rollouts."


def create_app(settings: SimSettings | None = None) -> FastAPI:
    settings = settings or SimSettings()
    return create_service_app(
        "sim",
        settings,
        description=DESCRIPTION,
    )
