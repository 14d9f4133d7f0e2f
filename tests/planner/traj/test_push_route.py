"""The pushed object's route: straight when clear, one via point around what stands in the way,
and the push skill executing the route leg by leg."""

from __future__ import annotations

import numpy as np

from services.common.gateway_api import SubTask
from services.planner.traj.config import TrajConfig
from services.planner.traj.controller import Current, current_phase, new_progress
from services.planner.traj.grounding import GroundedObject
from services.planner.traj.push_route import (
    MAX_DETOUR,
    MIN_LEG_M,
    _leg_points,
    push_route,
    shortfall,
)
from services.planner.traj.skills import PUSH_LEG_PHASES, PUSH_PHASE

CFG = TrajConfig()
TABLE_LO, TABLE_HI = np.asarray(CFG.table_lo_m), np.asarray(CFG.table_hi_m)
HALF = np.array([0.02, 0.02])


def obj(name: str, center: list[float], half: list[float]) -> GroundedObject:
    c, h = np.asarray(center), np.asarray(half)
    return GroundedObject(name, c, c - h, c + h, 100)


def route(start: list[float], goal: list[float], others: list[list[float]]) -> list[np.ndarray]:
    c = np.asarray(others, float).reshape(-1, 2)
    return push_route(np.asarray(start), np.asarray(goal), HALF, 0.06, c - 0.02, c + 0.02,
                      TABLE_LO, TABLE_HI)  # fmt: skip


def test_clear_line_is_pushed_straight() -> None:
    r = route([0.45, -0.1], [0.55, 0.1], [[0.6, -0.1], [0.4, 0.12]])
    assert len(r) == 1 and np.allclose(r[0], [0.55, 0.1])


def test_block_on_the_line_is_gone_around_with_both_legs_clear() -> None:
    start, goal, other = np.array([0.45, -0.1]), np.array([0.45, 0.1]), np.array([0.455, 0.0])
    r = route(list(start), list(goal), [list(other)])
    assert len(r) == 2 and np.allclose(r[1], goal)
    via = r[0]
    lo, hi = other[None] - 0.02, other[None] + 0.02
    need = float(np.linalg.norm(HALF))
    for a, b in ((start, via), (via, goal)):
        assert shortfall(_leg_points(a[None], b[None], 0.06), lo, hi, need)[0] == 0.0
    # the detour is a short one: the block is passed on one side, not sent across the table
    detour = np.linalg.norm(via - start) + np.linalg.norm(goal - via)
    assert detour <= MAX_DETOUR * np.linalg.norm(goal - start)


def test_nothing_clear_is_pushed_straight() -> None:
    # the goal itself is taken: no detour helps, and none is made
    r = route([0.45, -0.1], [0.45, 0.1], [[0.45, 0.13], [0.47, 0.0]])
    assert len(r) == 1 and np.allclose(r[0], [0.45, 0.1])


def test_starting_beside_another_only_asks_to_come_no_closer() -> None:
    # touching a neighbour on its left and pushed away from it: straight, not a detour
    assert len(route([0.45, -0.05], [0.45, 0.12], [[0.45, -0.092]])) == 1
    # ... but pushed along past it, the route goes round (away from it first)
    r = route([0.45, -0.05], [0.5, -0.24], [[0.49, -0.09]])
    assert len(r) == 2 and r[0][0] < 0.45


def test_detours_stay_short_and_legs_long_enough_to_steer() -> None:
    start, goal = np.array([0.40, -0.12]), np.array([0.62, 0.12])
    for other in ([0.51, 0.0], [0.47, -0.04], [0.55, 0.05]):
        r = route(list(start), list(goal), [other])
        assert len(r) == 2
        via = r[0]
        first, second = np.linalg.norm(via - start), np.linalg.norm(goal - via)
        assert min(first, second) >= MIN_LEG_M
        assert first + second <= MAX_DETOUR * np.linalg.norm(goal - start)


