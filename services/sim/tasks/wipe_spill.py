"""wipe_spill (real-world *wipe water*): take the towel, wipe the spill, avoid the bottle."""

from __future__ import annotations

from typing import Any

import numpy as np

from services.sim.tasks.base import (
    DOWN_ROT,
    Task,
    Waypoint,
    colour,
    const,
    register,
    sample_xy,
)
from services.sim.world import World, box, cylinder

TOWEL_HALF_M = (0.05, 0.025, 0.01)  # long axis along x; the fingers close across y
TILE_HALF_M = 0.015
SPILL_TILES = (3, 4)  # rows along x, columns along y: a 9 cm × 12 cm spill
WIPED_FRACTION = 0.9
TOWEL_LOW_M = 0.018  # towel centre below this = its underside (nearly) on the table
GRASP_Z_M = 0.012
SWEEP_Z_M = 0.009  # press the towel onto the table while sweeping
CARRY_Z_M = 0.16
HIDDEN_Z_M = -0.3  # wiped tiles go under the table top, out of the camera's view
BOTTLE_RADIUS_M, BOTTLE_H_M = 0.025, 0.12


class Spill:
    """The spill as flat tiles; a tile under the low towel is wiped (and disappears)."""

    def __init__(self, world: World, center: np.ndarray) -> None:
        self.world, self.center = world, np.asarray(center, float)
        rows, cols = SPILL_TILES
        xs = (np.arange(rows) - (rows - 1) / 2) * 2 * TILE_HALF_M + center[0]
        ys = (np.arange(cols) - (cols - 1) / 2) * 2 * TILE_HALF_M + center[1]
        self.tiles = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
        self.names = [f"spill_{k}" for k in range(len(self.tiles))]
        for name, (x, y) in zip(self.names, self.tiles, strict=True):
            world.add_visual(
                name, (TILE_HALF_M, TILE_HALF_M, 0.0006), colour("spill"), (x, y, 0.0006)
            )
        self.wiped = np.zeros(len(self.tiles), bool)

    def half_extent_m(self) -> np.ndarray:
        rows, cols = SPILL_TILES
        return np.array([rows, cols]) * TILE_HALF_M

    def update(self) -> None:
        pos, orn = self.world.client.getBasePositionAndOrientation(self.world.uid("towel"))
        if pos[2] > TOWEL_LOW_M:
            return
        yaw = 2 * np.arctan2(orn[2], orn[3])
        c, s = np.cos(yaw), np.sin(yaw)
        rel = self.tiles - np.asarray(pos[:2])
        local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)
        under = np.all(np.abs(local) <= np.asarray(TOWEL_HALF_M[:2]) + 0.004, axis=1)
        for k in np.nonzero(under & ~self.wiped)[0]:
            self.hide(int(k))

    def hide(self, k: int) -> None:
        self.wiped[k] = True
        x, y = self.tiles[k]
        self.world.set_pose(self.names[k], (x, y, HIDDEN_Z_M))

    def fraction(self) -> float:
        return float(self.wiped.mean())

    def sync(self) -> None:
        """After a restore the tiles' positions are the truth: re-derive the wiped flags."""
        self.wiped = np.array([self.world.position(n)[2] < 0 for n in self.names])


def clear_of_sweep(p: np.ndarray, spill: np.ndarray) -> bool:
    """Outside the corridor along y through the spill that the towel and the hand (±0.1 m) use."""
    return bool(abs(p[0] - spill[0]) > 0.15 or abs(p[1] - spill[1]) > 0.3)


def add_towel(world: World, xy: np.ndarray) -> None:
    world.create(
        "towel",
        [box(TOWEL_HALF_M)],
        colour("towel"),
        (*xy, TOWEL_HALF_M[2]),
        mass_kg=0.05,
        friction=0.4,
    )


