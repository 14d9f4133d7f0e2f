"""VLMPC's small decisions: the ablation registry, grasp hint, occluded sub-goal memory."""

from __future__ import annotations

import json
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import torch

from services.common.gateway_api import LocalizeResult, SubTask
from services.common.schemas import Box
from services.planner.base import PLANNERS, make_planner
from services.planner.settings import PlannerSettings
from services.planner.vlmpc import (
    VARIANTS,
    VLMPC,
    VOCABULARY,
    holding,
    label_colour,
    remember_progress,
    remember_sub_goal,
)


def test_every_ablation_is_a_registered_planner_with_its_variant() -> None:
    assert set(VARIANTS) == {
        "vlmpc",
        "vlmpc-prior",
        "vlmpc-rs",
        "vlmpc-pd",
        "vlmpc-vs",
        "vlmpc-oracle",
    }
    assert set(VARIANTS) <= set(PLANNERS)
    for name, variant in VARIANTS.items():
        p = make_planner(name, PlannerSettings())
        assert isinstance(p, VLMPC) and p.name == name and p.variant == variant
    rs = make_planner("vlmpc-rs", PlannerSettings()).sampling_config()  # type: ignore[attr-defined]
    assert rs.gripper == "bernoulli" and not rs.include_mean


def test_random_sampling_spreads_by_a_direction_step_not_by_the_conditional_noise() -> None:
    s = PlannerSettings(w_m=0.03, sigma_m=0.004, sigma_r=0.006)
    rs = make_planner("vlmpc-rs", s).sampling_config()  # type: ignore[attr-defined]
    assert rs.sigma == (0.03, 0.03, 0.03, 0.006, 0.006, 0.006)
    own_spread = s.model_copy(update={"rs_sigma_m": 0.01})
    own = make_planner("vlmpc-rs", own_spread).sampling_config()  # type: ignore[attr-defined]
    assert own.sigma[:3] == (0.01, 0.01, 0.01)
    for name in ("vlmpc", "vlmpc-prior", "vlmpc-oracle"):
        cfg = make_planner(name, s).sampling_config()  # type: ignore[attr-defined]
        assert cfg.sigma == (0.004, 0.004, 0.004, 0.006, 0.006, 0.006)


def test_holding_needs_a_closed_gripper_kept_open_by_an_object() -> None:
    assert holding(True, 0.02) and not holding(True, 0.0) and not holding(False, 0.04)


def test_vocabulary_colours_by_class_or_synonym() -> None:
    assert label_colour("gripper") == (230.0, 40.0, 230.0)
    assert label_colour("Red Button") == label_colour("red_button") == (220.0, 35.0, 35.0)
    assert label_colour("no such thing") is None


def _loc(sub_goal: Box | None, name: str = "cube") -> LocalizeResult:
    ee = Box(x1=1, y1=1, x2=5, y2=5, label="gripper")
    return LocalizeResult(
        end_effector=ee, sub_goal=sub_goal, sub_goal_name=name, subtask_index=0, num_subtasks=2
    )


def test_an_occluded_sub_goal_keeps_its_last_box_for_the_same_name_only() -> None:
    state: dict[str, object] = {}
    cube = Box(x1=10, y1=10, x2=14, y2=14, label="cube")
    loc, remembered = remember_sub_goal(_loc(cube), state)
    assert loc.sub_goal == cube and not remembered
    loc, remembered = remember_sub_goal(_loc(None), state)
    assert remembered and loc.sub_goal == cube
    loc, remembered = remember_sub_goal(_loc(None, name="bowl"), state)
    assert not remembered and loc.sub_goal is None


def test_a_place_phi_c_moved_past_stays_achieved() -> None:
    plan = [
        SubTask(verb="pick", target="peach"),
        SubTask(verb="place", target="peach", destination="plate"),
        SubTask(verb="pick", target="towel"),
    ]

    def at(i: int) -> LocalizeResult:
        return LocalizeResult(
            end_effector=None, sub_goal=None, sub_goal_name=plan[i].target,
            subtask_index=i, subtask=plan[i], num_subtasks=3,
        )  # fmt: skip

    state: dict[str, object] = {}
    remember_progress(at(0), state)
    remember_progress(at(1), state)  # pick → place: a pick proves nothing once let go
    assert "settled_upto" not in state
    remember_progress(at(2), state)  # past the place: the peach is on the plate
    assert state["settled_upto"] == 1
    remember_progress(at(0), state)  # φC regresses (the peach hidden by the gripper) …
    assert state["settled_upto"] == 1  # … the place stays achieved


# what ``_vlm_cost`` reads of the episode in image space: the size of O_t (and no actions)
_IMAGE_CTX: Any = SimpleNamespace(rgb=np.zeros((64, 64, 3), np.uint8))
_NO_SEQ = torch.zeros((2, 5, 7))


def _image_space(**kw: Any) -> PlannerSettings:
    """The paper's Eq. 12 between box centres on the image (aim and moved-object options)."""
    return PlannerSettings(vlm_cost_space="image", **kw)


def _frames_of_a_gripper_moving(paths: list[list[tuple[int, int]]], size: int = 64) -> torch.Tensor:
    """[N, T, size, size, 3] grey frames with a magenta 4×4 gripper at each (u, v) of each path
    and a red cube fixed at (48, 48)."""
    n, t = len(paths), len(paths[0])
    frames = torch.full((n, t, size, size, 3), 120, dtype=torch.uint8)
    frames[:, :, 46:51, 46:51] = torch.tensor([200, 30, 30], dtype=torch.uint8)
    for i, path in enumerate(paths):
        for j, (u, v) in enumerate(path):
            frames[i, j, v - 2 : v + 2, u - 2 : u + 2] = torch.tensor([230, 40, 230])
    return frames


