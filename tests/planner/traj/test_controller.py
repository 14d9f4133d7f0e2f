"""Sub-task skills and sub-goal progress: arrival, gripper events, verification, retries."""

from __future__ import annotations

from typing import Any

import numpy as np

from services.common.gateway_api import SubTask
from services.planner.traj.config import TrajConfig
from services.planner.traj.controller import (
    Current,
    Missing,
    current_phase,
    new_progress,
    record_plan,
)
from services.planner.traj.grounding import GroundedObject, complete_hidden
from services.planner.traj.places import off_table_goal, region_point, sweep_points
from services.planner.traj.skills import CLOSED_FINGERS_HALF_M, PUSH_BACK_OFF_M, PUSH_PHASE

CFG = TrajConfig()


def obj(name: str, center: list[float], half: list[float]) -> GroundedObject:
    c, h = np.asarray(center), np.asarray(half)
    return GroundedObject(name, c, c - h, c + h, 100)


CUBE = obj("cube", [0.5, 0.1, 0.02], [0.02, 0.02, 0.02])
BOWL = obj("bowl", [0.6, -0.1, 0.0225], [0.07, 0.07, 0.0225])


def step(p: dict[str, Any], subs: list[SubTask], objs: dict[str, GroundedObject], ee: list[float],
         width: float = 0.08) -> Current | Missing | None:  # fmt: skip
    return current_phase(p, subs, objs, set(objs), np.asarray(ee, float), width, CFG)


def test_pick_then_place_phases_in_order() -> None:
    subs = [SubTask(verb="pick", target="cube"), SubTask(verb="place", target="cube",
            destination="bowl")]  # fmt: skip
    objs = {"cube": CUBE, "bowl": BOWL}
    p = new_progress()
    cur = step(p, subs, objs, [0.4, 0.0, 0.3])
    assert isinstance(cur, Current) and cur.phase.name == "hover" and cur.phase.grip == 0.0
    hover = cur.phase.target
    assert hover is not None
    assert np.allclose(hover[:2], [0.5, 0.1]) and hover[2] > CUBE.hi[2]  # approach from above
    cur = step(p, subs, objs, list(hover))
    assert isinstance(cur, Current) and cur.phase.name == "descend"
    grasp = cur.phase.target
    assert grasp is not None and abs(grasp[2] - 0.02) < 1e-9
    cur = step(p, subs, objs, list(grasp))
    assert isinstance(cur, Current) and cur.phase.name == "close" and cur.phase.target is None
    record_plan(p, grasp, cur, cur.phase.hold_steps)  # the fingers had their steps
    cur = step(p, subs, objs, list(grasp), width=0.04)
    assert isinstance(cur, Current) and cur.phase.name == "lift" and cur.phase.grip == 1.0
    lifted = cur.phase.target
    assert lifted is not None and lifted[2] > grasp[2] + 0.05
    cur = step(p, subs, objs, list(lifted), width=0.04)  # holding: the pick is verified
    assert isinstance(cur, Current) and cur.sub_index == 1 and cur.phase.name == "carry"
    carry = cur.phase.target
    assert carry is not None and np.allclose(carry[:2], BOWL.center[:2])
    assert carry[2] > BOWL.hi[2] + 0.02  # the held cube clears the rim


def test_failed_grasp_is_retried_from_the_approach() -> None:
    subs = [SubTask(verb="pick", target="cube")]
    objs = {"cube": CUBE}
    p = new_progress()
    p["phase"] = 4  # past the lift, the last phase
    cur = step(p, subs, objs, [0.3, 0.0, 0.2], width=0.0)  # closed on nothing
    assert isinstance(cur, Current) and cur.sub_index == 0 and cur.phase.name == "hover"
    assert p["retries"] == 1
    p["phase"] = 4
    p["retries"] = CFG.max_retries
    assert step(p, subs, objs, [0.5, 0.1, 0.14], width=0.0) is None  # out of retries: move on


