"""Obstructed variants ``<task>+obstacles``: tall interference objects across the straight paths.

Each variant is its base task with one tall object (a vase, a milk carton) standing across each
straight path its plan takes: from the gripper's start to the first sub-goal, and from where the
held object is picked to where it is put. The objects are interference (moved > 2 cm or toppled:
the episode fails), the instruction names them ("… without touching the vase") and the goal image
shows them where they stand. Each one's height is drawn per seed above the straight path where it
crosses, so going straight hits it; it stands clear of every spot the hand comes down to (the hand
is about 21 cm wide along y, 7 cm along x) and of what else is on the table, and it may not hide
another object from the camera. A layout that leaves no such place is drawn again.

The scripted expert goes over: a leg whose straight line meets an obstacle first rises to a safe
height, crosses there and comes down over its target.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from services.sim.tasks.base import DOWN_ROT, TASKS, VOCABULARY, Task, Waypoint, colour
from services.sim.tasks.long_horizon import LongHorizon
from services.sim.tasks.obstacle_paths import HOME, PATHS, Path, xyz
from services.sim.tasks.push_button import PushButton
from services.sim.tasks.put_in_bowl import PutInBowl
from services.sim.tasks.wipe_spill import TOWEL_HALF_M, WipeSpill
from services.sim.world import box, cylinder

SUFFIX = "+obstacles"
OBSTACLES = ("vase", "carton")  # one per straight path, in the order of the paths
RADIUS_M = 0.03  # the vase's radius, the carton's half side
HAND_HALF_M = np.array([0.036, 0.106])  # the hand's footprint around the fingertips (x, y)
FINGERS_HALF_M = np.array([0.015, 0.07])  # the open fingers' (all that reaches down at the start)
CLEAR_M = 0.02  # beyond the hand's footprint wherever it comes down, and around other objects
ABOVE_PATH_M = (0.03, 0.05)  # an obstacle's top this far above the straight path where it crosses
HEIGHT_M = (0.15, 0.27)
SAFE_ABOVE_M = 0.09  # the expert crosses this high over the tallest obstacle (held objects hang)
TABLE_XY_M = ((0.3, 0.8), (-0.3, 0.3))  # where an obstacle may stand (in view, in reach)
MAX_LAYOUTS = 3000
FOREARM_M, FOREARM_HALF_M = 0.12, 0.05  # the forearm's shadow behind a lowered hand (length, half)
MIN_VISIBLE = 0.5  # an object keeps at least this fraction of its pixels after the obstacles


def under_forearm(xy: np.ndarray, hand: np.ndarray) -> bool:
    """Is ``xy`` near the forearm's shadow on the table when the hand is down at ``hand``? The
    forearm runs from the wrist back toward the base (at the origin); a quick test before the
    exact one (the arm posed there, closest points)."""
    u = -hand / max(float(np.linalg.norm(hand)), 1e-9)
    rel = xy - hand
    along = float(rel @ u)
    across = abs(float(rel[0] * u[1] - rel[1] * u[0]))
    return 0.0 < along < FOREARM_M and across < FOREARM_HALF_M + RADIUS_M


class Obstructed(Task):
    """Mixin over a task family: its scene plus the obstacles, its expert going over them."""

    base: ClassVar[str]
    obstacles: ClassVar[tuple[str, ...]] = OBSTACLES
    blocked: ClassVar[tuple[int, ...]] = (0, 1)  # which of the paths get an obstacle
    extra_steps: ClassVar[int] = 30  # the detours take longer
    obstacle_tops: list[float]

    def build(self) -> None:
        for _ in range(MAX_LAYOUTS):
            try:
                super().build()  # type: ignore[safe-super]  # the family's, after the mixin
            except RuntimeError:  # the base task's own sampling ran out: draw again
                built = False
            else:
                built = True
            if built and self._place_obstacles():
                names = " or the ".join(self.world_name(n) for n in self.obstacles)
                joint = (
                    " or touching the "
                    if "without" in self.instruction
                    else " without touching the "
                )
                self.instruction = f"{self.instruction}{joint}{names}"
                return
            for name in [n for n in self.world.bodies if n not in ("table", "floor", "panda")]:
                self.world.remove(name)
        raise RuntimeError(f"no layout of {self.name} leaves room for its obstacles")

    @staticmethod
    def world_name(cls: str) -> str:
        return str(VOCABULARY["classes"][cls]["synonyms"][0])

    # -- placement -----------------------------------------------------------------------------
    def _keep_out(self, legs: list[Path]) -> list[tuple[np.ndarray, np.ndarray]]:
        """xy rectangles (lo, hi) an obstacle's centre may not lie in."""
        rects = []
        for a, b in legs:
            for p in (a, b):
                # where the hand comes down (the start, high over the table: only the fingers)
                half = (FINGERS_HALF_M if p is HOME else HAND_HALF_M) + RADIUS_M + CLEAR_M
                rects.append((p[:2] - half, p[:2] + half))
        c = self.world.client
        for name, uid in self.world.bodies.items():
            if name in ("table", "floor", "panda") or name in OBSTACLES:
                continue
            lo, hi = c.getAABB(uid)
            pad = RADIUS_M + CLEAR_M
            rects.append((np.asarray(lo[:2]) - pad, np.asarray(hi[:2]) + pad))
        rects += self.extra_keep_out()
        return rects

    def extra_keep_out(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return []

    def down_points(self, legs: list[Path]) -> list[np.ndarray]:
        """xy of every place the hand comes down to the table (the arm reaches over them)."""
        return [p[:2] for leg in legs for p in leg if p is not HOME]

    def _place_obstacles(self) -> bool:
        legs = PATHS[self.base](self)
        rects = self._keep_out(legs)
        down = self.down_points(legs)
        tops: list[float] = []
        placed: list[np.ndarray] = []
        before = self._pixels()
        for name, k in zip(self.obstacles, self.blocked, strict=True):
            if not self._spot(name, legs[k], rects, placed, down):
                return False
            placed.append(self.world.position(name)[:2])
            tops.append(2 * float(self.world.position(name)[2]))
        self.obstacle_tops = tops
        after = self._pixels()
        return all(after.get(k, 0) >= MIN_VISIBLE * n for k, n in before.items())

    def _spot(
        self,
        name: str,
        leg: Path,
        rects: list[tuple[np.ndarray, np.ndarray]],
        placed: list[np.ndarray],
        down: list[np.ndarray],
    ) -> bool:
        """Stand obstacle ``name`` across ``leg``: True when a place was found (it is built)."""
        a, b = leg
        d = b[:2] - a[:2]
        length = float(np.linalg.norm(d))
        if length < 1e-6:
            return False
        normal = np.array([-d[1], d[0]]) / length
        (x0, x1), (y0, y1) = TABLE_XY_M
        for _ in range(40):
            f = self.rng.uniform(0.2, 0.8)
            xy = a[:2] + f * d + normal * self.rng.uniform(-0.01, 0.01)
            if not (x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1):
                continue
            if any(np.all((xy >= lo) & (xy <= hi)) for lo, hi in rects):
                continue
            if any(np.linalg.norm(xy - q) < 4 * RADIUS_M + CLEAR_M for q in placed):
                continue
            if any(under_forearm(xy, p) for p in down):
                continue
            z = float(a[2] + f * (b[2] - a[2]))
            top = float(np.clip(z + self.rng.uniform(*ABOVE_PATH_M), *HEIGHT_M))
            if top < z + ABOVE_PATH_M[0]:
                continue  # too high a path to stand in the way of
            self._create(name, xy, top)
            if self._arm_clear(name, down):
                return True
            self.world.remove(name)
        return False

    def _arm_clear(self, name: str, down: list[np.ndarray]) -> bool:
        """Does the arm, with the hand down at each of ``down`` (and hovering there), keep clear
        of body ``name``? The arm is put back exactly as it was."""
        c, uid = self.world.client, self.robot.uid
        joints = [c.getJointState(uid, j)[0] for j in range(c.getNumJoints(uid))]
        state = self.robot.state
        try:
            for xy in down:  # the hand at its lowest: the arm is at its lowest too
                for _ in range(2):
                    for j, q in enumerate(self.robot.ik(xyz(xy, 0.02), DOWN_ROT)):
                        c.resetJointState(uid, j, q)
                if c.getClosestPoints(uid, self.world.uid(name), CLEAR_M):
                    return False
            return True
        finally:
            for j, q in enumerate(joints):
                c.resetJointState(uid, j, q)
            self.robot.state = state

    def _create(self, name: str, xy: np.ndarray, top: float) -> None:
        shape = cylinder(RADIUS_M, top) if name == "vase" else box((RADIUS_M, RADIUS_M, top / 2))
        yaw = self.rng.uniform(-0.4, 0.4)
        self.world.create(
            name,
            [shape],
            colour(name),
            (float(xy[0]), float(xy[1]), top / 2),
            mass_kg=0.3,
            friction=0.6,
            orientation=(0, 0, np.sin(yaw / 2), np.cos(yaw / 2)),
        )

    def _pixels(self) -> dict[str, int]:
        """Visible pixels of each scene object (64×64 segmentation; obstacles excluded)."""
        seg = self.world.render(64, 64, segmentation=True).seg
        assert seg is not None
        out = {}
        for cls, pairs in self.segments().items():
            if cls in OBSTACLES:
                continue
            codes = [uid + ((link + 1) << 24) for uid, link in pairs]
            out[cls] = int(np.isin(seg, codes).sum())
        return out

    # -- the episode ---------------------------------------------------------------------------
    def segments(self) -> dict[str, list[tuple[int, int]]]:
        seg = super().segments()
        for n in self.obstacles:
            if n in self.world.bodies:
                seg.setdefault(n, [(self.world.uid(n), -1)])
        return seg

    def interference_moved(self) -> bool:
        return bool(self.disturbed) or super().interference_moved()

    def safe_z(self) -> float:
        return min(max(self.obstacle_tops, default=0.0) + SAFE_ABOVE_M, 0.38)

    def crosses(self, p: np.ndarray, q: np.ndarray) -> bool:
        """Does the hand, moved straight from ``p`` to ``q`` (xy), pass over an obstacle?"""
        reach = HAND_HALF_M + RADIUS_M + 0.01
        s = np.linspace(0.0, 1.0, 41)[:, None]
        line = p[None, :2] + s * (q[:2] - p[:2])[None, :]
        for name in self.obstacles:
            o = self.world.position(name)[:2]
            if np.any(np.all(np.abs(line - o) < reach, axis=1)):
                return True
        return False

    def over(self, target: Callable[[], np.ndarray]) -> Callable[[], np.ndarray]:
        """``target``, reached by rising, crossing high and coming down when the way is blocked
        (decided when the leg starts, from where the hand is then)."""
        stage: list[int] = []
        start: list[np.ndarray] = []

        def t() -> np.ndarray:
            goal = target()
            ee = self.robot.ee_position()
            if not stage:
                stage.append(0 if self.crosses(ee, goal) else 2)
                start.append(ee.copy())
            safe = self.safe_z()
            points = [xyz(start[0], safe), xyz(goal, safe)]
            while stage[0] < 2:
                p = points[stage[0]]
                if float(np.linalg.norm(p - ee)) > 0.02:
                    return p
                stage[0] += 1
            return goal

        return t

    def expert_plan(self) -> list[Waypoint]:
        legs = super().expert_plan()  # type: ignore[safe-super]  # the family's expert
        return [
            Waypoint(self.over(w.target), w.grip, w.tol_m, w.hold_steps, w.speed_m, w.until)
            for w in legs
        ]


class _WipeKeepOut(Obstructed):
    def extra_keep_out(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The sweep: the towel (with the hand) goes across the spill along y and back."""
        spill: Any = self.spill  # type: ignore[attr-defined]
        reach = spill.half_extent_m()[1] + TOWEL_HALF_M[1] + 0.02
        pad = np.maximum(HAND_HALF_M, TOWEL_HALF_M[:2]) + RADIUS_M + CLEAR_M
        c = np.asarray(spill.center)
        span = np.array([0.0, reach])
        towel = self.world.position("towel")[:2]  # the hand comes down to it
        hand = HAND_HALF_M + RADIUS_M + CLEAR_M
        return [(c - span - pad, c + span + pad), (towel - hand, towel + hand)]

    def down_points(self, legs: list[Path]) -> list[np.ndarray]:
        spill: Any = self.spill  # type: ignore[attr-defined]
        reach = spill.half_extent_m()[1] + TOWEL_HALF_M[1] + 0.02
        cx, cy = spill.center
        sweep = [np.array([cx, cy + s * reach]) for s in (-1.0, 0.0, 1.0)]
        return [*super().down_points(legs), self.world.position("towel")[:2], *sweep]


def _variant(base: type[Task], mixin: type, blocked: tuple[int, ...] = (0, 1)) -> type[Task]:
    name = base.name + SUFFIX
    obstacles = OBSTACLES[: len(blocked)]
    attrs = {
        "name": name,
        "base": base.name,
        "blocked": blocked,
        "obstacles": obstacles,
        "interference": (*base.interference, *obstacles),
        "step_limit": base.step_limit + Obstructed.extra_steps,
        "__doc__": f"{base.name} with tall obstacles across its straight paths.",
    }
    cls = type(name.replace("+", "_"), (mixin, base), attrs)
    TASKS[name] = cls
    return cls


class _FarApart(Obstructed):
    # the cube further out, the bowl further from it: room for an obstacle on each path
    CUBE_XY_M = ((0.6, 0.72), (-0.25, 0.25))
    APART_M = 0.25


class _FarButtons(Obstructed):
    ROW_X_M = (0.64, 0.72)  # the buttons' row further out: room for an obstacle before it


PutInBowlObstructed = _variant(PutInBowl, _FarApart)
PushButtonObstructed = _variant(PushButton, _FarButtons, blocked=(0,))
# the sweep corridor and the wide hand leave too little room for two: the carry only
WipeSpillObstructed = _variant(WipeSpill, _WipeKeepOut, blocked=(1,))
LongHorizonObstructed = _variant(LongHorizon, _WipeKeepOut, blocked=(1,))
VARIANTS = (PushButtonObstructed, PutInBowlObstructed, WipeSpillObstructed, LongHorizonObstructed)
