"""Evaluation harness: the paper's tables reproduced in simulation (``python -m services.eval``)."""
