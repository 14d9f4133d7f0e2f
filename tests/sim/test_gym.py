"""The Gymnasium interface: registered ids, spaces, seeding, the official env checker."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

import services.sim.gym_env  # noqa: F401 - registers the ids
from services.sim.core import TASKS, make_env
from services.sim.gym_env import VlmpcEnv, gym_id


def test_every_task_is_registered() -> None:
    assert gym_id("put_in_bowl") == "vlmpc/PutInBowl-v0"
    for task in TASKS:
        assert gym_id(task) in gym.registry


def test_env_checker_passes() -> None:
    env = VlmpcEnv("push_button", render_mode="rgb_array", width=32, height=32)
    check_env(env, skip_render_check=False)
    env.close()


def test_make_reset_step_render() -> None:
    env = gym.make("vlmpc/PutInBowl-v0", render_mode="rgb_array", width=32, height=24)
    obs, info = env.reset(seed=5)
    assert obs["rgb"].shape == (24, 32, 3) and obs["depth"].shape == (24, 32)
    assert "bowl" in info["instruction"] or "cube" in info["instruction"]
    same = make_env("put_in_bowl", 5, (32, 24))
    assert np.array_equal(obs["rgb"], same.render()[0])  # same layout as the core's seed
    same.close()
    obs2, reward, terminated, truncated, info = env.step(np.array([0.02, 0, 0, 0, 0, 0, 0]))
    assert obs2["ee_position"][0] > obs["ee_position"][0] + 0.015
    assert (reward, terminated, truncated) == (0.0, False, False)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and np.array_equal(frame, obs2["rgb"])
    env.close()
