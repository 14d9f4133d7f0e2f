"""The mess term of wipe sub-tasks (services/planner/mess_cost.py, ``w_wipe``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from services.common.gateway_api import LocalizeResult, SubTask
from services.common.schemas import Box
from services.planner import mess_cost
from services.planner import world_cost as wc
from services.planner.base import make_planner
from services.planner.settings import PlannerSettings
from tests.planner.test_world_cost import (
    CAMERA,
    GREY,
    HAND_M,
    MAGENTA,
    _context,
    _depth_of_planes,
    _px,
)

CYAN = (30, 200, 210)  # the vocabulary's spill
SPILL_M = np.array([0.50, 0.0, 0.0])
HALF_M = np.array([0.045, 0.06])  # a 9 cm × 12 cm spill, as the sim lays it


def _spill_box() -> tuple[float, float, float, float]:
    corners = [
        SPILL_M + np.array([sx * HALF_M[0], sy * HALF_M[1], 0.0])
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    uv = np.array([_px(c) for c in corners])
    return (
        float(uv[:, 0].min()),
        float(uv[:, 1].min()),
        float(uv[:, 0].max()),
        float(uv[:, 1].max()),
    )


def _paint(img: np.ndarray, box: tuple[float, ...], rgb: tuple[int, ...], keep: float) -> None:
    """The spill's box with its first ``keep`` of columns (along the image's u) still wet."""
    x1, y1, x2, y2 = (round(v) for v in box)
    cols = round((x2 - x1 + 1) * keep)
    img[y1 : y2 + 1, x1 : x1 + cols] = rgb


def test_remaining_is_the_fraction_of_the_spills_colour_left_in_its_box() -> None:
    box = _spill_box()
    o_t = np.full((64, 64, 3), GREY, np.uint8)
    _paint(o_t, box, CYAN, 1.0)
    frames = np.full((1, 3, 64, 64, 3), GREY, np.uint8)
    for t, keep in enumerate([1.0, 0.5, 0.0]):
        _paint(frames[0, t], box, CYAN, keep)
    left = mess_cost.remaining(
        torch.from_numpy(o_t), torch.from_numpy(frames), torch.tensor(box), CYAN
    )
    w = round(box[2]) - round(box[0]) + 1
    assert left[0].tolist() == pytest.approx([1.0, round(w * 0.5) / w, 0.0], abs=0.02)
    empty = np.full((64, 64, 3), GREY, np.uint8)  # no spill seen on O_t: nothing to prefer
    none = mess_cost.remaining(
        torch.from_numpy(empty), torch.from_numpy(frames), torch.tensor(box), CYAN
    )
    assert none.tolist() == [[1.0, 1.0, 1.0]]


def _wipe_candidates(
    verb: str,
) -> tuple[LocalizeResult, Any, np.ndarray, torch.Tensor, torch.Tensor]:
    """The towel held over the spill's centre; candidate A sweeps +y and its frames show the
    spill wiped a quarter more each step, candidate B sweeps −y and its frames show it wet. The
    fingertips' paths are mirror images; Eq. 12 alone prefers B all the same, as the tracked
    spill's centre moves off with what is left of it while A wipes."""
    box = _spill_box()
    e0 = SPILL_M + np.array([0.0, 0.0, 0.01])
    seq = torch.zeros((2, 5, 7))
    seq[0, :, 1], seq[1, :, 1] = 0.01, -0.01
    o_t = np.full((64, 64, 3), GREY, np.uint8)
    _paint(o_t, box, CYAN, 1.0)
    frames = np.full((2, 5, 64, 64, 3), GREY, np.uint8)
    for t in range(5):
        _paint(frames[0, t], box, CYAN, max(0.0, 0.75 - 0.25 * t))
        _paint(frames[1, t], box, CYAN, 1.0)
    (hu, hv) = _px(e0 + HAND_M)
    for img in (o_t, *frames.reshape(-1, 64, 64, 3)):
        img[round(hv) - 2 : round(hv) + 2, round(hu) - 2 : round(hu) + 2] = MAGENTA
    spill = Box(x1=box[0], y1=box[1], x2=box[2], y2=box[3], label="spill")
    loc = LocalizeResult(
        end_effector=Box(x1=hu - 2, y1=hv - 2, x2=hu + 2, y2=hv + 2, label="gripper"),
        sub_goal=spill, sub_goal_name="spill", subtask_index=1, num_subtasks=2,
        subtask=SubTask(verb=verb, target="towel", destination="spill"),
    )  # fmt: skip
    ctx = _context(o_t, _depth_of_planes([(box, 0.001)]), e0)
    return loc, ctx, o_t, torch.from_numpy(frames), seq


def _costs(verb: str, **settings: Any) -> list[float]:
    loc, ctx, o_t, frames, seq = _wipe_candidates(verb)
    planner: Any = make_planner("vlmpc", PlannerSettings(**settings))
    cost, _ = planner._vlm_cost(loc, ctx, o_t, frames, seq, {})
    return list(cost.tolist())


