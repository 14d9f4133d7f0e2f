"""``python -m services.predictor`` — serve the predictor service."""

from services.common.serve import serve
from services.predictor.settings import PredictorSettings

serve("predictor", "services.predictor.app:create_app", PredictorSettings())