def test_stall_counts_as_arrival_near_the_goal_only() -> None:
    button = obj("red_button", [0.5, 0.0, 0.022], [0.024, 0.024, 0.022])
    subs = [SubTask(verb="push", target="red_button")]
    p = new_progress()
    p["phase"] = 1  # pressing
    ee = [0.5, 0.0, 0.05]  # 2 cm above the press target: the cap pushes back
    cur = step(p, subs, {"red_button": button}, ee)
    assert isinstance(cur, Current) and cur.phase.name == "press"
    record_plan(p, np.asarray(ee), cur, 4)
    cur = step(p, subs, {"red_button": button}, [0.5, 0.0, 0.049])
    assert isinstance(cur, Current) and cur.phase.name == "lift"
    far = new_progress()
    far["phase"], far["last_ee"], far["plans"] = 1, [0.5, 0.0, 0.2], 1
    cur = step(far, subs, {"red_button": button}, [0.5, 0.0, 0.2])  # stuck far away: keep going
    assert isinstance(cur, Current) and cur.phase.name == "press"


def test_unseen_object_is_missing() -> None:
    cur = step(
        new_progress(), [SubTask(verb="pick", target="peach")], {"cube": CUBE}, [0.4, 0, 0.3]
    )
    assert isinstance(cur, Missing) and cur.name == "peach"


def test_push_off_line_aborts_and_reapproaches() -> None:
    board = obj("board", [0.55, 0.0, 0.002], [0.17, 0.17, 0.002])
    block = obj("block", [0.45, -0.1, 0.024], [0.02, 0.02, 0.02])
    subs = [SubTask(verb="push", target="block", destination="board:center")]
    p = new_progress()
    cur = step(p, subs, {"board": board, "block": block}, [0.4, 0.0, 0.3])
    assert isinstance(cur, Current) and cur.phase.name == "hover"
    goal, u = p["memory"]["push_line"][:2]
    assert np.allclose(goal, [0.55, 0.0], atol=1e-6)
    pre = cur.phase.target
    assert pre is not None and float((np.asarray(pre[:2]) - block.center[:2]) @ np.asarray(u)) < 0
    p["phase"] = PUSH_PHASE
    moved = obj("block", [0.49, -0.0, 0.024], [0.02, 0.02, 0.02])  # slid 5 cm off the line
    cur = step(p, subs, {"board": board, "block": moved}, [0.47, -0.04, 0.02])
    # re-approached: first straight up from beside the block, then the hover behind it
    assert isinstance(cur, Current) and cur.phase.name == "raise" and p["retries"] == 1
    assert cur.phase.target is not None and np.allclose(cur.phase.target[:2], [0.47, -0.04])
    cur = step(p, subs, {"board": board, "block": moved}, list(cur.phase.target))
    assert isinstance(cur, Current) and cur.phase.name == "hover"


BOARD = obj("board", [0.55, 0.0, 0.002], [0.17, 0.17, 0.002])
TO_CENTRE = [SubTask(verb="push", target="block", destination="board:center")]


def pushing(block: GroundedObject, ee: list[float], line_from: GroundedObject) -> Current | None:
    """The phase chosen mid-push: the line fixed from ``line_from``, the block now at ``block``."""
    p = new_progress()
    step(p, TO_CENTRE, {"board": BOARD, "block": line_from}, [0.4, 0.0, 0.3])
    p["phase"] = PUSH_PHASE
    cur = step(p, TO_CENTRE, {"board": BOARD, "block": block}, ee)
    assert not isinstance(cur, Missing)
    return cur


def test_diagonal_push_comes_down_clear_of_the_block() -> None:
    # toward the centre from the top right: u = (0.71, −0.71), where the box's half extent
    # projected with signs (0.02·0.71 − 0.02·0.71) is 0 and the fingers came down on its corner
    block = obj("block", [0.45, 0.1, 0.02], [0.02, 0.02, 0.02])
    cur = step(new_progress(), TO_CENTRE, {"board": BOARD, "block": block}, [0.4, 0.0, 0.3])
    assert isinstance(cur, Current) and cur.phase.name == "hover" and cur.phase.target is not None
    pre = cur.phase.target[:2]
    gap = np.maximum(np.abs(pre - block.center[:2]) - block.half_extent[:2], 0.0)
    assert np.all(gap >= CLOSED_FINGERS_HALF_M) and float(np.linalg.norm(gap)) > 0.03


def test_push_stops_once_the_block_is_past_its_goal() -> None:
    start = obj("block", [0.45, 0.0, 0.02], [0.02, 0.02, 0.02])  # pushed along +x to (0.55, 0)
    past = obj("block", [0.585, 0.0, 0.02], [0.02, 0.02, 0.02])  # struck, slid 3.5 cm on
    cur = pushing(past, [0.545, 0.0, 0.02], start)
    assert isinstance(cur, Current) and cur.phase.name == "back"  # not pushed on from behind
    short = obj("block", [0.515, 0.0, 0.02], [0.02, 0.02, 0.02])
    cur = pushing(short, [0.475, 0.0, 0.02], start)
    assert isinstance(cur, Current) and cur.phase.name == "push"


