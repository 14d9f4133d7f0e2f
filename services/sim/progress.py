"""EVALUATION ONLY: ground-truth task progress, as metres of work left (``distance_to_go_m``).

Read from the sim's ground truth (body positions, contacts, wiped tiles), so it must never reach
a planner or the gateway: the decision benchmark (``bench/decision_bench.py``) uses it to score
what a candidate action sequence *really* achieved — ``distance_to_go_m`` before minus after.

Each task's measure is roughly the path the work still needs: the gripper's distance to what it
must grasp, press or push from, plus the object's distance to its destination, plus fixed
amounts for the discrete events on the way (a grasp, a release, each spill tile left). A solved
task is 0; a disturbed interference object (or a wrong button pressed) adds a penalty, as the
evaluation protocol counts such an episode as a failure. Measures are looked up by the task's
class along its MRO, so a task variant that subclasses a family inherits its measure.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np

from services.sim.env import SimEnv
from services.sim.tasks.base import TABLE_Y_M, Task
from services.sim.tasks.desk import DeskTask
from services.sim.tasks.long_horizon import ON_PLATE_RADIUS_M, PEACH_RADIUS_M, LongHorizon
from services.sim.tasks.move_blocks import MoveBlocksToAreas
from services.sim.tasks.move_to_area import AREA_RADIUS_M, MoveToArea
from services.sim.tasks.move_to_area import PUSH_Z_M as BLOCK_PUSH_Z_M
from services.sim.tasks.push_button import CAP_TOP_M, PRESSED_M, PushButton
from services.sim.tasks.push_off_table import FLAT_HALF_M, PushOffTable
from services.sim.tasks.push_off_table import PUSH_Z_M as FLAT_PUSH_Z_M
from services.sim.tasks.put_in_bowl import CUBE_HALF_M, GRASPED_LIFT_M, IN_BOWL_RADIUS_M, PutInBowl
from services.sim.tasks.wipe_spill import (
    SPILL_TILES,
    TILE_HALF_M,
    TOWEL_HALF_M,
    WIPED_FRACTION,
    Spill,
    SpillTask,
    WipeSpill,
)

GRASP_M = 0.05  # a grasp is worth 5 cm of travel: dropping an object costs the re-grasp
RELEASE_M = 0.05  # ... and letting go at the destination is worth as much
INTERFERENCE_PENALTY_M = 0.2  # an interference object moved / a wrong button: a failed episode
TILE_M = 2 * TILE_HALF_M / SPILL_TILES[0]  # a sweep across the rows wipes this many per metre
AIRBORNE_M = 0.01  # an object this far above where it rests, out of the fingers, is falling
BLOCK_CONTACT_M = 0.035  # where the gripper pushes from, behind the block (as the expert does)
FLAT_CONTACT_M = 0.06
HOVER_M = 0.09  # the experts' push legs travel this high between pushes

Measure = Callable[[Any, np.ndarray], float]
MEASURES: dict[type[Task], Measure] = {}
T = TypeVar("T", bound=Task)


def measure(cls: type[T]) -> Callable[[Callable[[T, np.ndarray], float]], Measure]:
    def deco(fn: Callable[[T, np.ndarray], float]) -> Measure:
        MEASURES[cls] = fn
        return fn

    return deco


def distance_to_go_m(env: SimEnv) -> float:
    """Metres of work left in ``env``'s task (0 = solved), plus the interference penalty."""
    task = env.task
    fn = next((MEASURES[c] for c in type(task).__mro__ if c in MEASURES), None)
    if fn is None:
        raise KeyError(f"no progress measure for task {env.task_name!r}")
    penalty = INTERFERENCE_PENALTY_M if task.interference_moved() else 0.0
    return float(fn(task, env.ee_position())) + penalty


def has_measure(task: type[Task]) -> bool:
    return any(c in MEASURES for c in task.__mro__)


def _d(a: np.ndarray | Sequence[float], b: np.ndarray | Sequence[float]) -> float:
    return float(np.linalg.norm(np.asarray(a, float) - np.asarray(b, float)))


def _held(task: Task, name: str, rest_z_m: float) -> bool:
    """In the fingers and lifted clear of where it rests (a push is not a grasp)."""
    lifted = task.world.position(name)[2] > rest_z_m + GRASPED_LIFT_M
    return bool(lifted and task.world.in_contact(name, "panda"))


def _pick_and_place(
    task: Task, ee: np.ndarray, obj: str, rest_z_m: float, dest: np.ndarray, inside_m: float
) -> float:
    """Grasp ``obj`` (gripper to it), carry it over ``dest`` (horizontal distance), let go."""
    p = task.world.position(obj)
    over = _d(p[:2], dest[:2])
    if _held(task, obj, rest_z_m):
        return over + RELEASE_M
    falling = p[2] > rest_z_m + AIRBORNE_M and not task.world.in_contact(obj, "panda")
    if falling and over < inside_m:  # let go above the destination: it lands there
        return over
    return _d(ee, p) + GRASP_M + over + RELEASE_M


