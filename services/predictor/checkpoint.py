"""Checkpoints: full training state (resumable) and the slim weights file that ships."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import torch

from services.predictor.model import DMVFNAct, ModelConfig

DEFAULT_WEIGHTS = Path(__file__).parent / "weights" / "dmvfn_act_lean_64.pt"


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save(path: Path, model: DMVFNAct, **extra: Any) -> None:
    """Write atomically (temp file + rename) so a kill mid-save never leaves a broken file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save({"config": model.config.to_dict(), "model": model.state_dict(), **extra}, tmp)
    tmp.replace(path)


def load_state(path: Path) -> dict[str, Any]:
    state: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=True)
    if "config" not in state or "model" not in state:
        raise ValueError(f"{path} is not a DMVFN-Act checkpoint (no config/model)")
    return state


def load_model(path: Path) -> tuple[DMVFNAct, dict[str, Any]]:
    """The model in eval mode and the checkpoint's metadata (training info, metrics)."""
    state = load_state(path)
    model = DMVFNAct(ModelConfig.from_dict(state["config"]))
    model.load_state_dict(state["model"])
    model.eval()
    meta = {k: v for k, v in state.items() if k not in ("model", "optimizer", "scheduler")}
    return model, meta
