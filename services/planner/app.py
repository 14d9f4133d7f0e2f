"""FastAPI app of the planner service."""

from __future__ import annotations

from fastapi import FastAPI

from services.common.service import create_service_app
from services.planner.settings import PlannerSettings

DESCRIPTION = "VLMPC and Traj-VLMPC planning, episodes and traces."


def create_app(settings: PlannerSettings | None = None) -> FastAPI:
    settings = settings or PlannerSettings()
    return create_service_app("planner", settings, description=DESCRIPTION)
