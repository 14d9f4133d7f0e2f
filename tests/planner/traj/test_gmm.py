"""GMM trajectory sampling (paper §4.1)."""

from __future__ import annotations

import torch

from services.planner.traj.gmm import gmm_trajectories, kernel_centers, resample_by_arclength

P0 = torch.tensor([0.4, -0.2, 0.3], dtype=torch.float64)
P1 = torch.tensor([0.6, 0.2, 0.1], dtype=torch.float64)


def sample(**kw: object) -> object:
    args: dict[str, object] = dict(
        n_kernels=4, sigma_r=0.05, n_trajectories=32, n_sub=4, n_points=40, seed=3
    )
    args.update(kw)
    return gmm_trajectories(P0, P1, **args)  # type: ignore[arg-type]


def test_kernel_centres_lie_on_the_segment() -> None:
    centers, lam = kernel_centers(P0, P1, 64, torch.Generator().manual_seed(0))
    assert ((lam >= 0) & (lam <= 1)).all()
    d = P1 - P0
    # P_m − P_init is parallel to d with coefficient λ_m
    assert torch.allclose(centers - P0, lam[:, None] * d, atol=1e-12)
    rel = torch.linalg.cross(centers - P0, d.expand_as(centers))
    assert rel.norm(dim=-1).max() < 1e-12
    assert lam.std() > 0.1  # spread over the segment, not one point


def test_trajectories_start_and_end_at_the_endpoints() -> None:
    ts = sample()
    assert ts.points.shape == (32, 40, 3)
    assert torch.allclose(ts.points[:, 0], P0.expand(32, 3), atol=1e-9)
    assert torch.allclose(ts.points[:, -1], P1.expand(32, 3), atol=1e-9)


def test_points_evenly_spaced_by_arclength() -> None:
    ts = sample()
    step = (ts.points[:, 1:] - ts.points[:, :-1]).norm(dim=-1)  # (J, N_T − 1)
    # a chord is never longer than the arc it spans, and every arc is L / (N_T − 1)
    seg_len = (
        torch.cat([P0.expand(32, 1, 3), ts.samples, P1.expand(32, 1, 3)], 1)
        .diff(dim=1)
        .norm(dim=-1)
    )
    arc = seg_len.sum(1, keepdim=True) / 39
    assert (step <= arc + 1e-9).all()
    assert (step.sum(1) >= 0.9 * seg_len.sum(1)).all()


def test_sub_points_are_ordered_along_the_segment() -> None:
    ts = sample(n_sub=8)
    d = P1 - P0
    proj = (ts.samples - P0) @ d
    assert (proj.diff(dim=1) >= 0).all()


def test_seeded_and_diverse() -> None:
    a, b, c = sample(seed=5), sample(seed=5), sample(seed=6)
    assert torch.equal(a.points, b.points)
    assert not torch.equal(a.points, c.points)
    # candidates differ from one another and scatter with σ_r around the segment
    spread = a.samples[1:].std(dim=0).mean()
    assert 0.02 < float(spread) < 0.2


def test_first_candidate_is_the_straight_segment() -> None:
    ts = sample()
    t = torch.linspace(0, 1, 40, dtype=torch.float64)[:, None]
    assert torch.allclose(ts.points[0], P0 + t * (P1 - P0), atol=1e-9)
    off = sample(include_straight=False)
    assert not torch.allclose(off.points[0], P0 + t * (P1 - P0), atol=1e-3)


def test_sigma_zero_gives_segment_points_and_degenerate_segment_is_finite() -> None:
    ts = sample(sigma_r=0.0, include_straight=False)
    rel = torch.linalg.cross(ts.points - P0, (P1 - P0).expand_as(ts.points))
    assert rel.norm(dim=-1).max() < 1e-9
    same = gmm_trajectories(
        P0, P0, n_kernels=2, sigma_r=0.01, n_trajectories=4, n_sub=2, n_points=5, seed=0
    )
    assert torch.isfinite(same.points).all()


def test_resample_hand_checked() -> None:
    poly = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [1.0, 1.0, 0]]])
    out = resample_by_arclength(poly, 5)
    want = torch.tensor([[0.0, 0, 0], [0.5, 0, 0], [1.0, 0, 0], [1.0, 0.5, 0], [1.0, 1.0, 0]])
    assert torch.allclose(out[0], want, atol=1e-6)
