"""The straight paths of each task family's plan, from ground truth: where the obstructed
variants (``obstructed.py``) stand their obstacles. A registry by base task name."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from services.sim.robot import HOME_M
from services.sim.tasks.long_horizon import PEACH_RADIUS_M
from services.sim.tasks.push_button import CAP_TOP_M
from services.sim.tasks.put_in_bowl import BOWL_WALL_H_M, CUBE_HALF_M
from services.sim.tasks.wipe_spill import CARRY_Z_M, TOWEL_HALF_M

HOVER_M = 0.10  # the planner's hover height above a target (its approach_height_m)


def xyz(p: np.ndarray, z: float) -> np.ndarray:
    return np.array([float(p[0]), float(p[1]), float(z)])


Path = tuple[np.ndarray, np.ndarray]
PATHS: dict[str, Callable[[Any], list[Path]]] = {}
"""Base task → the straight paths of its plan (start, end) in the world, from ground truth."""


def paths(base: str) -> Callable[[Callable[[Any], list[Path]]], Callable[[Any], list[Path]]]:
    def register(fn: Callable[[Any], list[Path]]) -> Callable[[Any], list[Path]]:
        PATHS[base] = fn
        return fn

    return register


HOME = np.asarray(HOME_M, float)


@paths("put_in_bowl")
def _put_in_bowl(t: Any) -> list[Path]:
    cube, bowl = t.world.position("cube"), t.world.position("bowl")
    above = 2 * CUBE_HALF_M + HOVER_M
    place = BOWL_WALL_H_M + 2 * CUBE_HALF_M + HOVER_M
    return [(HOME, xyz(cube, above)), (xyz(cube, above), xyz(bowl, place))]


@paths("push_button")
def _push_button(t: Any) -> list[Path]:
    cap = t.world.position(f"{t.target}_button")
    return [(HOME, xyz(cap, CAP_TOP_M + 0.6 * HOVER_M))]


@paths("wipe_spill")
def _wipe_spill(t: Any) -> list[Path]:
    towel, (sx, sy) = t.world.position("towel"), t.spill.center
    start = np.array([sx, sy - t.spill.half_extent_m()[1] - TOWEL_HALF_M[1] - 0.02, CARRY_Z_M])
    return [(HOME, xyz(towel, 2 * TOWEL_HALF_M[2] + HOVER_M)), (xyz(towel, CARRY_Z_M), start)]


@paths("long_horizon")
def _long_horizon(t: Any) -> list[Path]:
    peach, plate = t.world.position("peach"), t.world.position("plate")
    above = 2 * PEACH_RADIUS_M + HOVER_M
    return [(HOME, xyz(peach, above)), (xyz(peach, above), xyz(plate, above))]
