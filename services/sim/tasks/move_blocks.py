"""move_blocks_to_areas (Language-Table *move all blocks to different areas of the board*):
three or four blocks, each pushed to its own named area of move_to_area's board.

Success: every block within ``AREA_RADIUS_M`` of its area point (as move_to_area). The episode
info also carries Language-Table's block-to-location reward (``area_reward``): the share of blocks
that its ``block2absolutelocation`` reward would count as in their area, in percent — the
per-block test is Language-Table's (distance to the location's point under a threshold, a smaller
one for the centre), its thresholds scaled from its board to ours (docs/sim.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.sim.tasks.base import DOWN_ROT, VOCABULARY, Task, Waypoint, colour, register
from services.sim.tasks.move_to_area import (
    AREA_RADIUS_M,
    AREAS,
    BLOCK_HALF_M,
    BOARD_CENTER_M,
    BOARD_HALF_M,
    PUSH_Z_M,
)
from services.sim.world import box

BLOCKS = ("pink_block", "sky_block", "mint_block", "violet_block")
START_CLEAR_M = 0.09  # a block starts this far from every area in use (outside its reward radius)
APART_M = 0.075  # ... and from the other blocks
BEHIND_M = 0.065  # the fingers come down this far behind a block to push it
FRICTION = 0.8  # grippier than move_to_area's block: a push does not send it sliding past its area
CORRIDOR_M = 0.055  # a push's path keeps this far from the other blocks' starts
# Language-Table (google-research/language-table, environments/rewards/block2absolutelocation.py):
# a block is at a location when within 0.115 m of its point (0.10 m for the centre), on a board
# whose short side is 0.45 m; scaled to this board's side
LT_SCALE = 2 * BOARD_HALF_M[0] / 0.45
LT_TARGET_M = 0.115 * LT_SCALE
LT_CENTER_TARGET_M = 0.10 * LT_SCALE
CLAUSE = {"push": "push the {b} to the {a}", "move": "move the {b} to the {a}",
          "slide": "slide the {b} into the {a}", "put": "put the {b} in the {a}"}  # fmt: skip
JOIN = {"push": ", then ", "move": " and then ", "slide": "; ", "put": ", then "}


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance of ``p`` from the push ``a`` → ``b``, from where the fingers come down behind."""
    a = a - (b - a) / max(float(np.linalg.norm(b - a)), 1e-9) * BEHIND_M
    d = b - a
    t = float(np.clip((p - a) @ d / max(float(d @ d), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * d)))


@register
class MoveBlocksToAreas(Task):
    name = "move_blocks_to_areas"
    step_limit = 200  # the planner caps episodes at 200 steps anyway (PLANNER_MAX_STEPS)
    templates = tuple(  # one clause per block (three or four), the area named last
        JOIN[v].join([CLAUSE[v]] * 3) + " of the board" for v in CLAUSE
    )

    @classmethod
    def vocabulary_classes(cls) -> list[str]:
        return ["board", *BLOCKS]

    def build(self) -> None:
        n = int(self.rng.integers(3, 5))
        self.blocks = list(BLOCKS[:n])
        names = list(AREAS)
        while True:  # a layout every push can be done in, some order (deterministic per seed)
            picked = self.rng.permutation(len(names))[:n]
            self.areas = {b: names[int(i)] for b, i in zip(self.blocks, picked, strict=False)}
            starts = self._starts()
            order = None if starts is None else self.order(starts)
            if starts is not None and order is not None:
                self.blocks = order  # the instruction names them in an order that works
                break
        cx, cy = BOARD_CENTER_M
        self.world.add_visual("board", BOARD_HALF_M, colour("board"), (cx, cy, BOARD_HALF_M[2]))
        for b, p in starts.items():
            self.world.create(
                b, [box((BLOCK_HALF_M,) * 3)], colour(b), (*p, BLOCK_HALF_M), 0.1, friction=FRICTION
            )
        self.instruction = self._instruction()

    def _instruction(self) -> str:
        verb = tuple(CLAUSE)[int(self.rng.integers(len(CLAUSE)))]
        clauses = [CLAUSE[verb].format(b=self.phrase(b), a=self.areas[b]) for b in self.blocks]
        return JOIN[verb].join(clauses) + " of the board"

    @staticmethod
    def phrase(block: str) -> str:
        """The block as the instruction names it: its vocabulary class's first synonym."""
        return str(VOCABULARY["classes"][block]["synonyms"][0])

    def _starts(self) -> dict[str, np.ndarray] | None:
        cx, cy = BOARD_CENTER_M
        lim = BOARD_HALF_M[0] - 0.035
        used = [self.area_xy(b) for b in self.blocks]
        out: dict[str, np.ndarray] = {}
        for b in self.blocks:
            for _ in range(200):
                p = self.rng.uniform([cx - lim, cy - lim], [cx + lim, cy + lim])
                if all(np.linalg.norm(p - g) >= START_CLEAR_M for g in used) and all(
                    np.linalg.norm(p - q) >= APART_M for q in out.values()
                ):
                    out[b] = p
                    break
            else:
                return None
        for b, p in out.items():  # no push runs through another block where it starts
            if any(_seg_dist(q, p, self.area_xy(b)) < CORRIDOR_M for o, q in out.items() if o != b):
                return None
        return out

    def order(self, starts: dict[str, np.ndarray]) -> list[str] | None:
        """An order of the pushes in which no push runs through an area already filled."""
        left, order = list(self.blocks), list[str]()
        while left:
            free = [
                b
                for b in left
                if not any(
                    _seg_dist(self.area_xy(o), starts[b], self.area_xy(b)) < CORRIDOR_M
                    for o in order
                )
            ]
            if not free:
                return None
            order.append(free[0])
            left.remove(free[0])
        return order

    def area_xy(self, block: str) -> np.ndarray:
        xy: np.ndarray = np.asarray(BOARD_CENTER_M) + np.asarray(AREAS[self.areas[block]])
        return xy

    def distance_m(self, block: str) -> float:
        return float(np.linalg.norm(self.world.position(block)[:2] - self.area_xy(block)))

    def in_area(self, block: str) -> bool:
        return self.distance_m(block) < AREA_RADIUS_M

    def subgoals(self) -> list[bool]:
        return [self.in_area(b) for b in self.blocks]

    def area_reward(self) -> float:
        """Language-Table's block-to-location test per block: the percentage of blocks passing."""
        hits = [
            self.distance_m(b) < (LT_CENTER_TARGET_M if self.areas[b] == "center" else LT_TARGET_M)
            for b in self.blocks
        ]
        return 100.0 * float(np.mean(hits))

    def metrics(self) -> dict[str, Any]:
        return {"area_reward": round(self.area_reward(), 2)}

    def state(self) -> dict[str, Any]:
        return {**super().state(), "areas": dict(self.areas)}

    def arrange_goal(self) -> None:
        for b in self.blocks:
            self.world.set_pose(b, (*self.area_xy(b), BLOCK_HALF_M))
        # beside the board, toward the robot, high: the blocks stay in view
        self.robot.teleport(np.array([0.3, 0.0, 0.2]), DOWN_ROT, grip_closed=True)

    def expert_plan(self) -> list[Waypoint]:
        """Push the first block, in an order no push disturbs a placed one, not yet in its area."""
        starts = {b: self.world.position(b)[:2] for b in self.blocks}
        order = self.order(starts) or self.blocks
        todo = [b for b in order if self.distance_m(b) > AREA_RADIUS_M - 0.02]
        if not todo:
            return []
        return self.push_legs(todo[0], self.area_xy(todo[0]), contact_m=0.035, z=PUSH_Z_M)
