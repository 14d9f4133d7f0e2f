"""Settings of the sim service (environment prefix ``SIM_``)."""

from __future__ import annotations

from pydantic_settings import SettingsConfigDict

from services.common.settings import ServiceSettings


class SimSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="SIM_", extra="ignore")

    port: int = 8003