def test_a_push_lost_near_its_goal_ends_there_and_one_lost_far_off_is_retried() -> None:
    start = obj("block", [0.45, 0.0, 0.02], [0.02, 0.02, 0.02])  # pushed along +x to (0.55, 0)
    # drifted 2 cm sideways 2.8 cm short of the goal: the fingers are beside it as seen from the
    # goal, yet it is within the verifier's 4 cm: done, not another attempt from scratch
    near = obj("block", [0.53, 0.02, 0.02], [0.02, 0.02, 0.02])
    cur = pushing(near, [0.49, 0.0, 0.02], start)
    assert isinstance(cur, Current) and cur.phase.name == "back"
    # the same loss 5.8 cm away is retried
    far = obj("block", [0.50, 0.03, 0.02], [0.02, 0.02, 0.02])
    cur = pushing(far, [0.46, 0.0, 0.02], start)
    assert isinstance(cur, Current) and cur.phase_index < PUSH_PHASE


def test_after_a_push_the_fingers_draw_back_off_the_block_before_they_rise() -> None:
    start = obj("block", [0.45, 0.0, 0.02], [0.02, 0.02, 0.02])  # pushed along +x
    there = obj("block", [0.55, 0.0, 0.02], [0.02, 0.02, 0.02])
    p = new_progress()
    step(p, TO_CENTRE, {"board": BOARD, "block": start}, [0.4, 0.0, 0.3])
    p["phase"] = PUSH_PHASE
    objs = {"board": BOARD, "block": there}
    cur = step(p, TO_CENTRE, objs, [0.51, 0.0, 0.02])
    assert isinstance(cur, Current) and cur.phase.name == "back" and cur.phase.target is not None
    back = np.asarray(cur.phase.target)
    # straight back along the line, at push height: off the block's face before any rise
    assert np.allclose(back, [0.51 - PUSH_BACK_OFF_M, 0.0, back[2]]) and back[2] < 0.05
    # ... to a point fixed when the push ended, not one that runs ahead of the hand
    cur = step(p, TO_CENTRE, objs, [0.502, 0.001, 0.02])
    assert isinstance(cur, Current) and np.allclose(cur.phase.target, back)
    # there: straight up
    cur = step(p, TO_CENTRE, objs, list(back))
    assert isinstance(cur, Current) and cur.phase.name == "lift"
    assert np.allclose(cur.phase.target[:2], back[:2]) and cur.phase.target[2] > 0.05


def test_push_with_the_fingers_ahead_of_the_block_is_reapproached() -> None:
    start = obj("block", [0.45, 0.0, 0.02], [0.02, 0.02, 0.02])
    slipped = obj("block", [0.48, 0.01, 0.02], [0.02, 0.02, 0.02])  # the fingers went past it
    cur = pushing(slipped, [0.52, 0.0, 0.02], start)
    assert isinstance(cur, Current) and cur.phase.name == "raise"


# dev seed 35, move_blocks_to_areas: the pink block pushed along +y toward the bottom right
# corner (goal ≈ (0.66, 0.12)); the camera saw only a 1.5 mm sliver of its +x edge past the hand
SEED35_FULL = GroundedObject(
    "block", np.array([0.6694, -0.106, 0.0205]), np.array([0.6501, -0.1255, 0.0]),
    np.array([0.6886, -0.0865, 0.0411]), 107,
)  # fmt: skip
SEED35_SLIVER = GroundedObject(
    "block", np.array([0.70, -0.0298, 0.0177]), np.array([0.6993, -0.0482, 0.0]),
    np.array([0.7008, -0.0113, 0.0355]), 23,
)  # fmt: skip
SEED35_EE = np.array([0.6804, -0.1002, 0.0201])  # the block truly at (0.682, −0.034)
EYE = np.array([0.95, 0.0, 0.85])  # the sim's camera


