"""put_in_bowl (real-world *put banana*): grasp the cube, then place it in the bowl."""

from __future__ import annotations

import numpy as np

from services.sim.tasks.base import DOWN_ROT, Task, Waypoint, colour, const, register, sample_xy
from services.sim.world import box, cylinder

CUBE_HALF_M = 0.02
BOWL_RADIUS_M, BOWL_WALL_H_M, BOWL_WALLS = 0.07, 0.045, 12
IN_BOWL_RADIUS_M = 0.055
GRASPED_LIFT_M = 0.03


def bowl_shapes(radius: float, wall_h: float, walls: int) -> list[dict[str, object]]:
    """A flat base ringed by short walls: a container the cube can rest in."""
    shapes: list[dict[str, object]] = [cylinder(radius, 0.006, pos=(0, 0, 0.003))]
    chord = 2 * radius * np.tan(np.pi / walls) * 0.55
    for k in range(walls):
        a = 2 * np.pi * k / walls
        pos = (radius * np.cos(a), radius * np.sin(a), wall_h / 2)
        orn = (0, 0, np.sin(a / 2), np.cos(a / 2))
        shapes.append(box((0.005, chord + 0.004, wall_h / 2), pos=pos, orn=orn))
    return shapes


@register
class PutInBowl(Task):
    name = "put_in_bowl"
    n_subgoals = 2
    step_limit = 80
    BOWL_XY_M = ((0.45, 0.65), (-0.22, 0.22))  # where the bowl and the cube are drawn from
    CUBE_XY_M = ((0.4, 0.68), (-0.25, 0.25))
    APART_M = 0.2
    templates = (
        "put the cube in the bowl",
        "place the orange cube into the blue bowl",
        "pick up the cube and drop it in the bowl",
        "move the block into the bowl",
    )

    def build(self) -> None:
        bowl = sample_xy(self.rng, *self.BOWL_XY_M)
        cube = sample_xy(self.rng, *self.CUBE_XY_M, [(bowl, self.APART_M)])
        yaw = self.rng.uniform(-0.5, 0.5)
        self.world.create(
            "bowl",
            bowl_shapes(BOWL_RADIUS_M, BOWL_WALL_H_M, BOWL_WALLS),
            colour("bowl"),
            (*bowl, 0.0),
            friction=0.6,
        )
        self.world.create(
            "cube",
            [box((CUBE_HALF_M,) * 3)],
            colour("cube"),
            (*cube, CUBE_HALF_M),
            mass_kg=0.1,
            friction=1.0,
            orientation=(0, 0, np.sin(yaw / 2), np.cos(yaw / 2)),
        )
        self.instruction = self.pick_instruction()

    def grasped(self) -> bool:
        lifted = self.world.position("cube")[2] > CUBE_HALF_M + GRASPED_LIFT_M
        return lifted and self.world.in_contact("cube", "panda")

    def in_bowl(self) -> bool:
        c, b = self.world.position("cube"), self.world.position("bowl")
        near = np.linalg.norm(c[:2] - b[:2]) < IN_BOWL_RADIUS_M
        return bool(near and c[2] < BOWL_WALL_H_M and not self.world.in_contact("cube", "panda"))

    def subgoals(self) -> list[bool]:
        inside = self.in_bowl()
        return [self.grasped() or inside, inside]

    def success(self) -> bool:
        return self.in_bowl()

    def arrange_goal(self) -> None:
        b = self.world.position("bowl")
        self.world.set_pose("cube", (b[0], b[1], 0.006 + CUBE_HALF_M))
        self.robot.teleport(np.array([b[0], b[1], 0.16]), DOWN_ROT, grip_closed=False)

    def expert_plan(self) -> list[Waypoint]:
        b = self.world.position("bowl")
        legs = self.pick_legs("cube", grasp_z=CUBE_HALF_M)
        return [
            *legs,
            Waypoint(const([b[0], b[1], 0.16]), 1.0, tol_m=0.01),
            Waypoint(const([b[0], b[1], 0.09]), 1.0, tol_m=0.01, speed_m=0.03),
            Waypoint(const([b[0], b[1], 0.09]), 0.0, tol_m=1.0, hold_steps=4),
            Waypoint(const([b[0], b[1], 0.16]), 0.0, tol_m=0.02),
        ]
