"""Task interface, the task registry and helpers shared by the task families."""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from services.sim.robot import DOWN_XYZW, Panda
from services.sim.world import World

VOCABULARY_PATH = Path(__file__).resolve().parents[2] / "common" / "vocabulary.json"
VOCABULARY: dict[str, Any] = json.loads(VOCABULARY_PATH.read_text())
TABLE_X_M = (0.15, 0.85)
TABLE_Y_M = (-0.35, 0.35)
INTERFERENCE_TOL_M = 0.02  # the evaluation protocol: an interference object moved > 2 cm
TOPPLE_RAD = np.deg2rad(45.0)  # ... or tipped over (its up axis turned by more than this)
DOWN_ROT = np.diag([1.0, -1.0, -1.0])
assert np.allclose(DOWN_XYZW, (1.0, 0.0, 0.0, 0.0))


def colour(cls: str) -> tuple[int, int, int]:
    r, g, b = VOCABULARY["classes"][cls]["rgb"]
    return (int(r), int(g), int(b))


@dataclass
class Waypoint:
    """One leg of a scripted expert: servo the end effector to ``target()`` with gripper ``grip``.

    The leg ends when the target is reached within ``tol_m`` (or ``until()`` holds), after
    ``hold_steps`` more steps (time for the fingers to close or open).
    """

    target: Callable[[], np.ndarray]
    grip: float
    tol_m: float = 0.01
    hold_steps: int = 0
    speed_m: float = 0.05
    until: Callable[[], bool] | None = None


