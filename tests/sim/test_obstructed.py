"""Obstructed variants: obstacles across the straight paths, interference, named, the expert
going over them, the straight move hitting them."""

from __future__ import annotations

import numpy as np
import pytest

from services.sim.core import TASKS, make_env
from services.sim.tasks.obstacle_paths import PATHS
from services.sim.tasks.obstructed import VARIANTS
from services.vlm_gateway.scene import Vocabulary, parse_instruction

SIZE = (64, 64)


@pytest.mark.parametrize("task", [v.name for v in VARIANTS])
def test_each_obstacle_stands_across_a_straight_path_and_is_named(task: str) -> None:
    cls = TASKS[task]
    assert set(cls.obstacles) <= set(cls.interference)  # type: ignore[attr-defined]
    env = make_env(task, 7, SIZE)
    try:
        t = env.task
        legs = PATHS[t.base]  # type: ignore[attr-defined]
        paths = legs(t)
        for name, k in zip(t.obstacles, t.blocked, strict=True):  # type: ignore[attr-defined]
            a, b = paths[k]
            o = env.world.position(name)
            d = b[:2] - a[:2]
            f = float((o[:2] - a[:2]) @ d / (d @ d))
            assert 0.15 < f < 0.85, (name, f)
            off = np.linalg.norm(a[:2] + f * d - o[:2])
            assert off < 0.015, (name, off)  # on the line, within the fingers' reach
            top = 2 * o[2]
            assert top > a[2] + f * (b[2] - a[2]) + 0.02  # taller than the path where it crosses
        _, subtasks = parse_instruction(t.instruction, Vocabulary.load(), task)
        assert "without" in t.instruction
        for s in subtasks:  # the local parser reads the clause as what to avoid
            assert set(t.obstacles) <= set(s.avoid), (t.instruction, s)  # type: ignore[attr-defined]
    finally:
        env.close()


def test_moving_straight_to_the_first_sub_goal_knocks_the_obstacle() -> None:
    env = make_env("put_in_bowl+obstacles", 11, SIZE)
    try:
        (_, b), _ = PATHS["put_in_bowl"](env.task)
        for _ in range(40):
            d = b - env.ee_position()
            if np.linalg.norm(d) < 0.01:
                break
            step = d * min(1.0, 0.03 / float(np.linalg.norm(d)))
            _, _, info = env.act(np.array([*step, 0, 0, 0, 0.0]))
        assert info["interference_moved"] is True
        assert env.task.disturbed == {"vase"}
    finally:
        env.close()


def test_a_displaced_obstacle_fails_an_otherwise_solved_episode() -> None:
    env = make_env("push_button+obstacles", 5, SIZE)
    try:
        v = env.world.position("vase")
        env.world.set_pose("vase", (v[0] + 0.05, v[1], v[2]))
        env.task.pressed[env.task.target] = True  # type: ignore[attr-defined]
        env.task.update()
        info = env.info()
        assert info["task_success"] is True and info["interference_moved"] is True
        assert info["success"] is False
    finally:
        env.close()


def test_layouts_are_per_seed_and_reproducible() -> None:
    a, b, c = (make_env("wipe_spill+obstacles", s, SIZE) for s in (3, 3, 4))
    try:
        assert a.object_positions() == b.object_positions() and a.instruction == b.instruction
        assert a.object_positions()["vase"] != c.object_positions()["vase"]
    finally:
        for e in (a, b, c):
            e.close()