@measure(PushButton)
def _push_button(task: PushButton, ee: np.ndarray) -> float:
    if task.pressed[task.target]:
        return 0.0
    cap = task.world.position(f"{task.target}_button")
    return _d(ee, [cap[0], cap[1], CAP_TOP_M - PRESSED_M])


@measure(PushOffTable)
def _push_off_table(task: PushOffTable, ee: np.ndarray) -> float:
    p = task.world.position("flat_block")
    if p[2] < 0.0:  # below the table top: falling, the push is done
        return 0.0
    # the block tips over the edge once its centre is half its width past it
    to_edge = max(0.0, TABLE_Y_M[1] + FLAT_HALF_M[1] - task.side * float(p[1]))
    contact = [p[0], p[1] - task.side * FLAT_CONTACT_M, FLAT_PUSH_Z_M]
    return to_edge + _d(ee, contact)


@measure(MoveToArea)
def _move_to_area(task: MoveToArea, ee: np.ndarray) -> float:
    p, g = task.world.position("block")[:2], task.goal_xy()
    dist = _d(p, g)
    if dist < AREA_RADIUS_M:
        return 0.0
    u = (g - p) / dist
    contact = [*(p - u * BLOCK_CONTACT_M), BLOCK_PUSH_Z_M]
    return (dist - AREA_RADIUS_M) + _d(ee, contact)


@measure(MoveBlocksToAreas)
def _move_blocks(task: MoveBlocksToAreas, ee: np.ndarray) -> float:
    """The blocks still out of their areas, pushed one after another in the expert's order:
    each its way to the area's rim, plus the gripper's way to the point behind it, from where
    the push before left it."""
    starts = {b: task.world.position(b)[:2] for b in task.blocks}
    order = task.order(starts) or task.blocks
    at, total = np.asarray(ee, float), 0.0
    for b in order:
        p, g = starts[b], task.area_xy(b)
        dist = _d(p, g)
        if dist < AREA_RADIUS_M:
            continue
        u = (g - p) / dist
        total += (dist - AREA_RADIUS_M) + _over(at, p - u * BLOCK_CONTACT_M, BLOCK_PUSH_Z_M)
        at = np.array([*(g - u * BLOCK_CONTACT_M), BLOCK_PUSH_Z_M])
    return total


def _over(at: np.ndarray, xy: np.ndarray, z: float) -> float:
    """From ``at`` to (``xy``, ``z``) the way the expert goes: up to its hover height, across
    (over the blocks), down — or straight, when already above the spot."""
    across = _d(at[:2], xy)
    if across < 0.03:
        return _d(at, [*xy, z])
    return abs(float(at[2]) - HOVER_M) + across + (HOVER_M - z)


@measure(DeskTask)
def _open(task: DeskTask, ee: np.ndarray) -> float:
    """The opening still to go, plus the fingertips' way to where they hook the handle."""
    left = task.open_m - task.opening_m(task.joint)
    return 0.0 if left <= 0.0 else left + _d(ee, task.grip_point())


@measure(PutInBowl)
def _put_in_bowl(task: PutInBowl, ee: np.ndarray) -> float:
    if task.in_bowl():
        return 0.0
    bowl = task.world.position("bowl")
    return _pick_and_place(task, ee, "cube", CUBE_HALF_M, bowl, IN_BOWL_RADIUS_M)


def _wipe(task: SpillTask, spill: Spill, ee: np.ndarray | None) -> float:
    """Towel in hand (gripper to the towel + a grasp; ``ee=None``: not counted), towel over the
    nearest tile still wet (horizontally: it is carried high), then the sweep the tiles left
    need."""
    needed = math.ceil(WIPED_FRACTION * len(spill.tiles) - 1e-9)
    left = max(0, needed - int(spill.wiped.sum()))
    if left == 0:
        return 0.0
    towel = task.world.position("towel")
    wet = spill.tiles[~spill.wiped]
    # the gap between the towel's footprint and a wet tile: a towel over any tile will wipe
    gap = np.maximum(0.0, np.abs(wet - towel[:2]) - (np.asarray(TOWEL_HALF_M[:2]) + TILE_HALF_M))
    to_spill = float(np.linalg.norm(gap, axis=1).min())
    out = to_spill + left * TILE_M
    if not task.world.in_contact("towel", "panda"):
        out += GRASP_M + (_d(ee, towel) if ee is not None else 0.0)
    return out


@measure(WipeSpill)
def _wipe_spill(task: WipeSpill, ee: np.ndarray) -> float:
    return _wipe(task, task.spill, ee)


@measure(LongHorizon)
def _long_horizon(task: LongHorizon, ee: np.ndarray) -> float:
    if task.on_plate():
        return _wipe(task, task.spill, ee)
    plate, towel = task.world.position("plate"), task.world.position("towel")
    peach = _pick_and_place(task, ee, "peach", PEACH_RADIUS_M, plate, ON_PLATE_RADIUS_M)
    # after the peach, the gripper goes from the plate to the towel
    return peach + _d(plate, towel) + _wipe(task, task.spill, None)
