"""Training loss of DMVFN-Act: Laplacian-pyramid L1 over every block's output (DMVFN, no VGG)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

_G1 = torch.tensor([1.0, 4.0, 6.0, 4.0, 1.0]) / 16.0
GAUSS_5x5 = (_G1[:, None] * _G1[None, :])[None, None]


def _blur(x: Tensor) -> Tensor:
    c = x.shape[1]
    k = GAUSS_5x5.to(x).expand(c, 1, 5, 5)
    return F.conv2d(F.pad(x, (2, 2, 2, 2), mode="reflect"), k, groups=c)


def laplacian_pyramid(x: Tensor, levels: int) -> list[Tensor]:
    """Band-pass images, finest first, then the low-pass residual."""
    bands = []
    for _ in range(levels - 1):
        down = _blur(x)[:, :, ::2, ::2]
        up = F.interpolate(down, size=x.shape[-2:], mode="bilinear", align_corners=False)
        bands.append(x - up)
        x = down
    bands.append(x)
    return bands


def lap_loss(pred: Tensor, target: Tensor, levels: int = 4) -> Tensor:
    """Σ_levels mean |L_k(pred) − L_k(target)|: weighs edges (the arm's outline) like blobs."""
    both = laplacian_pyramid(torch.cat((pred, target), 0), levels)
    n = pred.shape[0]
    return sum((F.l1_loss(b[:n], b[n:]) for b in both), pred.new_zeros(()))


def block_weights(n_blocks: int, decay: float = 0.8) -> list[float]:
    """DMVFN: block i's output weighs decay^(n−1−i), so the last block counts most."""
    return [decay ** (n_blocks - 1 - i) for i in range(n_blocks)]


def dmvfn_loss(outputs: list[Tensor], target: Tensor, levels: int = 4) -> Tensor:
    """Σ_i 0.8^(8−i)·LapLoss(out_i, gt) over the 9 block outputs."""
    ws = block_weights(len(outputs))
    return sum(
        (w * lap_loss(o, target, levels) for w, o in zip(ws, outputs, strict=True)),
        target.new_zeros(()),
    )
