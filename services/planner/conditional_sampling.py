"""Conditional action sampling (paper §3.1, Eqs. 1-3), all N×T×7 candidates as one tensor.

Action layout ``[dx, dy, dz, rx, ry, rz, g]`` (:class:`services.common.schemas.Action`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

MOTION = slice(0, 6)  # dx..rz
GRIPPER = 6


def mu_vlm(direction: torch.Tensor, w_m: float, w_r: float) -> torch.Tensor:
    """Eq. 2: μ_VLM = w_m·{d̂x, d̂y, d̂z} ∪ w_r·{r̂x, r̂y, r̂z} ∪ {g} from the φs answer [7]."""
    d = direction.to(torch.float32).reshape(7)
    scale = torch.tensor([w_m] * 3 + [w_r] * 3 + [1.0], dtype=torch.float32)
    return d * scale


def blend_mean(
    mu_vlm_t: torch.Tensor, mu_sub: torch.Tensor | None, w_vlm: float, w_sub: float
) -> torch.Tensor:
    """Eq. 3: μ_t = w_VLM·μ_VLM + w_sub·μ_sub.

    Before the first step there is no previous plan, so μ_sub := μ_VLM. The gripper entry is a
    probability of closing, so it is the weighted *average* (divided by w_VLM + w_sub) and stays
    in [0, 1] whatever the weights. A tie (0.5: the VLM and the warm start disagree with equal
    weight) goes to the VLM — the fresh observation wins; otherwise a closed gripper could never
    reopen, since the warm start of a closed plan says "closed" again.
    """
    sub = mu_vlm_t if mu_sub is None else mu_sub.to(torch.float32).reshape(7)
    mu = w_vlm * mu_vlm_t + w_sub * sub
    total = w_vlm + w_sub
    g = (w_vlm * mu_vlm_t[GRIPPER] + w_sub * sub[GRIPPER]) / total if total > 0 else 0.0
    mu[GRIPPER] = mu_vlm_t[GRIPPER] if abs(float(g) - 0.5) < 1e-6 else g
    return mu


def hold_height_path(mu: torch.Tensor, dz_m: float, w_m: float, horizon: int) -> torch.Tensor:
    """μ_t over the horizon [T, 7]: each step's height step is what is left of the way to φC's
    aim height (at most ``w_m``), so the mean sequence reaches that height and holds it. One
    such step for all T (the mean of Eq. 2, [7]) climbs T times as far, and Eq. 12, which
    measures the whole path to the aim, then ranks every candidate that climbs less as better:
    the chosen first steps end up below μ_t's, and a sweep sinks (docs/planner.md, "The mean's
    height over the horizon"). Its first step is the way to the aim clipped to ``w_m``."""
    out = mu.to(torch.float32).reshape(1, 7).repeat(horizon, 1)
    left = float(dz_m)
    for k in range(horizon):
        step = max(-w_m, min(w_m, left))
        out[k, 2], left = step, left - step
    return out


@dataclass(frozen=True)
class SamplingConfig:
    num_samples: int  # N
    horizon: int  # T
    sigma: tuple[float, float, float, float, float, float]  # Σ diagonal std of dx..rz
    max_step_m: float
    max_rot_rad: float
    noise: Literal["correlated", "independent"] = "correlated"
    beta: float = 0.5
    gripper: Literal["hold", "bernoulli"] = "hold"
    gripper_flip_p: float = 0.1
    include_mean: bool = True


def correlated_noise(eps: torch.Tensor, beta: float) -> torch.Tensor:
    """n_t = β·n_{t-1} + (1-β)·ε_t (VP²) over axis 1 of ``eps`` [N, T, D], without a time loop.

    Written as n = L·ε with L[t, s] = (1-β)·β^(t-s) (s ≤ t), then each step is rescaled to unit
    marginal std so that Σ stays the per-step covariance and only the correlation changes.
    """
    t = eps.shape[1]
    idx = torch.arange(t, dtype=torch.float32)
    lag = idx[:, None] - idx[None, :]
    L = torch.where(lag >= 0, (1 - beta) * beta ** lag.clamp(min=0), torch.zeros(()))
    L = L / L.pow(2).sum(dim=1, keepdim=True).sqrt()
    return torch.einsum("ts,nsd->ntd", L, eps)


def sample_sequences(
    mu: torch.Tensor, cfg: SamplingConfig, generator: torch.Generator
) -> torch.Tensor:
    """N sequences of T actions ~ N(μ_t, Σ), clipped to the action limits → [N, T, 7].

    Translation and rotation are clipped by their norm, exactly as the sim clips what it executes,
    so the predictor sees the actions that will really run.

    ``mu`` is [7] (the same mean at every step) or [T, 7]. Candidate 0 is the noiseless mean
    sequence when ``include_mean`` (the sampler then never does worse than its own mean). The
    gripper is not Gaussian: ``hold`` gives every candidate g = [μ_g ≥ 0.5]; ``bernoulli`` draws
    one g per sequence with p = μ_g kept within [flip_p, 1 - flip_p], held over the T steps so a
    candidate never chatters.
    """
    n, t = cfg.num_samples, cfg.horizon
    mean = mu.to(torch.float32).expand(t, 7) if mu.ndim == 1 else mu.to(torch.float32)
    eps = torch.randn((n, t, 6), generator=generator)
    noise = correlated_noise(eps, cfg.beta) if cfg.noise == "correlated" else eps
    if cfg.include_mean:
        noise[0] = 0.0
    seq = torch.empty((n, t, 7), dtype=torch.float32)
    seq[..., MOTION] = mean[None, :, MOTION] + noise * torch.tensor(cfg.sigma)
    seq[..., 0:3] = clip_norm(seq[..., 0:3], cfg.max_step_m)
    seq[..., 3:6] = clip_norm(seq[..., 3:6], cfg.max_rot_rad)
    p = mean[0, GRIPPER].clamp(0.0, 1.0)
    if cfg.gripper == "hold":
        g = (p >= 0.5).to(torch.float32).expand(n)
    else:
        p = p.clamp(cfg.gripper_flip_p, 1 - cfg.gripper_flip_p)
        g = torch.bernoulli(p.expand(n), generator=generator)
        if cfg.include_mean:
            g[0] = (mean[0, GRIPPER] >= 0.5).to(torch.float32)
    seq[..., GRIPPER] = g[:, None].expand(n, t)
    return seq


def clip_norm(v: torch.Tensor, limit: float) -> torch.Tensor:
    """Scale vectors [..., 3] longer than ``limit`` back onto it, as the sim does per step."""
    norm = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    return v * torch.clamp(limit / norm.clamp(min=1e-12), max=1.0)


def mu_sub_from_best(best: torch.Tensor) -> torch.Tensor:
    """Warm start (§3.3, Alg. 1 last line): global mean pooling of a*_{t+2..t+T} → μ_sub [7].

    ``best`` is the *selected* sequence [T, 7] (the authors' code pooled sample 0 by mistake);
    with T = 1 nothing remains, so the executed action itself is the warm start.
    """
    rest = best[1:] if best.shape[0] > 1 else best
    return rest.mean(dim=0)
