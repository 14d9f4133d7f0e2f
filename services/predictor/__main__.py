"""``python -m services.predictor`` — serve the predictor service."""

import os

# Sleeping OpenMP workers (unless the caller chose): on a shared CPU spinning workers whose
# partner thread was descheduled waste their time slices (measured 12x slower). Before torch.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from services.common.serve import serve
from services.predictor.settings import PredictorSettings

serve("predictor", "services.predictor.app:create_app", PredictorSettings())
