"""``python -m services.sim`` — serve the sim service."""

from services.common.serve import serve
from services.sim.settings import SimSettings

serve("sim", "services.sim.app:create_app", SimSettings())