def test_the_wiping_candidate_wins_by_the_area_it_wipes() -> None:
    """A leaves 0.75 + 0.5 + 0.25 + 0 + 0 = 1.5 of the spill over five frames, B 5: with
    w_wipe = 1, A gains 3.5 × the spill's extent (its box's diagonal, ~15 cm at the table)."""
    plain = _costs("wipe", w_wipe=0.0)
    assert plain[1] < plain[0]
    wiped = _costs("wipe", w_wipe=1.0)
    gain = (wiped[1] - wiped[0]) - (plain[1] - plain[0])
    assert wiped[0] < wiped[1]
    assert gain == pytest.approx(3.5 * np.hypot(*(2 * HALF_M)), rel=0.1)
    # image form: the same fractions times the box's diagonal in pixels
    image = _costs("wipe", w_wipe=1.0, vlm_cost_space="image")
    image_plain = _costs("wipe", w_wipe=0.0, vlm_cost_space="image")
    x1, y1, x2, y2 = _spill_box()
    gain_px = (image[1] - image[0]) - (image_plain[1] - image_plain[0])
    assert gain_px == pytest.approx(3.5 * np.hypot(x2 - x1, y2 - y1), rel=0.1)


def test_the_mess_term_counts_in_wipe_sub_tasks_only() -> None:
    assert _costs("reach", w_wipe=1.0) == pytest.approx(_costs("reach", w_wipe=0.0))
    assert _costs("reach", mess_fixed=True) == pytest.approx(_costs("reach"))


def test_a_fixed_spill_leaves_the_mirrored_sweeps_tied() -> None:
    """Held where O_t shows it, the spill no longer drifts off with what is left of it: the two
    mirrored sweeps are the same distance from it, and only the mess term tells them apart."""
    fixed = _costs("wipe", mess_fixed=True)
    assert fixed[0] == pytest.approx(fixed[1], abs=1e-3)
    both = _costs("wipe", mess_fixed=True, w_wipe=1.0)
    assert both[1] - both[0] == pytest.approx(3.5 * np.hypot(*(2 * HALF_M)), rel=0.1)


def test_swept_left_counts_what_the_path_passes_over_with_the_tool_down() -> None:
    """Points every 1 cm along y; the fingertips sweep +y 2 cm a step from y = 0: a point is
    swept once within 1 cm of the path, and stays swept."""
    points = torch.stack([torch.zeros(11), torch.linspace(0.0, 0.10, 11)], dim=-1)
    weights = torch.ones(11)
    e_t = torch.tensor([0.0, 0.0, 0.01])
    path = torch.zeros((3, 3, 3))
    path[:, :, 1] = torch.tensor([0.02, 0.04, 0.06])
    path[0, :, 2] = 0.01  # down throughout
    path[1, :, 2] = 0.05  # held high: sweeps nothing
    path[2, :, 2] = torch.tensor([0.05, 0.01, 0.01])  # comes down at the end of step 2
    left = mess_cost.swept_left(e_t, path, points, weights, 0.0101, 0.02)
    # down: y ≤ 0.03, ≤ 0.05, ≤ 0.07 swept; step 2 coming down sweeps only around y = 0.04
    assert left[0].tolist() == pytest.approx([7 / 11, 5 / 11, 3 / 11])
    assert left[1].tolist() == pytest.approx([1.0, 1.0, 1.0])
    assert left[2].tolist() == pytest.approx([1.0, 8 / 11, 6 / 11])
    nothing = mess_cost.swept_left(e_t, path, points[:0], weights[:0], 0.01, 0.02)
    assert nothing.tolist() == [[1.0] * 3] * 3


def _half_wet_sweeps(**settings: Any) -> list[float]:
    """O_t shows only the y > 0 half of the spill wet; the fingertips, at the spill's centre
    with the towel down, sweep +y (A, over what is wet) or −y (B, over what is wiped)."""
    loc, ctx, o_t, frames, seq = _wipe_candidates("wipe")
    x1, y1, x2, y2 = (round(v) for v in _spill_box())
    vv, uu = np.mgrid[y1 : y2 + 1, x1 : x2 + 1]
    uv = torch.from_numpy(np.stack([uu, vv], axis=-1).astype(np.float64))
    world = wc.lift(CAMERA, uv, torch.zeros(uv.shape[:2])).numpy()
    wet = world[..., 1] > 0
    patch = o_t[y1 : y2 + 1, x1 : x2 + 1]
    patch[~wet & np.all(patch == CYAN, axis=-1)] = GREY
    frames = torch.from_numpy(np.broadcast_to(o_t, frames.shape).copy())  # a still prediction
    planner: Any = make_planner("vlmpc", PlannerSettings(mess_fixed=True, **settings))
    cost, _ = planner._vlm_cost(loc, ctx, o_t, frames, seq, {})
    return list(cost.tolist())


def test_the_sweep_term_prefers_the_sweep_over_what_is_still_wet() -> None:
    """Eq. 12 with the spill held where O_t shows it cannot tell the mirrored sweeps apart; the
    sweep term ranks the one over the wet half first, by most of the spill's extent a step."""
    plain = _half_wet_sweeps()
    assert plain[0] == pytest.approx(plain[1], abs=1e-3)
    swept = _half_wet_sweeps(w_sweep=1.0)
    assert swept[0] < swept[1] - 0.5 * np.hypot(*(2 * HALF_M))
    high = _half_wet_sweeps(w_sweep=1.0, sweep_contact_m=0.0)  # the towel held above it
    assert high[0] == pytest.approx(high[1], abs=1e-3)
    assert _costs("reach", w_sweep=1.0) == pytest.approx(_costs("reach"))
