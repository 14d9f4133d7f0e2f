"""The gripper term of Eq. 12 (services/planner/grip_cost.py)."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import torch

from services.common.gateway_api import LocalizeResult, SubTask
from services.common.schemas import Box
from services.planner import grip_cost
from services.planner.base import make_planner
from services.planner.conditional_sampling import GRIPPER
from services.planner.settings import PlannerSettings
from tests.planner.test_world_cost import (
    CAMERA,
    GREY,
    HAND_M,
    MAGENTA,
    RED,
    _depth_of_planes,
    _px,
    _square,
)

BLOCK = np.array([0.45, 0.05, 0.04])  # its top surface's centre


def test_what_each_sub_task_wants_of_the_fingers() -> None:
    over_top = BLOCK + np.array([0, 0, 0.01])
    high, aside = BLOCK + np.array([0, 0, 0.10]), BLOCK + np.array([0.06, 0, 0.01])
    assert grip_cost.wanted("pick", over_top, BLOCK, holding=False) == 1
    assert grip_cost.wanted("pick", high, BLOCK, holding=False) == 0  # above it: descend first
    assert grip_cost.wanted("pick", aside, BLOCK, holding=False) == 0
    assert grip_cost.wanted("pick", aside, BLOCK, holding=True) == 1  # picked: keep it
    # a place: carry closed until over where it goes (at any height), then let go
    assert grip_cost.wanted("place", aside, BLOCK, holding=True) == 1
    assert grip_cost.wanted("place", high, BLOCK, holding=True) == 0
    assert grip_cost.wanted("place", aside, BLOCK, holding=False) == 0
    assert grip_cost.wanted("wipe", aside, BLOCK, holding=True) == 1
    for verb in ("push", "reach", "press", None):
        assert grip_cost.wanted(verb, over_top, BLOCK, holding=False) is None


def test_the_term_counts_a_wrong_command_per_step() -> None:
    seq = torch.zeros((3, 5, 7))
    seq[1, :, GRIPPER] = 1.0
    seq[2, :, GRIPPER] = 0.7  # thresholded at 0.5, as the sim does
    assert grip_cost.gripper_cost(seq, 1, 0.05).tolist() == pytest.approx([0.25, 0.0, 0.0])
    assert grip_cost.gripper_cost(seq, 0, 0.05).tolist() == pytest.approx([0.0, 0.25, 0.25])
    assert grip_cost.gripper_cost(seq, None, 0.05).tolist() == [0.0, 0.0, 0.0]


def _scene(ee_m: np.ndarray, gripper: list[float], verb: str) -> tuple[Any, ...]:
    """Fingertips at ``ee_m`` over a red cube, candidates that stay put with the given gripper
    commands. → (φC's answer, context, O_t, frames, sequences)."""
    n = len(gripper)
    seq = torch.zeros((n, 5, 7))
    seq[..., GRIPPER] = torch.tensor(gripper)[:, None]
    o_t = np.zeros((64, 64, 3), np.uint8)
    o_t[:] = GREY
    _square(o_t, _px(BLOCK), 3, RED)
    _square(o_t, _px(ee_m + HAND_M), 2, MAGENTA)
    frames = torch.from_numpy(np.broadcast_to(o_t, (n, 5, 64, 64, 3)).copy())
    (bu, bv), (hu, hv) = _px(BLOCK), _px(ee_m + HAND_M)
    loc = LocalizeResult(
        end_effector=Box(x1=hu - 2, y1=hv - 2, x2=hu + 2, y2=hv + 2, label="gripper"),
        sub_goal=Box(x1=bu - 3, y1=bv - 3, x2=bu + 3, y2=bv + 3, label="cube"),
        sub_goal_name="cube", subtask_index=0, num_subtasks=1,
        subtask=SubTask(verb=verb, target="cube"),
    )  # fmt: skip
    ctx = SimpleNamespace(
        rgb=o_t, depth=_depth_of_planes([((bu - 3, bv - 3, bu + 3, bv + 3), 0.04)]),
        camera=CAMERA,
        observation=SimpleNamespace(
            ee_pose=SimpleNamespace(position_m=list(ee_m)), gripper_closed=False,
            gripper_width_m=0.08,
        ),
    )  # fmt: skip
    return loc, ctx, o_t, frames, seq


def _costs(scene: tuple[Any, ...], **settings: Any) -> list[float]:
    planner: Any = make_planner("vlmpc-rs", PlannerSettings(**settings))
    cost, _ = planner._vlm_cost(*scene, {})
    return list(cost.tolist())


def test_at_what_a_pick_takes_the_closing_candidate_wins() -> None:
    """Same path, open against closed: without the term they tie; with it, at the cube the
    closed one is cheaper by w·T, 3 cm above it the open one."""
    at_cube = _scene(BLOCK + np.array([0, 0, 0.01]), [0.0, 1.0], "pick")
    plain = _costs(at_cube, w_grip=0)
    assert plain[0] == pytest.approx(plain[1])
    with_term = _costs(at_cube, w_grip=0.05)
    assert with_term[0] - with_term[1] == pytest.approx(0.25, abs=1e-4)
    above = _costs(_scene(BLOCK + np.array([0, 0, 0.03]), [0.0, 1.0], "pick"), w_grip=0.05)
    assert above[1] - above[0] == pytest.approx(0.25, abs=1e-4)


def test_candidates_sharing_one_command_keep_the_papers_costs() -> None:
    """VLMPC's ``hold`` sampling: every candidate carries the same command, closed or open, so
    the term is left out and Eq. 12's costs are unchanged; a push has no term at all."""
    for command in (1.0, 0.0):
        scene = _scene(BLOCK + np.array([0, 0, 0.01]), [command, command], "pick")
        scene[4][1, :, 0] = 0.02  # the second candidate moves away from the cube
        assert _costs(scene, w_grip=0.05) == _costs(scene, w_grip=0)
    push = _scene(BLOCK + np.array([0, 0, 0.01]), [0.0, 1.0], "push")
    assert _costs(push, w_grip=0.05) == pytest.approx(_costs(push, w_grip=0))
