"""``python -m services.planner`` — serve the planner service."""

from services.common.serve import serve
from services.planner.settings import PlannerSettings

serve("planner", "services.planner.app:create_app", PlannerSettings())
