"""push_off_table (RoboDesk push flat block): push the flat block off the table's side edge
without moving the upright block (the interference object)."""

from __future__ import annotations

import numpy as np

from services.sim.tasks.base import (
    DOWN_ROT,
    TABLE_Y_M,
    Task,
    Waypoint,
    colour,
    register,
)
from services.sim.world import box

FLAT_HALF_M = (0.04, 0.04, 0.01)
UPRIGHT_HALF_M = (0.015, 0.015, 0.04)
OFF_TABLE_Z_M = -0.05  # below the table top = off the table
PUSH_Z_M = 0.012


@register
class PushOffTable(Task):
    name = "push_off_table"
    interference = ("upright_block",)
    step_limit = 60
    templates = (
        "push the flat block off the table",
        "push the yellow block off the edge of the table",
        "shove the flat block off the table without touching the upright block",
        "slide the flat block off the table",
    )

    def build(self) -> None:
        self.side = 1.0 if self.rng.random() < 0.5 else -1.0
        fx = self.rng.uniform(0.42, 0.64)
        fy = self.side * self.rng.uniform(0.17, 0.23)
        ux = fx + self.rng.choice([-1.0, 1.0]) * self.rng.uniform(0.13, 0.18)
        ux = float(np.clip(ux, 0.33, 0.75))
        if abs(ux - fx) < 0.12:  # clipped into the corridor: go to the other side
            ux = fx - np.sign(ux - fx + 1e-9) * 0.14
        uy = self.rng.uniform(-0.12, 0.12)
        yaw = self.rng.uniform(-0.3, 0.3)
        orn = [0, 0, np.sin(yaw / 2), np.cos(yaw / 2)]
        self.world.create(
            "flat_block",
            [box(FLAT_HALF_M)],
            colour("flat_block"),
            (fx, fy, FLAT_HALF_M[2]),
            mass_kg=0.2,
            friction=0.5,
            orientation=orn,
        )
        self.world.create(
            "upright_block",
            [box(UPRIGHT_HALF_M)],
            colour("upright_block"),
            (ux, uy, UPRIGHT_HALF_M[2]),
            mass_kg=0.2,
            friction=0.6,
        )
        self.instruction = self.pick_instruction()

    def update(self) -> None:
        if not self.start:
            self.remember_start("flat_block")
        super().update()

    def subgoals(self) -> list[bool]:
        return [bool(self.world.position("flat_block")[2] < OFF_TABLE_Z_M)]

    def arrange_goal(self) -> None:
        x = self.world.position("flat_block")[0]
        self.world.set_pose("flat_block", (x, self.side * 0.6, -0.59))
        edge = np.array([x, self.side * (TABLE_Y_M[1] - 0.05), 0.1])  # near the edge, in view
        self.robot.teleport(edge, DOWN_ROT, grip_closed=True)

    def expert_plan(self) -> list[Waypoint]:
        p = self.world.position("flat_block")
        if p[2] < 0.0:  # falling already
            return []
        goal = np.array([p[0], self.side * (TABLE_Y_M[1] + 0.16)])
        return self.push_legs("flat_block", goal, contact_m=0.06, z=PUSH_Z_M)