def test_dev_seed_35_push_goes_on_when_the_hand_hides_most_of_the_block() -> None:
    board = obj("board", [0.5513, 0.0026, 0.002], [0.1625, 0.1768, 0.002])
    subs = [SubTask(verb="push", target="block", destination="board:bottom_right")]
    seen = complete_hidden(SEED35_SLIVER, SEED35_FULL, SEED35_EE, EYE, 0.15)
    assert abs(float(seen.center[0]) - 0.682) < 0.005  # the sliver alone: 1.8 cm off
    # the raw sliver lies 4 cm beside the fingers: taken as off the line, the push was given up
    # and re-approached (three times on this seed, out of steps at the end). Completed, it is
    # where the block is; left a sliver (under half the block's size), the push goes by where
    # the fingers push it
    for block in (seen, SEED35_SLIVER):
        p = new_progress()
        step(p, subs, {"board": board, "block": SEED35_FULL}, [0.6695, -0.106, 0.1423])
        p["phase"] = PUSH_PHASE
        cur = step(p, subs, {"board": board, "block": block}, list(SEED35_EE))
        assert isinstance(cur, Current) and cur.phase.name == "push"


def test_region_points_follow_the_image_convention() -> None:
    board = obj("board", [0.55, 0.0, 0.002], [0.17, 0.17, 0.002])
    tl, br = region_point(board, "top_left"), region_point(board, "bottom_right")
    assert tl[0] < 0.5 and tl[1] < -0.05  # image top = robot side (−x), left = −y
    assert br[0] > 0.6 and br[1] > 0.05
    assert np.allclose(region_point(board, "center"), [0.55, 0.0])


def test_off_table_goal_takes_the_near_edge_unless_blocked() -> None:
    flat = obj("flat_block", [0.5, 0.2, 0.01], [0.04, 0.04, 0.01])
    lo, hi = np.array([0.15, -0.35]), np.array([0.85, 0.35])
    g = off_table_goal(flat, lo, hi, [])
    assert g[1] > 0.35 and abs(g[0] - 0.5) < 1e-9
    in_the_way = obj("upright_block", [0.5, 0.3, 0.04], [0.015, 0.015, 0.04])
    assert off_table_goal(flat, lo, hi, [in_the_way])[1] < -0.35


def test_sweep_covers_the_surface_with_the_tool() -> None:
    spill = obj("spill", [0.55, 0.0, 0.001], [0.045, 0.06, 0.001])
    pts = sweep_points(spill, np.array([0.05, 0.025, 0.01]))
    assert len(pts) == 2  # a 10 cm towel covers the 9 cm spill in one pass
    assert pts[:, 1].min() < -0.06 - 0.025 and pts[:, 1].max() > 0.06 + 0.025
    wide = obj("spill", [0.55, 0.0, 0.001], [0.12, 0.06, 0.001])
    assert len(sweep_points(wide, np.array([0.05, 0.025, 0.01]))) == 6


def test_sweep_with_a_degenerate_tool_extent_still_covers_the_surface() -> None:
    spill = obj("spill", [0.55, 0.0, 0.001], [0.045, 0.06, 0.001])
    pts = sweep_points(spill, np.zeros(3))  # the tool was barely seen when it was picked
    assert np.isfinite(pts).all() and len(pts) >= 2
    assert pts[:, 1].min() < -0.06 and pts[:, 1].max() > 0.06


def test_a_half_hidden_sighting_is_replaced_by_the_fuller_earlier_one() -> None:
    from services.planner.traj.skills import update_best

    towel = obj("towel", [0.44, -0.27, 0.01], [0.05, 0.025, 0.01])
    half = GroundedObject("towel", np.array([0.48, -0.27, 0.01]), np.array([0.47, -0.29, 0.0]),
                          np.array([0.49, -0.25, 0.02]), 20)  # fmt: skip
    best: dict[str, Any] = {}
    far = np.array([0.7, 0.2, 0.2])
    update_best(best, towel, far)
    update_best(best, half, far)  # a part of it: the fuller one stays
    assert best["towel"][3] == 100
    full = {"towel": GroundedObject("towel", *(np.asarray(v) for v in best["towel"][:3]), 100)}
    subs = [SubTask(verb="pick", target="towel")]
    p = new_progress()
    cur = current_phase(p, subs, {"towel": half}, {"towel"}, far, 0.08, CFG, full)
    assert isinstance(cur, Current) and cur.phase.target is not None
    assert np.allclose(cur.phase.target[:2], [0.44, -0.27])  # aims at the whole towel
    moved = obj("towel", [0.6, 0.1, 0.01], [0.05, 0.025, 0.01])
    update_best(best, moved, np.array([0.3, 0.35, 0.2]))  # outside the old extent: it moved
    assert np.allclose(best["towel"][0][:2], [0.6, 0.1])
