"""push_button (VP² RoboDesk push button): press the named one of three coloured buttons."""

from __future__ import annotations

from typing import Any

import numpy as np
import pybullet as pb

from services.sim.tasks.base import DOWN_ROT, Task, Waypoint, colour, const, register

COLOURS = ("red", "green", "blue")
HOUSING_RGB = (110, 110, 110)
HOUSING_HALF_M = (0.035, 0.035, 0.01)
CAP_RADIUS_M, CAP_HALF_H_M = 0.024, 0.012
CAP_TRAVEL_M = 0.016
PRESSED_M = 0.008  # cap pushed down this far = pressed
CAP_TOP_M = 2 * HOUSING_HALF_M[2] + 2 * CAP_HALF_H_M


@register
class PushButton(Task):
    name = "push_button"
    step_limit = 40
    ROW_X_M = (0.48, 0.62)  # where the row of buttons stands along x
    templates = (
        "push the {c} button",
        "press the {c} button",
        "push down the {c} button",
        "hit the {c} button",
    )

    def build(self) -> None:
        c = self.world.client
        slots = np.array([-0.16, 0.0, 0.16])[self.rng.permutation(3)]
        x0 = self.rng.uniform(*self.ROW_X_M)
        for col, y in zip(COLOURS, slots, strict=True):
            pos = [x0 + self.rng.uniform(-0.04, 0.04), y + self.rng.uniform(-0.02, 0.02), 0.0]
            self._button(f"{col}_button", pos, c)
        self.target = COLOURS[int(self.rng.integers(3))]
        self.instruction = self.pick_instruction(c=self.target)
        self.pressed = {col: False for col in COLOURS}

    def _button(self, name: str, pos: list[float], c: Any) -> None:
        hx, hy, hz = HOUSING_HALF_M
        housing_col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[hx, hy, hz])
        housing_vis = c.createVisualShape(
            pb.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=[v / 255 for v in HOUSING_RGB] + [1]
        )
        cap_col = c.createCollisionShape(
            pb.GEOM_CYLINDER, radius=CAP_RADIUS_M, height=2 * CAP_HALF_H_M
        )
        rgb = colour(name)
        cap_vis = c.createVisualShape(
            pb.GEOM_CYLINDER,
            radius=CAP_RADIUS_M,
            length=2 * CAP_HALF_H_M,
            rgbaColor=[v / 255 for v in rgb] + [1],
        )
        uid = c.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=housing_col,
            baseVisualShapeIndex=housing_vis,
            basePosition=[pos[0], pos[1], hz],
            linkMasses=[0.05],
            linkCollisionShapeIndices=[cap_col],
            linkVisualShapeIndices=[cap_vis],
            linkPositions=[[0, 0, hz + CAP_HALF_H_M]],
            linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0]],
            linkInertialFrameOrientations=[[0, 0, 0, 1]],
            linkParentIndices=[0],
            linkJointTypes=[pb.JOINT_PRISMATIC],
            linkJointAxis=[[0, 0, 1]],
        )
        c.changeDynamics(uid, 0, jointLowerLimit=-CAP_TRAVEL_M, jointUpperLimit=0.0)
        # the spring: a weak position servo holds the cap up until the gripper pushes it down
        c.setJointMotorControl2(uid, 0, pb.POSITION_CONTROL, targetPosition=0.0, force=6.0)
        self.world.add(name, uid)

    def depression_m(self, col: str) -> float:
        return -float(self.world.client.getJointState(self.world.uid(f"{col}_button"), 0)[0])

    def update(self) -> None:
        for col in COLOURS:
            self.pressed[col] = self.pressed[col] or self.depression_m(col) > PRESSED_M
        super().update()

    def subgoals(self) -> list[bool]:
        return [self.pressed[self.target]]

    def interference_moved(self) -> bool:
        """Another button pressed counts as disturbing it."""
        return any(v for col, v in self.pressed.items() if col != self.target)

    def segments(self) -> dict[str, list[tuple[int, int]]]:
        return {f"{col}_button": [(self.world.uid(f"{col}_button"), 0)] for col in COLOURS}

    def state(self) -> dict[str, Any]:
        return {**super().state(), "pressed": dict(self.pressed)}

    def set_state(self, state: dict[str, Any]) -> None:
        super().set_state(state)
        self.pressed = dict(state["pressed"])

    def _cap_xy(self) -> np.ndarray:
        return self.world.position(f"{self.target}_button")[:2]

    def arrange_goal(self) -> None:
        uid = self.world.uid(f"{self.target}_button")
        self.world.client.resetJointState(uid, 0, -0.012)
        press = np.array([*self._cap_xy(), CAP_TOP_M - 0.012])
        self.robot.teleport(press, DOWN_ROT, grip_closed=True)

    def expert_plan(self) -> list[Waypoint]:
        xy = self._cap_xy()
        return [
            Waypoint(const([*xy, CAP_TOP_M + 0.06]), 1.0, tol_m=0.01),
            Waypoint(
                const([*xy, CAP_TOP_M - 0.014]),
                1.0,
                tol_m=0.003,
                speed_m=0.02,
                until=lambda: self.pressed[self.target],
            ),
            Waypoint(const([*xy, CAP_TOP_M + 0.06]), 1.0, tol_m=0.01),
        ]
