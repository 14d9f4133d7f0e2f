"""Episode shards (written by :mod:`services.predictor.collect`) as training/evaluation windows.

A window at step ``j`` of an episode is what the predictor sees at run time (paper Eq. 5):
history O_{j-1}, O_j with the actions a_{j-1}, a_j that produced them, then K actions and the K
frames they produce. At ``j = 0`` the history repeats O_0 and the past actions are zeros, as at
the start of a planner episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

# Mirroring the image left-right is world y → −y (the camera sits on the x–z plane). Rotations
# are pseudo-vectors: (rx, ry, rz) → (−rx, ry, −rz).
MIRROR_ACTION = np.array([1, -1, 1, -1, 1, -1, 1], np.float32)


@dataclass
class Episodes:
    frames: np.ndarray  # uint8 [E, L+1, H, W, 3]
    actions: np.ndarray  # float32 [E, L, 7]
    ee: np.ndarray  # float32 [E, L+1, 3]
    K: np.ndarray  # float32 [3, 3]
    world_T_cam: np.ndarray  # float32 [4, 4]
    task: np.ndarray  # str [E]
    seed: np.ndarray  # int [E]
    policy: np.ndarray  # str [E]

    @property
    def steps(self) -> int:
        return int(self.actions.shape[1])

    def __len__(self) -> int:
        return int(self.frames.shape[0])


def load_episodes(root: Path, pattern: str = "*.npz") -> Episodes:
    """All shards under ``root`` (sorted, so the order is reproducible)."""
    paths = sorted(p for p in Path(root).glob(pattern) if not p.name.endswith(".tmp.npz"))
    if not paths:
        raise FileNotFoundError(f"no episode shards under {root}")
    parts: dict[str, list[np.ndarray]] = {}
    cam: dict[str, np.ndarray] = {}
    for p in paths:
        with np.load(p) as z:
            for k in ("frames", "actions", "ee", "task", "seed", "policy"):
                parts.setdefault(k, []).append(z[k])
            cam = {"K": z["K"], "world_T_cam": z["world_T_cam"]}
    lengths = {a.shape[1] for a in parts["actions"]}
    if len(lengths) != 1:
        raise ValueError(f"shards of different episode lengths {sorted(lengths)}")
    return Episodes(**{k: np.concatenate(v) for k, v in parts.items()}, **cam)


@dataclass
class Window:
    """A batch of windows as float tensors (frames NCHW in [0, 1])."""

    prev: Tensor  # [B, 3, H, W] O_{t-1}
    cur: Tensor  # [B, 3, H, W] O_t
    past: Tensor  # [B, 2, 7] a_{t-1}, a_t
    actions: Tensor  # [B, K, 7] a_{t+1..t+K}
    targets: Tensor  # [B, K, 3, H, W] O_{t+1..t+K}


def to_chw(frames: np.ndarray) -> Tensor:
    """uint8 [..., H, W, 3] → float [..., 3, H, W] in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(frames)).movedim(-1, -3).float().div_(255.0)


def gather_windows(ep: Episodes, e: np.ndarray, j: np.ndarray, k: int) -> tuple[np.ndarray, ...]:
    """Episode ``e`` and start ``j`` index arrays → (prev, cur, past, actions, targets)."""
    zeros = np.zeros((len(e), 1, 7), np.float32)
    padded = np.concatenate([np.repeat(zeros, 2, 1), ep.actions[e]], 1)  # a_{-1}=a_0=0
    past = np.stack([padded[np.arange(len(e)), j], padded[np.arange(len(e)), j + 1]], 1)
    acts = np.stack([ep.actions[e, j + i] for i in range(k)], 1)
    prev = ep.frames[e, np.maximum(j - 1, 0)]
    cur = ep.frames[e, j]
    targets = np.stack([ep.frames[e, j + 1 + i] for i in range(k)], 1)
    return prev, cur, past, acts, targets


class WindowSampler:
    """Random windows of ``k`` future steps, with optional left-right mirroring."""

    def __init__(self, ep: Episodes, k: int, seed: int = 0, mirror: bool = True) -> None:
        if not 1 <= k <= ep.steps:
            raise ValueError(f"k={k} must lie in [1, {ep.steps}]")
        self.ep, self.k, self.mirror = ep, k, mirror
        self.rng = np.random.default_rng(seed)

    def sample(self, batch: int) -> Window:
        e = self.rng.integers(0, len(self.ep), batch)
        j = self.rng.integers(0, self.ep.steps - self.k + 1, batch)
        prev, cur, past, acts, targets = gather_windows(self.ep, e, j, self.k)
        if self.mirror:
            flip = self.rng.random(batch) < 0.5
            prev, cur, targets = (x.copy() for x in (prev, cur, targets))
            prev[flip] = prev[flip, :, ::-1]
            cur[flip] = cur[flip, :, ::-1]
            targets[flip] = targets[flip, :, :, ::-1]
            past[flip] *= MIRROR_ACTION
            acts[flip] *= MIRROR_ACTION
        return Window(
            to_chw(prev),
            to_chw(cur),
            torch.from_numpy(past),
            torch.from_numpy(acts),
            to_chw(targets),
        )
