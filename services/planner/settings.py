"""Settings of the planner service (environment prefix ``PLANNER_``)."""

from __future__ import annotations

from pydantic_settings import SettingsConfigDict

from services.common.settings import ServiceSettings


class PlannerSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="PLANNER_", extra="ignore")

    port: int = 8000
