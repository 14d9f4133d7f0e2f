"""VLMPC services: sim, vlm_gateway, predictor, planner, and their shared contracts (common)."""
