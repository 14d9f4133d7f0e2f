"""long_horizon (*put the peach on the plate and clean the table*): two sub-tasks in order."""

from __future__ import annotations

import numpy as np

from services.sim.tasks.base import Waypoint, colour, const, register, sample_xy
from services.sim.tasks.put_in_bowl import bowl_shapes
from services.sim.tasks.wipe_spill import (
    WIPED_FRACTION,
    Spill,
    SpillTask,
    add_towel,
    arrange_wiped,
    clear_of_sweep,
    wipe_legs,
)
from services.sim.world import sphere

PEACH_RADIUS_M = 0.025
PLATE_RADIUS_M, PLATE_RIM_H_M = 0.075, 0.014
ON_PLATE_RADIUS_M = 0.06


@register
class LongHorizon(SpillTask):
    name = "long_horizon"
    n_subgoals = 2
    step_limit = 200
    templates = (
        "put the peach on the plate and clean the table",
        "place the peach on the plate, then wipe up the spill",
        "put the fruit on the dish and wipe the spill with the towel",
        "move the peach onto the plate and then clean up the water",
    )

    def build(self) -> None:
        spill = sample_xy(self.rng, (0.5, 0.62), (-0.1, 0.1))
        for _ in range(1000):
            plate = sample_xy(self.rng, (0.4, 0.7), (-0.28, 0.28), [(spill, 0.22)])
            if clear_of_sweep(plate, spill):
                break
        else:
            raise RuntimeError("could not place the plate")
        peach = sample_xy(self.rng, (0.4, 0.7), (-0.28, 0.28), [(spill, 0.17), (plate, 0.18)])
        towel = sample_xy(
            self.rng, (0.4, 0.7), (-0.28, 0.28), [(spill, 0.2), (plate, 0.17), (peach, 0.13)]
        )
        self.spill = Spill(self.world, spill)
        self.world.create(
            "plate",
            bowl_shapes(PLATE_RADIUS_M, PLATE_RIM_H_M, 14),
            colour("plate"),
            (*plate, 0.0),
            friction=0.8,
        )
        self.world.create(
            "peach",
            [sphere(PEACH_RADIUS_M)],
            colour("peach"),
            (*peach, PEACH_RADIUS_M),
            mass_kg=0.08,
            friction=1.0,
        )
        self.world.client.changeDynamics(
            self.world.uid("peach"), -1, rollingFriction=0.002, spinningFriction=0.002
        )
        add_towel(self.world, towel)
        self.instruction = self.pick_instruction()

    def on_plate(self) -> bool:
        p, q = self.world.position("peach"), self.world.position("plate")
        near = np.linalg.norm(p[:2] - q[:2]) < ON_PLATE_RADIUS_M
        return bool(near and p[2] < 0.06 and not self.world.in_contact("peach", "panda"))

    def update(self) -> None:
        self.spill.update()
        super().update()

    def subgoals(self) -> list[bool]:
        return [self.on_plate(), self.spill.fraction() >= WIPED_FRACTION]

    def arrange_goal(self) -> None:
        q = self.world.position("plate")
        self.world.set_pose("peach", (q[0], q[1], 0.006 + PEACH_RADIUS_M))
        arrange_wiped(self, self.spill)

    def expert_plan(self) -> list[Waypoint]:
        if not self.on_plate():
            q = self.world.position("plate")
            return [
                *self.pick_legs("peach", grasp_z=PEACH_RADIUS_M),
                Waypoint(const([q[0], q[1], 0.16]), 1.0, tol_m=0.01),
                Waypoint(const([q[0], q[1], 0.07]), 1.0, tol_m=0.01, speed_m=0.03),
                Waypoint(const([q[0], q[1], 0.07]), 0.0, tol_m=1.0, hold_steps=4),
                Waypoint(const([q[0], q[1], 0.16]), 0.0, tol_m=0.02),
            ]
        return wipe_legs(self, self.spill)
