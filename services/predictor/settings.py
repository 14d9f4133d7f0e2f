"""Settings of the predictor service (environment prefix ``PREDICTOR_``)."""

from __future__ import annotations

from pydantic_settings import SettingsConfigDict

from services.common.settings import ServiceSettings


class PredictorSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="PREDICTOR_", extra="ignore")

    port: int = 8002
