"""move_to_area (Language-Table *move to area*): push the block to a named area of the board.

Areas are named as seen in the camera image: the camera faces the robot, so the image's top is
the robot's side of the board (smaller x) and the image's left is the robot's right (smaller y).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.sim.tasks.base import DOWN_ROT, Task, Waypoint, colour, register, sample_xy
from services.sim.world import box

BOARD_CENTER_M = (0.55, 0.0)
BOARD_HALF_M = (0.17, 0.17, 0.0008)
AREA_OFFSET_M = 0.11
AREA_RADIUS_M = 0.06  # success: block centre within this of the area point
BLOCK_HALF_M = 0.02
PUSH_Z_M = 0.02
AREAS: dict[str, tuple[float, float]] = {  # (dx, dy) from the board centre
    "top left corner": (-AREA_OFFSET_M, -AREA_OFFSET_M),
    "top right corner": (-AREA_OFFSET_M, AREA_OFFSET_M),
    "bottom left corner": (AREA_OFFSET_M, -AREA_OFFSET_M),
    "bottom right corner": (AREA_OFFSET_M, AREA_OFFSET_M),
    "center": (0.0, 0.0),
}


@register
class MoveToArea(Task):
    name = "move_to_area"
    step_limit = 80
    templates = (
        "push the block to the {area} of the board",
        "move the green block to the {area} of the board",
        "slide the block into the {area} of the board",
        "put the block in the {area} of the board",
    )

    def build(self) -> None:
        names = list(AREAS)
        self.area = names[int(self.rng.integers(len(names)))]
        goal = self.goal_xy()
        cx, cy = BOARD_CENTER_M
        lim = BOARD_HALF_M[0] - 0.04
        block = sample_xy(self.rng, (cx - lim, cx + lim), (cy - lim, cy + lim), [(goal, 0.12)])
        # a painted mat (no collision): no edge for the block to catch on
        self.world.add_visual("board", BOARD_HALF_M, colour("board"), (cx, cy, BOARD_HALF_M[2]))
        self.world.create(
            "block",
            [box((BLOCK_HALF_M,) * 3)],
            colour("block"),
            (*block, BLOCK_HALF_M),
            mass_kg=0.1,
            friction=0.4,
        )
        self.instruction = self.pick_instruction(area=self.area)

    def goal_xy(self) -> np.ndarray:
        goal: np.ndarray = np.asarray(BOARD_CENTER_M) + np.asarray(AREAS[self.area])
        return goal

    def subgoals(self) -> list[bool]:
        d = np.linalg.norm(self.world.position("block")[:2] - self.goal_xy())
        return [bool(d < AREA_RADIUS_M)]

    def state(self) -> dict[str, Any]:
        return {**super().state(), "area": self.area}

    def arrange_goal(self) -> None:
        g = self.goal_xy()
        self.world.set_pose("block", (*g, BLOCK_HALF_M))
        # retreat toward the robot and up, so the gripper does not hide the block from the camera
        self.robot.teleport(np.array([g[0] - 0.12, g[1], 0.15]), DOWN_ROT, grip_closed=True)

    def expert_plan(self) -> list[Waypoint]:
        g = self.goal_xy()
        p = self.world.position("block")[:2]
        # aim a little past the centre of the area so the block stops well inside it
        return (
            self.push_legs("block", g, contact_m=0.035, z=PUSH_Z_M)
            if np.linalg.norm(g - p) > 0.015
            else []
        )