class Task(ABC):
    """A task family: scene, instruction, success checks, goal configuration and expert plan."""

    name: ClassVar[str]
    step_limit: ClassVar[int]
    templates: ClassVar[tuple[str, ...]]
    interference: ClassVar[tuple[str, ...]] = ()
    """Bodies the task must leave where they are (displaced or toppled: the episode fails)."""

    def __init__(self, world: World, robot: Panda, rng: np.random.Generator) -> None:
        self.world, self.robot, self.rng = world, robot, rng
        self.instruction = ""
        self.achieved = 0  # sub-goals achieved so far (latched)
        self.start: dict[str, np.ndarray] = {}
        self.start_up: dict[str, np.ndarray] = {}
        self.disturbed: set[str] = set()  # interference objects moved or toppled (latched)

    n_subgoals: ClassVar[int] = 1

    @classmethod
    def vocabulary_classes(cls) -> list[str]:
        """The vocabulary classes that appear in this task's scene."""
        return list(VOCABULARY["tasks"][cls.name])

    @property
    def classes(self) -> list[str]:
        return self.vocabulary_classes()

    # -- to implement --------------------------------------------------------------------------
    @abstractmethod
    def build(self) -> None:
        """Create the bodies (named after vocabulary classes) and pick the instruction."""

    @abstractmethod
    def subgoals(self) -> list[bool]:
        """Which of the ordered sub-goals hold in the current state."""

    @abstractmethod
    def arrange_goal(self) -> None:
        """Teleport the scene into a goal configuration (for the goal image; restored after)."""

    @abstractmethod
    def expert_plan(self) -> list[Waypoint]:
        """The expert's next legs, planned from the current ground truth."""

    # -- defaults ------------------------------------------------------------------------------
    def success(self) -> bool:
        return all(self.subgoals())

    def interference_moved(self) -> bool:
        return bool(self.disturbed)

    def metrics(self) -> dict[str, Any]:
        """Task-specific figures the episode info carries besides success (a benchmark's reward)."""
        return {}

    def update(self) -> None:
        """Called between physics substeps (tasks with contact effects track them here)."""
        if self.interference and not self.start_up:
            self.remember_start(*self.interference)
            self.start_up = {n: self.up_axis(n) for n in self.interference}
        for n in self.interference:
            if n not in self.disturbed and (
                self.moved_m(n) > INTERFERENCE_TOL_M or self.tilt_rad(n) > TOPPLE_RAD
            ):
                self.disturbed.add(n)
        done = self.subgoals()
        k = 0
        while k < len(done) and (done[k] or k < self.achieved):
            k += 1
        self.achieved = max(self.achieved, k)

    def segments(self) -> dict[str, list[tuple[int, int]]]:
        """Class name → (body uid, link index) pairs whose pixels make its ground-truth box."""
        return {c: [(self.world.uid(c), -1)] for c in self.classes if c in self.world.bodies}

    def positions(self) -> dict[str, np.ndarray]:
        """Ground-truth world position of each object class (evaluation only)."""
        return {c: self.world.position(c) for c in self.classes if c in self.world.bodies}

    def state(self) -> dict[str, Any]:
        return {"achieved": self.achieved, "disturbed": sorted(self.disturbed)}

    def set_state(self, state: dict[str, Any]) -> None:
        self.achieved = int(state["achieved"])
        self.disturbed = set(state.get("disturbed", ()))

    def remember_start(self, *names: str) -> None:
        for n in names:
            self.start[n] = self.world.position(n)

    def moved_m(self, name: str) -> float:
        return float(np.linalg.norm(self.world.position(name)[:2] - self.start[name][:2]))

    def up_axis(self, name: str) -> np.ndarray:
        x, y, z, w = self.world.orientation(name)
        # third column of the rotation matrix of quaternion (x, y, z, w)
        return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])

    def tilt_rad(self, name: str) -> float:
        c = float(np.dot(self.up_axis(name), self.start_up[name]))
        return float(np.arccos(np.clip(c, -1.0, 1.0)))

    def pick_instruction(self, **fields: str) -> str:
        template = self.templates[int(self.rng.integers(len(self.templates)))]
        return template.format(**fields)

    # -- expert building blocks ----------------------------------------------------------------
    def at(self, name: str, offset: Sequence[float] = (0, 0, 0), z: float | None = None) -> Any:
        """A target that follows body ``name`` (re-read each step), optionally at a fixed z."""

        def target() -> np.ndarray:
            p: np.ndarray = self.world.position(name) + np.asarray(offset, float)
            if z is not None:
                p[2] = z
            return p

        return target

    def pick_legs(self, name: str, grasp_z: float, lift_z: float = 0.16) -> list[Waypoint]:
        return [
            Waypoint(self.at(name, z=lift_z - 0.04), 0.0, tol_m=0.01),
            Waypoint(self.at(name, z=grasp_z), 0.0, tol_m=0.006, speed_m=0.03),
            Waypoint(fixed(self.robot.ee_position), 1.0, tol_m=1.0, hold_steps=4),
            Waypoint(lambda: self.lifted(lift_z), 1.0, tol_m=0.02),
        ]

    def lifted(self, z: float) -> np.ndarray:
        p = self.robot.ee_position()
        p[2] = z
        return p

    def push_legs(
        self, name: str, goal_xy: np.ndarray, contact_m: float, z: float
    ) -> list[Waypoint]:
        """Push body ``name`` toward ``goal_xy``: come down behind it, push along the line, lift."""
        p = self.world.position(name)[:2]
        d = np.asarray(goal_xy, float) - p
        dist = float(np.linalg.norm(d))
        u = d / max(dist, 1e-9)
        pre = p - u * (contact_m + 0.03)
        end = np.asarray(goal_xy, float) - u * contact_m
        return [
            Waypoint(const([*pre, 0.09]), 1.0, tol_m=0.01),
            Waypoint(const([*pre, z]), 1.0, tol_m=0.006, speed_m=0.03),
            Waypoint(const([*end, z]), 1.0, tol_m=0.006, speed_m=0.02),
            Waypoint(const([*end, 0.09]), 1.0, tol_m=0.01),
        ]


def const(p: Sequence[float] | np.ndarray) -> Callable[[], np.ndarray]:
    arr = np.asarray(p, float)
    return lambda: arr.copy()


def fixed(read: Callable[[], np.ndarray]) -> Callable[[], np.ndarray]:
    """A target frozen at the value ``read()`` gives the first time it is asked."""
    cache: list[np.ndarray] = []

    def target() -> np.ndarray:
        if not cache:
            cache.append(read())
        return cache[0].copy()

    return target


def sample_xy(
    rng: np.random.Generator,
    x_range: tuple[float, float],
    y_range: tuple[float, float],
    avoid: Sequence[tuple[np.ndarray, float]] = (),
) -> np.ndarray:
    """A uniform point in the box at least the given distance from each ``(point, distance)``."""
    for _ in range(1000):
        p = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
        if all(np.linalg.norm(p - q[:2]) >= r for q, r in avoid):
            return p
    raise RuntimeError("could not place an object: constraints too tight")


TASKS: dict[str, type[Task]] = {}


def register(cls: type[Task]) -> type[Task]:
    TASKS[cls.name] = cls
    return cls