def test_push_skill_runs_the_route_leg_by_leg() -> None:
    board = obj("board", [0.55, 0.0, 0.002], [0.17, 0.17, 0.002])
    block = obj("block", [0.55, -0.22, 0.024], [0.02, 0.02, 0.02])
    placed = obj("other", [0.553, -0.11, 0.024], [0.02, 0.02, 0.02])  # between it and the centre
    flat = obj("spill", [0.55, -0.16, 0.001], [0.03, 0.03, 0.001])  # flat: pushed over
    objs = {"board": board, "block": block, "other": placed, "spill": flat}
    subs = [SubTask(verb="push", target="block", destination="board:center")]
    p = new_progress()
    cur = current_phase(p, subs, objs, set(objs), np.array([0.4, 0.0, 0.3]), 0.0, CFG)
    assert isinstance(cur, Current) and cur.phase.name == "hover"
    via, goal = (np.asarray(q) for q in p["memory"]["push_route"])
    assert np.allclose(goal, [0.55, 0.0], atol=1e-6)
    assert np.allclose(p["memory"]["push_line"][0], via)  # the first leg ends at the via point
    # the hover comes down behind the block on the line to the via point, not to the goal
    u = (via - block.center[:2]) / np.linalg.norm(via - block.center[:2])
    pre = np.asarray(cur.phase.target[:2])
    assert float((pre - block.center[:2]) @ u) < -0.03
    # the block reached the via point, the lift done: the second leg starts from where it is
    moved = obj("block", [*via, 0.024], [0.02, 0.02, 0.02])
    objs["block"] = moved
    p["phase"] = PUSH_LEG_PHASES  # past the first leg's lift
    ee = np.array([*(via - u * 0.05), 0.1])
    cur = current_phase(p, subs, objs, set(objs), ee, 0.0, CFG)
    assert isinstance(cur, Current) and cur.phase.name == "hover"  # raised already: come round
    assert p["memory"]["push_leg"] == 1 and np.allclose(p["memory"]["push_line"][0], goal)
    w = np.asarray(p["memory"]["push_line"][1])
    assert np.allclose(w, (goal - via) / np.linalg.norm(goal - via))
    # pushing the second leg: steered toward the goal, from behind the block
    p["phase"] = PUSH_LEG_PHASES + PUSH_PHASE
    ee = np.array([*(via - w * 0.045), 0.02])
    cur = current_phase(p, subs, objs, set(objs), ee, 0.0, CFG)
    assert isinstance(cur, Current) and cur.phase.name == "push"
    assert float((np.asarray(cur.phase.target[:2]) - ee[:2]) @ w) > 0.03


def test_a_push_too_short_to_go_round_anything_is_straight() -> None:
    assert len(route([0.45, -0.02], [0.45, 0.05], [[0.45, 0.0]])) == 1


def test_fingers_come_down_nearer_where_a_neighbour_stands_behind() -> None:
    board = obj("board", [0.55, 0.0, 0.002], [0.17, 0.17, 0.002])
    block = obj("block", [0.55, -0.063, 0.024], [0.02, 0.02, 0.02])
    # 4.6 cm to push toward -y; a neighbour stands where the fingers would usually come down
    behind = obj("other", [0.55, 0.04, 0.024], [0.02, 0.02, 0.02])
    objs = {"board": board, "block": block, "other": behind}
    subs = [SubTask(verb="push", target="block", destination="board:left")]
    ee = np.array([0.4, 0.0, 0.3])

    def pre(objects: dict[str, GroundedObject]) -> np.ndarray:
        p = new_progress()
        cur = current_phase(p, subs, objects, set(objects), ee, 0.0, CFG)
        assert isinstance(cur, Current) and cur.phase.name == "hover"
        return np.asarray(cur.phase.target[:2])

    alone = pre({"board": board, "block": block})
    near = pre(objs)
    d = lambda q: float(np.linalg.norm(q - block.center[:2]))  # noqa: E731
    assert d(near) < d(alone) - 0.009  # nearer the block than the usual 3 cm behind it
    # ... and the closed fingers there (1.1 × 2.3 cm half footprint) clear the neighbour
    gap = np.maximum(np.maximum(behind.lo[:2] - near, near - behind.hi[:2]) - [0.011, 0.023], 0)
    assert np.linalg.norm(gap) >= 0.005


def test_a_later_leg_waits_for_a_sighting_of_the_object_it_pushed() -> None:
    board = obj("board", [0.55, 0.0, 0.002], [0.17, 0.17, 0.002])
    block = obj("block", [0.55, -0.22, 0.024], [0.02, 0.02, 0.02])
    placed = obj("other", [0.553, -0.11, 0.024], [0.02, 0.02, 0.02])
    objs = {"board": board, "block": block, "other": placed}
    subs = [SubTask(verb="push", target="block", destination="board:center")]
    p = new_progress()
    current_phase(p, subs, objs, set(objs), np.array([0.4, 0.0, 0.3]), 0.0, CFG)
    via, goal = (np.asarray(q) for q in p["memory"]["push_route"])
    # the first leg pushed the block to the via point unseen (the hand hid it): the scene still
    # holds it where it began, so the second leg's line is provisional ...
    p["phase"] = PUSH_LEG_PHASES
    ee = np.array([*via, 0.1])
    unseen = set(objs) - {"block"}
    current_phase(p, subs, objs, unseen, ee, 0.0, CFG)
    assert p["memory"]["push_leg"] == 1 and p["memory"]["push_leg_unseen"]
    # ... and at the first sighting it is taken again from where the block is
    objs["block"] = obj("block", [*via, 0.024], [0.02, 0.02, 0.02])
    cur = current_phase(p, subs, objs, set(objs), ee, 0.0, CFG)
    assert isinstance(cur, Current) and not p["memory"]["push_leg_unseen"]
    w = np.asarray(p["memory"]["push_line"][1])
    assert np.allclose(w, (goal - via) / np.linalg.norm(goal - via))
    pre = np.asarray(cur.phase.target[:2])
    assert float((pre - via) @ w) < -0.03 and np.linalg.norm(pre - via) < 0.1
