"""``python -m services.vlm_gateway`` — serve the vlm_gateway service."""

from services.common.serve import serve
from services.vlm_gateway.settings import GatewaySettings

serve("vlm_gateway", "services.vlm_gateway.app:create_app", GatewaySettings())
