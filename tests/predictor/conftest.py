"""Fixtures: a small randomly initialised DMVFN-Act saved as a real checkpoint file.

Serving-contract tests use it (fast, 32×32); it is a test of the contract, not of quality.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from services.predictor import checkpoint
from services.predictor.model import DMVFNAct, ModelConfig

torch.set_num_threads(1)  # tiny tensors: extra threads only spin on a shared CPU

SMALL = ModelConfig(
    name="test-small", widths=(16, 16, 16, 16, 16, 16, 8, 8, 8), image_size=(32, 32)
)


def randomised(config: ModelConfig = SMALL, seed: int = 0) -> DMVFNAct:
    """A model whose blocks produce visible flows (the fresh init is close to copy-last)."""
    torch.manual_seed(seed)
    model = DMVFNAct(config)
    with torch.no_grad():
        for block in model.blocks:
            block.lastconv.weight.mul_(20.0)
    return model.eval()


@pytest.fixture(scope="session")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("weights") / "small.pt"
    checkpoint.save(path, randomised(), training={"steps": 0, "note": "random init for tests"})
    return path


@pytest.fixture
def history() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)
    past = rng.normal(0, 0.02, (2, 7)).astype(np.float32)
    return frames, past


def candidate_actions(n: int, t: int, seed: int = 1) -> np.ndarray:
    a = np.random.default_rng(seed).normal(0, 0.03, (n, t, 7)).astype(np.float32)
    a[..., 6] = (a[..., 6] > 0).astype(np.float32)
    return a