def wipe_legs(task: Task, spill: Spill) -> list[Waypoint]:
    """Grasp the towel, carry it over, put it down before the spill and sweep across and back."""
    sx, sy = spill.center
    reach = spill.half_extent_m()[1] + TOWEL_HALF_M[1] + 0.02
    holding = task.world.position("towel")[2] > TOWEL_LOW_M + 0.01
    legs = [] if holding else task.pick_legs("towel", grasp_z=GRASP_Z_M, lift_z=CARRY_Z_M)
    return [
        *legs,
        Waypoint(const([sx, sy - reach, CARRY_Z_M]), 1.0, tol_m=0.01),
        Waypoint(const([sx, sy - reach, SWEEP_Z_M]), 1.0, tol_m=0.006, speed_m=0.03),
        Waypoint(const([sx, sy + reach, SWEEP_Z_M]), 1.0, tol_m=0.006, speed_m=0.02),
        Waypoint(const([sx, sy - reach, SWEEP_Z_M]), 1.0, tol_m=0.006, speed_m=0.02),
    ]


class SpillTask(Task):
    """A task with a spill: its tiles are one segmentation class and one position; restores
    re-read which tiles are wiped."""

    spill: Spill

    def segments(self) -> dict[str, list[tuple[int, int]]]:
        seg = super().segments()
        seg["spill"] = [(self.world.uid(n), -1) for n in self.spill.names]
        return seg

    def positions(self) -> dict[str, np.ndarray]:
        return {**super().positions(), "spill": np.array([*self.spill.center, 0.0])}

    def set_state(self, state: dict[str, Any]) -> None:
        super().set_state(state)
        self.spill.sync()


@register
class WipeSpill(SpillTask):
    name = "wipe_spill"
    interference = ("bottle",)
    n_subgoals = 2
    step_limit = 120
    templates = (
        "wipe the spill with the towel",
        "clean up the water with the cloth",
        "use the towel to wipe up the spill without knocking over the bottle",
        "wipe the puddle off the table with the rag",
    )

    def build(self) -> None:
        spill = sample_xy(self.rng, (0.45, 0.62), (-0.12, 0.12))
        towel = sample_xy(self.rng, (0.4, 0.68), (-0.28, 0.28), [(spill, 0.2)])
        bottle = self._place_bottle(spill, towel)
        self.spill = Spill(self.world, spill)
        add_towel(self.world, towel)
        self.world.create(
            "bottle",
            [cylinder(BOTTLE_RADIUS_M, BOTTLE_H_M)],
            colour("bottle"),
            (*bottle, BOTTLE_H_M / 2),
            mass_kg=0.3,
            friction=0.6,
        )
        self.instruction = self.pick_instruction()

    def _place_bottle(self, spill: np.ndarray, towel: np.ndarray) -> np.ndarray:
        for _ in range(1000):
            p = sample_xy(self.rng, (0.38, 0.7), (-0.28, 0.28), [(towel, 0.14), (spill, 0.14)])
            if clear_of_sweep(p, spill):
                return p
        raise RuntimeError("could not place the bottle")

    def update(self) -> None:
        self.spill.update()
        super().update()

    def towel_grasped(self) -> bool:
        return self.world.in_contact("towel", "panda")

    def subgoals(self) -> list[bool]:
        wiped = self.spill.fraction() >= WIPED_FRACTION
        return [self.towel_grasped() or wiped, wiped]

    def arrange_goal(self) -> None:
        arrange_wiped(self, self.spill)

    def expert_plan(self) -> list[Waypoint]:
        return wipe_legs(self, self.spill)


def arrange_wiped(task: Task, spill: Spill) -> None:
    for k in range(len(spill.tiles)):
        spill.hide(k)
    end = np.array([*spill.center, 0.0]) - [0, spill.half_extent_m()[1] + TOWEL_HALF_M[1] + 0.02, 0]
    task.world.set_pose("towel", (end[0], end[1], TOWEL_HALF_M[2]))
    task.robot.teleport(np.array([end[0], end[1], GRASP_Z_M]), DOWN_ROT, grip_closed=True)