def _grey_with(*patches: tuple[int, int, int, int, tuple[int, int, int]]) -> np.ndarray:
    """O_t: a grey 64² frame with flat patches (y0, y1, x0, x1, rgb)."""
    o_t = np.full((64, 64, 3), 120, np.uint8)
    for y0, y1, x0, x1, rgb in patches:
        o_t[y0:y1, x0:x1] = rgb
    return o_t


def test_the_aim_point_replaces_the_sub_goal_centre_in_eq_12_when_asked() -> None:
    """Candidate 0 heads for the cube's centre, candidate 1 for the point φC aims at (behind
    it): the paper's attraction prefers 0; ``vlm_cost_target: aim`` prefers 1."""
    to_cube = [(16 + 3 * k, 16 + 3 * k) for k in range(1, 6)]
    to_aim = [(16 + 4 * k, 16) for k in range(1, 6)]
    frames = _frames_of_a_gripper_moving([to_cube, to_aim])
    o_t = _grey_with((46, 51, 46, 51, (200, 30, 30)), (14, 18, 14, 18, (230, 40, 230)))
    loc = LocalizeResult(
        end_effector=Box(x1=14, y1=14, x2=18, y2=18, label="gripper"),
        sub_goal=Box(x1=46, y1=46, x2=51, y2=51, label="cube"),
        sub_goal_name="cube", subtask_index=0, num_subtasks=1, aim=[46.0, 16.0],
    )  # fmt: skip
    costs = {}
    for target in ("sub_goal", "aim"):
        planner = make_planner("vlmpc", _image_space(vlm_cost_target=target))
        cost, _ = planner._vlm_cost(loc, _IMAGE_CTX, o_t, frames, _NO_SEQ, {})  # type: ignore[attr-defined]
        costs[target] = cost.tolist()
    assert costs["sub_goal"][0] < costs["sub_goal"][1]
    assert costs["aim"][1] < costs["aim"][0]
    # reach_aim: the aim only while reaching an object to push (no sub-task named: the centre)
    reach, pick = SubTask(verb="reach", target="cube"), SubTask(verb="pick", target="cube")
    for subtask, want in (
        (None, costs["sub_goal"]),
        (reach, costs["aim"]),
        (pick, costs["sub_goal"]),
    ):
        planner = make_planner("vlmpc", _image_space(vlm_cost_target="reach_aim"))
        named = loc.model_copy(update={"subtask": subtask})
        cost, _ = planner._vlm_cost(named, _IMAGE_CTX, o_t, frames, _NO_SEQ, {})  # type: ignore[attr-defined]
        assert cost.tolist() == want, subtask
    no_aim = loc.model_copy(update={"aim": None})  # a backend that gives none: the paper's form
    planner = make_planner("vlmpc", _image_space(vlm_cost_target="aim"))
    cost, _ = planner._vlm_cost(no_aim, _IMAGE_CTX, o_t, frames, _NO_SEQ, {})  # type: ignore[attr-defined]
    assert cost.tolist() == costs["sub_goal"]


def test_the_moved_object_term_prefers_the_candidate_that_carries_the_block_to_its_area() -> None:
    """Both candidates move the gripper alike; only in candidate 1 does the block come
    along toward the area (top right). The paper's Eq. 12 cannot tell them apart; with
    ``w_moved`` the one whose block nears the area is cheaper."""
    path = [(20 + 3 * k, 30) for k in range(1, 6)]
    frames = _frames_of_a_gripper_moving([path, path])
    frames[:, :, 46:51, 46:51] = 120  # no cube: an empty area there
    block = torch.tensor([40, 190, 60], dtype=torch.uint8)  # the vocabulary colour of "block"
    for j in range(5):
        frames[0, j, 30:34, 30:34] = block  # candidate 0: the block stays put
        u = 30 + 3 * (j + 1)
        frames[1, j, 30:34, u : u + 4] = block  # candidate 1: it slides toward the area
    o_t = _grey_with((28, 32, 18, 22, (230, 40, 230)), (30, 34, 30, 34, (40, 190, 60)))
    loc = LocalizeResult(
        end_effector=Box(x1=18, y1=28, x2=22, y2=32, label="gripper"),
        sub_goal=Box(x1=52, y1=26, x2=60, y2=38, label="board:top_right"),
        sub_goal_name="board:top_right", subtask_index=1, num_subtasks=2,
        moved=Box(x1=30, y1=30, x2=34, y2=34, label="block"),
    )  # fmt: skip
    costs = {}
    for w in (0.0, 1.0):
        planner = make_planner("vlmpc", _image_space(w_moved=w))
        cost, _ = planner._vlm_cost(loc, _IMAGE_CTX, o_t, frames, _NO_SEQ, {})  # type: ignore[attr-defined]
        costs[w] = cost.tolist()
    assert costs[0.0][0] == pytest.approx(costs[0.0][1], abs=1.0)  # the grey area's centroid
    assert costs[1.0][1] < costs[1.0][0] - 20.0  # 3 px a step nearer, summed over 5 steps


def test_a_class_name_gets_its_own_colour_before_another_class_that_lists_it_as_a_synonym() -> None:
    """ "block" is the cube's synonym and move_to_area's green block's class: the tracker must
    follow the green block under that label, not an orange cube that is not there."""
    classes = json.loads(VOCABULARY.read_text())["classes"]
    assert "block" in classes["cube"]["synonyms"]
    for key in classes:
        assert label_colour(key) == tuple(float(c) for c in classes[key]["rgb"]), key
    assert label_colour("orange cube") == label_colour("cube")
