"""Pixel cost (Eqs. 8-9), VLM-assisted cost (Eqs. 12-13) and the switcher (Eqs. 14-15)."""

from __future__ import annotations

import math

import pytest
import torch

from services.planner.pixel_cost import pixel_cost
from services.planner.switcher import normalise_over_candidates, switch_costs
from services.planner.vlm_cost import vlm_cost


def test_pixel_cost_sums_frame_l2_distances_over_time() -> None:
    goal = torch.zeros(2, 2, 3, dtype=torch.uint8)
    frames = torch.zeros(2, 3, 2, 2, 3, dtype=torch.uint8)
    frames[0, 0, 0, 0, 0] = 255  # one channel of one pixel off by 1.0 → ‖·‖ = 1
    frames[0, 2, :, :, :] = 255  # 12 values off by 1.0 → ‖·‖ = √12
    frames[1, 1, 1, 1, :] = 51  # 3 values off by 0.2 → ‖·‖ = 0.2·√3
    cost = pixel_cost(frames, goal)
    assert cost.shape == (2,)
    assert cost[0].item() == pytest.approx(1.0 + math.sqrt(12.0), rel=1e-5)
    assert cost[1].item() == pytest.approx(0.2 * math.sqrt(3.0), rel=1e-5)


def test_vlm_cost_attracts_to_the_subgoal_and_repels_from_interference() -> None:
    ee = torch.tensor([[[0.0, 0.0], [3.0, 0.0]], [[0.0, 0.0], [0.0, 4.0]]])  # [N=2, T=2, 2]
    sub = torch.tensor([3.0, 4.0]).expand(2, 2, 2)
    assert vlm_cost(ee, sub).tolist() == pytest.approx([5.0 + 4.0, 5.0 + 3.0])
    inter = torch.tensor([[0.0, 0.0], [10.0, 0.0]]).expand(2, 2, 2, 2)  # J = 2 objects
    # literal Eq. 12 (no radius): minus the sum of distances to both objects at every step
    lit = vlm_cost(ee, sub, inter)
    assert lit[0].item() == pytest.approx(9.0 - (0.0 + 10.0) - (3.0 + 7.0))
    assert lit[1].item() == pytest.approx(8.0 - (0.0 + 10.0) - (4.0 + math.hypot(10, 4)))
    # distances counted up to the radius only
    clipped = vlm_cost(ee, sub, inter, interference_weight=2.0, interference_radius_px=5.0)
    assert clipped[0].item() == pytest.approx(9.0 - 2.0 * ((0.0 + 5.0) + (3.0 + 5.0)))
    assert vlm_cost(ee, sub, torch.zeros(2, 2, 0, 2)).tolist() == pytest.approx([9.0, 8.0])


def test_normalisation_maps_each_cost_onto_0_1_over_candidates() -> None:
    c = torch.tensor([10.0, 30.0, 20.0])
    assert normalise_over_candidates(c).tolist() == pytest.approx([0.0, 1.0, 0.5])
    assert normalise_over_candidates(torch.full((4,), 7.0)).tolist() == [0.0] * 4


def test_switcher_mixes_normalised_costs_with_w_d() -> None:
    pixel = torch.tensor([1000.0, 3000.0, 2000.0])  # prefers candidate 0
    vlm = torch.tensor([4.0, 0.0, 1.0])  # prefers candidate 1
    c1, w = switch_costs(pixel, vlm, 1.0)
    assert w == 1.0 and int(torch.argmin(c1)) == 0
    c0, _ = switch_costs(pixel, vlm, 0.0)
    assert int(torch.argmin(c0)) == 1
    ch, _ = switch_costs(pixel, vlm, 0.5)
    # 0.5·[0, 1, .5] + 0.5·[1, 0, .25] = [.5, .5, .375]: the compromise wins
    assert ch.tolist() == pytest.approx([0.5, 0.5, 0.375])
    assert int(torch.argmin(ch)) == 2


def test_switcher_falls_back_to_the_cost_that_exists() -> None:
    vlm = torch.tensor([2.0, 1.0])
    c, w = switch_costs(None, vlm, 1.0)
    assert w == 0.0 and c.tolist() == pytest.approx([1.0, 0.0])
    c, w = switch_costs(torch.tensor([1.0, 2.0]), None, 0.0)
    assert w == 1.0 and c.tolist() == pytest.approx([0.0, 1.0])
    with pytest.raises(ValueError):
        switch_costs(None, None, 0.5)
