"""The mess term of wipe sub-tasks (services/planner/mess_cost.py, ``w_wipe``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from services.common.gateway_api import LocalizeResult, SubTask
from services.common.schemas import Box
from services.planner import mess_cost
from services.planner.base import make_planner
from services.planner.settings import PlannerSettings
from tests.planner.test_world_cost import (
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
