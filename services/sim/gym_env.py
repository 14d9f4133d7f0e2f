"""Gymnasium interface over the same core: ``gymnasium.make("vlmpc/PutInBowl-v0")``.

Importing this module registers one id per task (``vlmpc/<CamelCaseTask>-v0``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from services.sim.env import SimEnv
from services.sim.robot import FINGER_OPEN_M, Limits
from services.sim.tasks import TASKS
from services.sim.world import CameraConfig

Obs = dict[str, np.ndarray]


def gym_id(task: str) -> str:
    parts = task.replace("+", "_").split("_")  # put_in_bowl+obstacles → PutInBowlObstacles
    return "vlmpc/" + "".join(part.capitalize() for part in parts) + "-v0"


class VlmpcEnv(gym.Env[Obs, np.ndarray]):
    """One task family; ``reset(seed=s)`` lays the scene out like ``make_env(task, s)``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012 - gym's API

    def __init__(
        self,
        task: str = "push_button",
        render_mode: str | None = None,
        width: int = 64,
        height: int = 64,
        camera: CameraConfig | None = None,
        limits: Limits | None = None,
    ) -> None:
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError("render_mode must be None or 'rgb_array'")
        self.task, self.render_mode = task, render_mode
        self.size = (width, height)
        self.camera_config, self.limits = camera, limits or Limits()
        lim = self.limits
        hi = np.array([lim.max_step_m] * 3 + [lim.max_rot_rad] * 3 + [1.0], np.float32)
        lo = -hi
        lo[6] = 0.0
        self.action_space = spaces.Box(lo, hi, dtype=np.float32)
        far = (camera or CameraConfig()).far_m
        self.observation_space = spaces.Dict(  # type: ignore[assignment]
            {
                "rgb": spaces.Box(0, 255, (height, width, 3), np.uint8),
                "depth": spaces.Box(0.0, far, (height, width), np.float32),
                "ee_position": spaces.Box(
                    np.asarray(lim.workspace_min_m, np.float32) - 0.05,
                    np.asarray(lim.workspace_max_m, np.float32) + 0.05,
                    dtype=np.float32,
                ),
                "gripper_width": spaces.Box(0.0, 2 * FINGER_OPEN_M, (1,), np.float32),
            }
        )
        self.sim: SimEnv | None = None

    def _obs(self) -> Obs:
        assert self.sim is not None
        rgb, depth = self.sim.render()
        width = np.clip(self.sim.robot.gripper_width_m(), 0.0, 2 * FINGER_OPEN_M)
        return {
            "rgb": rgb,
            "depth": depth,
            "ee_position": self.sim.ee_position().astype(np.float32),
            "gripper_width": np.array([width], np.float32),
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Obs, dict[str, Any]]:
        super().reset(seed=seed)
        layout = seed if seed is not None else int(self.np_random.integers(2**31 - 1))
        if self.sim is not None:
            self.sim.close()
        self.sim = SimEnv(self.task, layout, self.size, self.camera_config, self.limits)
        return self._obs(), {**self.sim.info(), "instruction": self.sim.instruction}

    def step(self, action: np.ndarray) -> tuple[Obs, float, bool, bool, dict[str, Any]]:
        if self.sim is None:
            raise RuntimeError("call reset() before step()")
        reward, _, info = self.sim.act(np.asarray(action, np.float64))
        return self._obs(), reward, bool(info["task_success"]), bool(info["truncated"]), info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self.sim is None:
            return None
        return self.sim.render()[0]

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None


for _name, _cls in TASKS.items():
    if gym_id(_name) not in gym.registry:
        gym.register(
            gym_id(_name),
            entry_point="services.sim.gym_env:VlmpcEnv",
            kwargs={"task": _name},
            max_episode_steps=_cls.step_limit,
        )
