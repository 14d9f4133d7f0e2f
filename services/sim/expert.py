"""Scripted experts: follow each task's waypoint plan from ground truth, re-planning until success.

Entry points: ``make_expert(env)`` → a fresh :class:`Expert`; ``expert_action(env)`` → the next
action of the expert bound to ``env`` (created on first use; bound again after ``reset_expert``).
"""

from __future__ import annotations

import numpy as np

from services.sim.env import SimEnv
from services.sim.tasks.base import Waypoint

MAX_REPLANS = 12


class Expert:
    """Follows ``env.task.expert_plan()``; reads ground truth, so for evaluation and data only."""

    def __init__(self, env: SimEnv) -> None:
        self.env = env
        self.plan: list[Waypoint] = []
        self.leg = 0
        self.held = 0
        self.replans = 0
        self.grip = 0.0

    def _next_plan(self) -> bool:
        if self.replans >= MAX_REPLANS or self.env.task.success():
            return False
        self.plan, self.leg, self.held = self.env.task.expert_plan(), 0, 0
        self.replans += 1
        return bool(self.plan)

    def act(self) -> np.ndarray:
        """The next 7-D action (zero motion, gripper kept, once the plan is exhausted)."""
        ee = self.env.ee_position()
        for _ in range(8):  # legs already satisfied are skipped within one call
            if self.leg >= len(self.plan) and not self._next_plan():
                break
            wp = self.plan[self.leg]
            d = wp.target() - ee
            reached = float(np.linalg.norm(d)) < wp.tol_m or (wp.until is not None and wp.until())
            if not reached:
                self.grip = wp.grip
                return self._action(d, wp.speed_m, wp.grip)
            if self.held < wp.hold_steps:
                self.held += 1
                self.grip = wp.grip
                return self._action(np.zeros(3), wp.speed_m, wp.grip)
            self.leg, self.held = self.leg + 1, 0
        return self._action(np.zeros(3), 0.0, self.grip)

    def _action(self, d: np.ndarray, speed_m: float, grip: float) -> np.ndarray:
        n = float(np.linalg.norm(d))
        step = d * min(1.0, speed_m / n) if n > 1e-12 else d
        return np.array([*step, 0.0, 0.0, 0.0, grip], dtype=np.float32)


def make_expert(env: SimEnv) -> Expert:
    return Expert(env)


def expert_action(env: SimEnv) -> np.ndarray:
    """The scripted expert's next action for ``env`` (one expert per env, kept on the env)."""
    if not isinstance(env.expert, Expert):
        env.expert = Expert(env)
    return env.expert.act()


def reset_expert(env: SimEnv) -> None:
    env.expert = None


def run_expert(env: SimEnv, max_steps: int | None = None) -> dict[str, object]:
    """Run the expert to success or the step limit; returns the final info."""
    expert = Expert(env)
    info: dict[str, object] = env.info()
    for _ in range(max_steps or env.step_limit):
        _, done, info = env.act(expert.act())
        if done:
            break
    return info
