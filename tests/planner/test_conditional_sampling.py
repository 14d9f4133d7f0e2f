"""Conditional action sampling (paper Eqs. 1-3) and the warm start, on hand-checked tensors."""

from __future__ import annotations

import pytest
import torch

from services.planner import conditional_sampling as cs


def _cfg(**kw: object) -> cs.SamplingConfig:
    base: dict[str, object] = {
        "num_samples": 4000,
        "horizon": 4,
        "sigma": (0.01,) * 3 + (0.02,) * 3,
        "max_step_m": 0.05,
        "max_rot_rad": 0.25,
    }
    base.update(kw)
    return cs.SamplingConfig(**base)  # type: ignore[arg-type]


def test_mu_vlm_maps_directions_by_w_m_and_w_r() -> None:
    d = torch.tensor([1, -1, 0, 0, 1, -1, 1])
    mu = cs.mu_vlm(d, w_m=0.02, w_r=0.1)
    assert torch.allclose(mu, torch.tensor([0.02, -0.02, 0.0, 0.0, 0.1, -0.1, 1.0]))


def test_blend_mean_is_the_weighted_sum_with_gripper_averaged() -> None:
    mu_v = torch.tensor([0.02, 0.0, -0.02, 0.0, 0.0, 0.0, 1.0])
    mu_sub = torch.tensor([0.0, 0.01, -0.01, 0.0, 0.0, 0.0, 0.0])
    mu = cs.blend_mean(mu_v, mu_sub, w_vlm=0.25, w_sub=0.75)
    want = torch.tensor([0.005, 0.0075, -0.0125, 0.0, 0.0, 0.0, 0.25])
    assert torch.allclose(mu, want)
    # no previous plan: μ_sub := μ_VLM
    assert torch.allclose(cs.blend_mean(mu_v, None, 0.5, 0.5), mu_v)
    # a gripper tie goes to the VLM, both ways (else a closed gripper could never reopen)
    closed_sub = mu_sub.clone()
    closed_sub[6] = 1.0
    opened = mu_v.clone()
    opened[6] = 0.0
    assert cs.blend_mean(opened, closed_sub, 0.5, 0.5)[6] == 0.0
    assert cs.blend_mean(mu_v, mu_sub, 0.5, 0.5)[6] == 1.0
    assert cs.blend_mean(mu_v, mu_sub, 0.6, 0.4)[6] == pytest.approx(0.6)


def test_samples_have_mean_mu_std_sigma_and_shape() -> None:
    mu = torch.tensor([0.01, -0.005, 0.0, 0.0, 0.03, 0.0, 1.0])
    for noise in ("correlated", "independent"):
        cfg = _cfg(noise=noise)
        seq = cs.sample_sequences(mu, cfg, torch.Generator().manual_seed(0))
        assert seq.shape == (4000, 4, 7)
        mean = seq[..., :6].mean(dim=(0, 1))
        assert torch.allclose(mean, mu[:6], atol=1.5e-3)
        std = seq[1:, :, :6].std(dim=0)  # per step, across candidates
        assert torch.allclose(std[:, :3], torch.full((4, 3), 0.01), rtol=0.1)
        assert torch.allclose(std[:, 3:], torch.full((4, 3), 0.02), rtol=0.1)
        assert torch.equal(seq[..., 6], torch.ones(4000, 4))  # hold: μ_g = 1 → closed
        assert torch.equal(seq[0], mu.expand(4, 7))  # candidate 0 is μ itself


def test_correlated_noise_is_correlated_in_time_independent_is_not() -> None:
    mu = torch.zeros(7)
    corr = cs.sample_sequences(mu, _cfg(beta=0.5), torch.Generator().manual_seed(1))
    ind = cs.sample_sequences(mu, _cfg(noise="independent"), torch.Generator().manual_seed(1))

    def lag1(x: torch.Tensor) -> float:
        a, b = x[1:, :-1, 0].flatten(), x[1:, 1:, 0].flatten()
        return float(torch.corrcoef(torch.stack([a, b]))[0, 1])

    # n_t = β n_{t-1} + (1-β) ε_t: lag-1 correlation is β·std_{t-1}/std_t ≈ 0.5 .. 0.8
    assert 0.4 < lag1(corr) < 0.9
    assert abs(lag1(ind)) < 0.08


def test_seeded_and_clipped_to_the_sims_norm_limits() -> None:
    mu = torch.tensor([0.2, 0.2, 0.0, 1.0, 0.0, 0.0, 0.0])
    cfg = _cfg(num_samples=64)
    a = cs.sample_sequences(mu, cfg, torch.Generator().manual_seed(7))
    b = cs.sample_sequences(mu, cfg, torch.Generator().manual_seed(7))
    c = cs.sample_sequences(mu, cfg, torch.Generator().manual_seed(8))
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert torch.linalg.vector_norm(a[..., :3], dim=-1).max() <= 0.05 + 1e-6
    assert torch.linalg.vector_norm(a[..., 3:6], dim=-1).max() <= 0.25 + 1e-6
    # clipping keeps the direction: [0.2, 0.2, 0] → 0.05·[1, 1, 0]/√2
    assert torch.allclose(a[0, 0, :3], torch.tensor([0.0353553, 0.0353553, 0.0]), atol=1e-6)
    assert torch.equal(a[..., 6], torch.zeros(64, 4))


def test_bernoulli_gripper_is_one_draw_per_sequence() -> None:
    mu = torch.zeros(7)
    mu[6] = 0.3
    seq = cs.sample_sequences(
        mu, _cfg(gripper="bernoulli", include_mean=False), torch.Generator().manual_seed(3)
    )
    g = seq[..., 6]
    assert torch.equal(g, g[:, :1].expand_as(g))  # held over T: no chattering candidate
    assert abs(float(g[:, 0].mean()) - 0.3) < 0.03


def test_mu_sub_pools_the_rest_of_the_best_sequence() -> None:
    best = torch.tensor(
        [
            [0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # executed now: excluded
            [0.01, 0.02, 0.0, 0.0, 0.0, 0.1, 1.0],
            [0.03, 0.00, -0.02, 0.0, 0.0, 0.3, 0.0],
        ]
    )
    assert torch.allclose(
        cs.mu_sub_from_best(best), torch.tensor([0.02, 0.01, -0.01, 0.0, 0.0, 0.2, 0.5])
    )
    assert torch.equal(cs.mu_sub_from_best(best[:1]), best[0])
