"""The serving engine: a loaded DMVFN-Act, input checks, and one model call at a time.

No web framework here: the app turns :class:`RequestError` into problem+json and runs
:meth:`Engine.predict` in a worker thread, so the event loop keeps answering health checks.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from services.common.schemas import ACTION_DIM
from services.predictor import checkpoint, kernels
from services.predictor.fast_rollout import FastRollout
from services.predictor.model import ROUTE_MODES, DMVFNAct, parameter_count
from services.predictor.shards import ShardError, ShardPool

Rollout = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, str, int], torch.Tensor]
# How a rollout is evaluated; both compute the same function of the same weights (to ~1e-6).
ROLLOUTS: dict[str, Callable[[DMVFNAct], Rollout]] = {
    "fast": lambda model: FastRollout(model).rollout,
    "reference": lambda model: model.rollout,
}


def to_uint8_nhwc(video: torch.Tensor) -> torch.Tensor:
    """[N, T, 3, H, W] in [0, 1] → uint8 [N, T, H, W, 3] (one compiled pass where built)."""
    kernel = kernels.module()
    if kernel is not None and video.is_contiguous():
        out: torch.Tensor = kernel.to_uint8_nhwc(video)
        return out
    return (video.permute(0, 1, 3, 4, 2) * 255.0).round_().clamp_(0, 255).to(torch.uint8)


class RequestError(ValueError):
    """An input the model cannot take; ``status`` is the HTTP status to answer with."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


@dataclass
class Engine:
    model: DMVFNAct
    meta: dict[str, Any]
    weights: Path
    threads: int = 2
    max_frames: int = 2048
    mode: str = "routed"
    chunk: int = 64
    rollout: str = "fast"
    shards: int = 1  # > 1: candidates split over this many worker processes (shards.py)
    sha256: str = ""
    metrics: dict[str, Any] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _rollout: Rollout = field(init=False, repr=False)
    _pool: ShardPool | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.mode not in ROUTE_MODES:
            raise ValueError(f"mode must be one of {sorted(ROUTE_MODES)}, got {self.mode!r}")
        if self.rollout not in ROLLOUTS:
            raise ValueError(f"rollout must be one of {sorted(ROLLOUTS)}, got {self.rollout!r}")
        if self.shards < 1:
            raise ValueError(f"shards must be at least 1, got {self.shards}")
        torch.set_num_threads(self.threads)
        self._rollout = ROLLOUTS[self.rollout](self.model)
        if self.shards > 1:  # the threads are shared out: one worker per shard
            per_shard = {"threads": max(1, self.threads // self.shards), "mode": self.mode,
                         "chunk": self.chunk, "rollout": self.rollout,
                         "max_frames": self.max_frames}  # fmt: skip
            self._pool = ShardPool(self.shards, self.weights, per_shard)

    @classmethod
    def load(cls, weights: Path, **kw: Any) -> Engine:
        model, meta = checkpoint.load_model(weights)
        metrics_path = weights.with_suffix(".metrics.json")
        metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else {}
        return cls(
            model, meta, weights, sha256=checkpoint.sha256_file(weights), metrics=metrics, **kw
        )

    @property
    def image_size(self) -> tuple[int, int]:
        h, w = self.model.config.image_size
        return int(h), int(w)

    def check(self, frames: np.ndarray, past: np.ndarray, actions: np.ndarray) -> None:
        """Shapes beyond what the codec spec checks: resolution, N×T limit, non-empty."""
        h, w = self.image_size
        if frames.shape != (2, h, w, 3):
            raise RequestError(
                422,
                f"frames: expected shape 2×{h}×{w}×3 (the model's resolution), got {frames.shape}",
            )
        if past.shape != (2, ACTION_DIM):
            raise RequestError(422, f"past_actions: expected shape 2×7, got {past.shape}")
        if actions.ndim != 3 or actions.shape[2] != ACTION_DIM:
            raise RequestError(422, f"actions: expected shape N×T×7, got {actions.shape}")
        n, t = actions.shape[:2]
        if n < 1 or t < 1:
            raise RequestError(422, f"actions: N and T must be at least 1, got {n}×{t}")
        if n * t > self.max_frames:
            raise RequestError(
                413, f"N×T = {n}×{t} = {n * t} frames exceeds the limit of {self.max_frames}"
            )

    def predict(self, frames: np.ndarray, past: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """uint8 [2, H, W, 3], float32 [2, 7], float32 [N, T, 7] → uint8 [N, T, H, W, 3]."""
        self.check(frames, past, actions)
        if self._pool is not None:
            with self._lock:
                try:
                    return self._pool.predict(
                        np.ascontiguousarray(frames, np.uint8),
                        np.ascontiguousarray(past, np.float32),
                        np.ascontiguousarray(actions, np.float32),
                    )
                except ShardError as e:
                    raise RequestError(503, str(e)) from e
        x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float() / 255.0
        pa = torch.from_numpy(np.ascontiguousarray(past, np.float32))
        acts = torch.from_numpy(np.ascontiguousarray(actions, np.float32))
        with self._lock:  # one rollout at a time: the threads are the model's, not the callers'
            video = self._rollout(x, pa, acts, self.mode, self.chunk)
        return to_uint8_nhwc(video).numpy()

    def close(self) -> None:
        """Stop the shard workers (a no-op without shards)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def warm_up(self, candidates: int) -> None:
        """One rollout step of ``candidates`` samples, so that the first request does not pay
        for creating the convolution primitives of that batch size."""
        if candidates > 0:
            h, w = self.image_size
            n = min(candidates, self.max_frames)
            self.predict(
                np.zeros((2, h, w, 3), np.uint8),
                np.zeros((2, ACTION_DIM), np.float32),
                np.zeros((n, 1, ACTION_DIM), np.float32),
            )

    def timed_predict(
        self, frames: np.ndarray, past: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, float]:
        t0 = time.perf_counter()
        out = self.predict(frames, past, actions)
        return out, (time.perf_counter() - t0) * 1000.0

    def info(self) -> dict[str, Any]:
        cfg = self.model.config
        return {
            "config_name": cfg.name,
            "widths": list(cfg.widths),
            "scales": list(cfg.scales),
            "parameters": parameter_count(self.model),
            "image_size": list(self.image_size),
            "mode": self.mode,
            "rollout": self.rollout,
            "threads": self.threads,
            "shards": self.shards,
            "max_frames": self.max_frames,
            "checkpoint": self.weights.name,
            "checkpoint_sha256": self.sha256,
            "training": dict(self.meta.get("training", {})),
            "metrics": self.metrics,
        }
