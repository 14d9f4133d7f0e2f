"""Run a service app under uvicorn with its own settings (``python -m services.<name>``)."""

from __future__ import annotations

import uvicorn

from services.common.logging import configure_logging
from services.common.settings import ServiceSettings


def serve(name: str, factory: str, settings: ServiceSettings) -> None:
    configure_logging(name, settings.log_level)
    uvicorn.run(
        factory,
        factory=True,
        host=settings.host,
        port=settings.port,
        log_config=None,
        access_log=False,
        timeout_graceful_shutdown=5,
    )
