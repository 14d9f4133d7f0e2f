"""GMM trajectory sampling (paper §4.1), all J candidates at once as tensors.

Kernel centres ``P_m = P_init + λ_m (P_end − P_init)``, ``λ_m ~ U(0, 1)`` (Eq. 4.3); the mixture
``p = Σ_m 1/M · N(P_m, σ_r² I)`` (Eq. 4.4); per candidate ``N_sub`` points drawn from it (Eq. 4.5),
ordered along the segment by their projection onto it, joined to the start and the end, and
linearly interpolated to ``N_T`` points evenly spaced by arc length (Eq. 4.6).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

EPS = 1e-9


@dataclass(frozen=True)
class TrajectorySet:
    centers: torch.Tensor  # (M, 3) kernel centres P_m
    lambdas: torch.Tensor  # (M,) λ_m
    samples: torch.Tensor  # (J, N_sub, 3) ordered sub-points
    points: torch.Tensor  # (J, N_T, 3) candidate trajectories T^j


def kernel_centers(
    p_init: torch.Tensor, p_end: torch.Tensor, n_kernels: int, gen: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """``P_m = P_init + λ_m (P_end − P_init)``, λ_m ~ U(0, 1)  (Eq. 4.3)."""
    lam = torch.rand(n_kernels, generator=gen, dtype=p_init.dtype)
    return p_init + lam[:, None] * (p_end - p_init), lam


def resample_by_arclength(poly: torch.Tensor, n_points: int) -> torch.Tensor:
    """Polylines (J, K, 3) → (J, n_points, 3), evenly spaced along each one's length."""
    seg = poly[:, 1:] - poly[:, :-1]  # (J, K-1, 3)
    seg_len = seg.norm(dim=-1)  # (J, K-1)
    cum = torch.cat([torch.zeros_like(seg_len[:, :1]), seg_len.cumsum(dim=1)], dim=1)  # (J, K)
    total = cum[:, -1:]  # (J, 1)
    s = torch.linspace(0.0, 1.0, n_points, dtype=poly.dtype)[None, :] * total  # (J, n)
    idx = torch.searchsorted(cum.contiguous(), s.contiguous(), right=True) - 1
    idx = idx.clamp(0, seg.shape[1] - 1)
    start = torch.gather(poly, 1, idx[..., None].expand(-1, -1, 3))
    step = torch.gather(seg, 1, idx[..., None].expand(-1, -1, 3))
    frac = (s - torch.gather(cum, 1, idx)) / torch.gather(seg_len, 1, idx).clamp_min(EPS)
    return start + frac.clamp(0.0, 1.0)[..., None] * step


def gmm_trajectories(
    p_init: torch.Tensor,
    p_end: torch.Tensor,
    *,
    n_kernels: int,
    sigma_r: float,
    n_trajectories: int,
    n_sub: int,
    n_points: int,
    seed: int,
    include_straight: bool = True,
) -> TrajectorySet:
    """J candidate trajectories from ``p_init`` to ``p_end`` (both (3,), metres).

    ``include_straight`` makes candidate 0 the straight segment, so an unobstructed move is
    always on offer however few candidates are drawn.
    """
    p_init = torch.as_tensor(p_init, dtype=torch.float64)
    p_end = torch.as_tensor(p_end, dtype=torch.float64)
    gen = torch.Generator().manual_seed(int(seed))
    centers, lam = kernel_centers(p_init, p_end, n_kernels, gen)
    j = n_trajectories
    # p(t_k) = Σ_m 1/M N(P_m, σ_r)  (Eq. 4.4): equal-weight component choice, isotropic noise
    comp = torch.randint(0, n_kernels, (j, n_sub), generator=gen)
    noise = torch.randn(j, n_sub, 3, generator=gen, dtype=p_init.dtype) * sigma_r
    samples = centers[comp] + noise  # (J, N_sub, 3)  Eq. 4.5
    if include_straight:
        t = torch.linspace(0.0, 1.0, n_sub + 2, dtype=p_init.dtype)[1:-1]
        samples[0] = p_init + t[:, None] * (p_end - p_init)
    samples, points = assemble(p_init, p_end, samples, n_points)
    return TrajectorySet(centers=centers, lambdas=lam, samples=samples, points=points)


def assemble(
    p_init: torch.Tensor, p_end: torch.Tensor, samples: torch.Tensor, n_points: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sub-points (J, N_sub, 3) → ordered along the segment, joined to both ends, interpolated."""
    j = samples.shape[0]
    d = p_end - p_init
    proj = (samples - p_init) @ d / (d @ d).clamp_min(EPS)  # position along the segment
    order = proj.argsort(dim=1)
    samples = torch.gather(samples, 1, order[..., None].expand(-1, -1, 3))
    poly = torch.cat(
        [p_init.expand(j, 1, 3), samples, p_end.expand(j, 1, 3)], dim=1
    )  # (J, N_sub + 2, 3)
    return samples, resample_by_arclength(poly, n_points)  # Interpolate(·)  Eq. 4.6


def refine_trajectories(
    p_init: torch.Tensor,
    p_end: torch.Tensor,
    best_samples: torch.Tensor,
    *,
    sigma_r: float,
    n_trajectories: int,
    n_points: int,
    seed: int,
) -> TrajectorySet:
    """A second, narrower pass around the best candidate's sub-points (the authors' release
    samples twice, the second time with a smaller variance); candidate 0 is the best itself."""
    p_init = torch.as_tensor(p_init, dtype=torch.float64)
    p_end = torch.as_tensor(p_end, dtype=torch.float64)
    gen = torch.Generator().manual_seed(int(seed) + 1)
    noise = torch.randn(n_trajectories, *best_samples.shape, generator=gen, dtype=p_init.dtype)
    noise[0] = 0.0
    samples, points = assemble(p_init, p_end, best_samples[None] + sigma_r * noise, n_points)
    return TrajectorySet(best_samples[None].clone(), torch.zeros(1), samples, points)
