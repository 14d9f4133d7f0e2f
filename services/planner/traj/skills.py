"""Sub-task skills: the sub-goals of each decomposed sub-task, recomputed from fresh localisation.

A sub-task (``{verb, target, destination, avoid}`` from the gateway's ``decompose``) becomes an
ordered list of :class:`Phase` s — 3-D sub-goals ``P_end`` for the trajectory planner plus gripper
events: approach from above, descend, close, lift (pick); carry, lower, open, lift (place); come
down behind, push along the line, lift (push); hover, press, lift (press); lower the held tool,
sweep over the surface, lift (wipe). Skills are looked up by verb in :data:`SKILLS`; they see only
grounded objects (positions and extents from depth), never simulator state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from services.planner.traj.clearance import box_distance
from services.planner.traj.grounding import GRIPPER, GroundedObject
from services.planner.traj.places import OFF_TABLE, off_table_goal, region_point, sweep_points
from services.planner.traj.push_route import push_route

PUSH_Z_M = 0.02  # fingertips at most this high above the table when pushing
CLOSED_FINGERS_HALF_M = np.array([0.011, 0.023])
"""The closed fingers' half footprint (x, y) around the fingertip point: a pushed 4 cm block comes
to rest 3.1 cm ahead of the point along x, 4.3 cm along y (fingers side by side along y)."""
PRESS_DEPTH_M = 0.014  # below the top face of a button
PUSH_OFF_LINE_M = 0.025  # this far off the push line: re-approach
PUSHED_NEAR_M = 0.04  # a pushed object this close to its goal counts as there
VERTICAL_PHASES = frozenset({"raise", "descend", "lower", "press", "lift"})
"""Straight up or down from a hover point: nothing can stand between it and the target below,
and a wide bend there only drags the fingers over the object (sampled with a narrow σ_r)."""
CONTACT_PHASES = frozenset({"push", "back"})
"""The fingers against the object they move, or drawing back from it: a bend away from the line
loses the object (or turns it), a bend into it flicks it away. They take the skill's straight
line (``TrajConfig.contact_search`` off), or, searched, the narrow σ_r."""
LOCK_AWAY_M = 0.15  # a static object's sighting improves only while the hand is this far away
PUSH_ADVANCE_M = 0.05  # a steered push aims this far past the point behind the object
PUSH_PHASE = 3  # raise, hover, descend, push, back, lift: the object is still until this one
PUSH_LEG_PHASES = 6  # ... the phases of one leg of a push route
PUSH_APPROACH_M = 0.03  # the fingers come down this far behind the contact point ...
PUSH_APPROACH_NEAR_M = (0.02, 0.01)  # ... or this close, where a neighbour stands there
FINGERS_CLEAR_M = 0.005  # the closed fingers come down at least this far from a neighbour
STANDS_M = 0.01  # taller than this above the table: pushed around, not over
PUSH_SPEED_M = 0.02  # fingertip travel per action while pushing ...
PUSH_SLOW_M = 0.01  # ... and within PUSH_SLOW_NEAR_M of the goal, where a struck block slides
PUSH_BACK_OFF_M = 0.015  # after a push the fingers draw back this far from the object, then rise
PUSH_SLOW_NEAR_M = 0.06  # on up to 4 cm at 2 cm per action, under 1 cm at 1 cm per action


@dataclass(frozen=True)
class Phase:
    """One sub-goal: move the end effector to ``target`` with gripper ``grip``, or hold."""

    name: str
    target: np.ndarray | None  # None: stay where the end effector is
    grip: float
    tol_m: float = 0.012
    hold_steps: int = 0  # gripper events: steps to hold still while the fingers move
    avoid_also: tuple[str, ...] = ()  # treat these as interference in this phase
    ignore: tuple[str, ...] = ()  # never interference in this phase (target, held object)
    done_when: Callable[[dict[str, GroundedObject]], bool] | None = None
    abort_when: Callable[[dict[str, GroundedObject]], bool] | None = None  # retry the sub-task
    speed_m: float | None = None  # translation per action, when slower than the default


@dataclass(frozen=True)
class SkillContext:
    """What a skill may look at: grounded objects, the end effector, the table, remembered facts."""

    objects: dict[str, GroundedObject]
    ee: np.ndarray
    table_z: float
    table_lo: np.ndarray  # (2,) table top x, y extent
    table_hi: np.ndarray
    hover_m: float
    phase_index: int = 0
    memory: dict[str, Any] = field(default_factory=dict)
    fresh: frozenset[str] = frozenset()  # seen in this image (the rest is remembered)
    best: dict[str, GroundedObject] = field(default_factory=dict)  # fullest earlier sightings

    def obj(self, name: str) -> GroundedObject:
        if name not in self.objects:
            raise KeyError(name)
        return self.objects[name]

    def locked(self, name: str) -> GroundedObject:
        """``name`` for objects that do not move by themselves: the best sighting of this attempt
        (the most pixels) while the hand is away from it, then frozen — once the hand, or what it
        holds, comes over it the camera sees less of it and more of the hand."""
        key = f"locked:{name}"
        o = self.objects.get(name)
        kept = self.memory.get(key)
        full = self.best.get(name)
        if kept is None and o is not None and full is not None and part_of(o, full):
            o = full  # a part of an earlier, fuller sighting: take the fuller one
        if o is not None and (kept is None or (self._away(o) and o.n_points > kept[3])):
            kept = [o.center.tolist(), o.lo.tolist(), o.hi.tolist(), o.n_points]
            self.memory[key] = kept
        if kept is None:
            raise KeyError(name)
        center, lo, hi = (np.asarray(v) for v in kept[:3])
        return GroundedObject(name, center, lo, hi, int(kept[3]))

    def _away(self, o: GroundedObject) -> bool:
        return float(np.linalg.norm(self.ee[:2] - o.center[:2])) > LOCK_AWAY_M


def part_of(o: GroundedObject, full: GroundedObject, tol_m: float = 0.01) -> bool:
    """Is ``o`` (in x, y) inside ``full``'s extent: a partial view of the same, unmoved object?"""
    return bool(np.all(o.lo[:2] >= full.lo[:2] - tol_m) and np.all(o.hi[:2] <= full.hi[:2] + tol_m))


def update_best(best: dict[str, Any], o: GroundedObject, ee: np.ndarray) -> None:
    """Keep per object its fullest sighting with the hand away; a sighting outside it means the
    object has moved, and replaces it."""
    if float(np.linalg.norm(ee[:2] - o.center[:2])) <= LOCK_AWAY_M:
        return
    b = best.get(o.label)
    if b is not None:
        center, lo, hi = (np.asarray(v) for v in b[:3])
        full = GroundedObject(o.label, center, lo, hi, int(b[3]))
        if part_of(o, full) and o.n_points <= full.n_points:
            return
    best[o.label] = [o.center.tolist(), o.lo.tolist(), o.hi.tolist(), o.n_points]


Skill = Callable[[Any, SkillContext], list[Phase]]
SKILLS: dict[str, Skill] = {}


def skill(*verbs: str) -> Callable[[Skill], Skill]:
    def register(fn: Skill) -> Skill:
        for v in verbs:
            SKILLS[v] = fn
        return fn

    return register


def _at(xy: np.ndarray, z: float) -> np.ndarray:
    return np.array([float(xy[0]), float(xy[1]), float(z)])


def grasp_z(o: GroundedObject, table_z: float) -> float:
    """Where the fingertips close: the middle of the object, never into the table."""
    return max(float(o.center[2]), table_z + 0.012)


@skill("pick", "grasp")
def pick(sub: Any, c: SkillContext) -> list[Phase]:
    o = c.locked(sub.target)
    z = grasp_z(o, c.table_z)
    c.memory["hang_m"] = z - float(o.lo[2])  # how far the held object reaches below the grasp
    c.memory["tool_half_m"] = o.half_extent.tolist()
    xy = o.center[:2]
    above = max(z, float(o.hi[2])) + c.hover_m
    ig = (sub.target,)
    return [
        Phase("hover", _at(xy, above), 0.0, 0.015, ignore=ig),
        Phase("descend", _at(xy, z), 0.0, 0.006, ignore=ig, speed_m=0.03),
        Phase("close", None, 1.0, hold_steps=4, ignore=ig),
        Phase("lift", _at(c.ee[:2], above), 1.0, 0.02, ignore=ig),
    ]


@skill("place", "put")
def place(sub: Any, c: SkillContext) -> list[Phase]:
    d = c.locked(sub.destination)
    hang = float(c.memory.get("hang_m", 0.02))  # held object's bottom below the fingertips
    release = float(d.hi[2]) + hang + 0.02
    ig = (sub.target, sub.destination)
    return [
        Phase("carry", _at(d.center[:2], release + c.hover_m), 1.0, 0.02, ignore=ig),
        Phase("lower", _at(d.center[:2], release), 1.0, 0.012, ignore=ig, speed_m=0.03),
        Phase("open", None, 0.0, hold_steps=4, ignore=ig),
        Phase("lift", _at(c.ee[:2], release + c.hover_m), 0.0, 0.02, ignore=ig),
    ]


@skill("reach")
def reach(sub: Any, c: SkillContext) -> list[Phase]:
    o = c.obj(sub.target)
    return [Phase("hover", _at(o.center[:2], float(o.hi[2]) + c.hover_m), 1.0, 0.02)]


@skill("press")
def press(sub: Any, c: SkillContext) -> list[Phase]:
    o = c.locked(sub.target)
    top = float(o.hi[2])
    ig = (sub.target,)
    return [
        Phase("hover", _at(o.center[:2], top + c.hover_m * 0.6), 1.0, 0.01, ignore=ig),
        Phase("press", _at(o.center[:2], top - PRESS_DEPTH_M), 1.0, 0.004, ignore=ig, speed_m=0.02),
        Phase("lift", _at(o.center[:2], top + c.hover_m * 0.6), 1.0, 0.015, ignore=ig),
    ]


def push_goal(sub: Any, c: SkillContext) -> np.ndarray:
    dest = str(sub.destination)
    if dest == OFF_TABLE:
        avoid = [c.objects[a] for a in sub.avoid if a in c.objects]
        return off_table_goal(c.obj(sub.target), c.table_lo, c.table_hi, avoid)
    name, _, region = dest.partition(":")
    d = c.obj(name)
    return region_point(d, region) if region else np.asarray(d.center[:2])


def _others(sub: Any, c: SkillContext, dest: str) -> tuple[np.ndarray, np.ndarray]:
    """Extents (M, 2) of what stands on the table besides the pushed object and its destination
    (flat things — areas, spills — are pushed over, not around)."""
    skip = {sub.target, dest, GRIPPER}
    obs = [o for n, o in c.objects.items() if n not in skip and o.hi[2] - c.table_z > STANDS_M]
    lo = np.array([o.lo[:2] for o in obs]).reshape(-1, 2)
    hi = np.array([o.hi[:2] for o in obs]).reshape(-1, 2)
    return lo, hi


def _contact(o: GroundedObject, u: np.ndarray) -> float:
    """Centre to fingertip point in contact: the supports of the box and the fingers along u."""
    return float((np.abs(o.half_extent[:2]) + CLOSED_FINGERS_HALF_M) @ np.abs(u))


def _approach(o: GroundedObject, u: np.ndarray, contact: float, lo: np.ndarray,
              hi: np.ndarray) -> float:  # fmt: skip
    """How far behind the contact point the fingers come down: the usual distance, or nearer
    where the closed fingers would land on a neighbour there (a retried short push, a block
    that came to rest beside another), else where they land farthest from one."""
    options = (PUSH_APPROACH_M, *PUSH_APPROACH_NEAR_M)
    if lo.shape[0] == 0:
        return PUSH_APPROACH_M
    pre = o.center[:2] - u * (contact + np.asarray(options))[:, None]
    gap = box_distance(pre, lo - CLOSED_FINGERS_HALF_M, hi + CLOSED_FINGERS_HALF_M).min(axis=1)
    clear = np.flatnonzero(gap >= FINGERS_CLEAR_M)
    return options[int(clear[0]) if clear.size else int(np.argmax(gap))]


def _unit(d: np.ndarray) -> np.ndarray:
    return d / max(float(np.linalg.norm(d)), 1e-9)


def _push_leg(sub: Any, c: SkillContext, leg: int, route: list[np.ndarray], dest: str) -> None:
    """Start leg ``leg`` of the route: its line from where the object is now; after the first
    leg with a fresh look at the object (it has moved since the last leg's lock)."""
    if leg > 0:
        c.memory.pop(f"locked:{sub.target}", None)
    o = c.locked(sub.target)
    goal = np.asarray(route[leg])
    u = _unit(goal - o.center[:2])
    contact = _contact(o, u)
    approach = _approach(o, u, contact, *_others(sub, c, dest))
    c.memory["push_line"] = [goal.tolist(), u.tolist(), contact, approach]
    c.memory["push_leg"] = leg
    c.memory.pop("push_back", None)
    c.memory["push_leg_unseen"] = leg > 0 and sub.target not in c.fresh


@skill("push", "slide", "move")
def push(sub: Any, c: SkillContext) -> list[Phase]:
    """Rise clear of the table, come down behind the object on the line to its goal, push, draw
    back, lift; around what stands in the way, in two such legs through a via point
    (``push_route``).

    The rise is reached at once from above; a retry starts beside the object at push height,
    and a hover planned from there sweeps the hand through it. To a place on the table the push
    is steered: each re-plan aims at the point just behind the object as it is now, on its line
    to the leg's goal, a little ahead, until the object is there (or past it); if the fingers
    fall off that line, or get ahead of the object, the attempt is re-planned from the approach.
    Off the table the line is fixed (the object is to leave it, not to stop anywhere)."""
    if not sub.destination:
        return press(sub, c)
    on_table = str(sub.destination) != OFF_TABLE
    dest = str(sub.destination).partition(":")[0]
    leg, local = divmod(c.phase_index, PUSH_LEG_PHASES)
    if "push_route" not in c.memory:
        o = c.locked(sub.target)
        goal = push_goal(sub, c)
        route = [goal]
        if on_table:
            u = _unit(goal - o.center[:2])
            lo, hi = _others(sub, c, dest)
            behind = _contact(o, u) + PUSH_APPROACH_M
            route = push_route(o.center[:2], goal, o.half_extent[:2], behind, lo, hi,
                               c.table_lo, c.table_hi)  # fmt: skip
        c.memory["push_route"] = [np.asarray(p).tolist() for p in route]
    route = [np.asarray(p) for p in c.memory["push_route"]]
    leg = min(leg, len(route) - 1)
    # a leg after the first waits for a sighting of the object: pushed from the camera's side,
    # it was hidden all the way, and its last sighting is where the previous leg began
    unseen = c.memory.get("push_leg_unseen") and sub.target in c.fresh and local <= 1
    if c.memory.get("push_leg") != leg or unseen:
        _push_leg(sub, c, leg, route, dest)
    phases = _push_phases(sub, c, local, on_table, dest)
    # the other legs hold their places in the list: the ones done, and the ones to come (their
    # sub-goals are made when each starts, from where the object is then)
    done = [replace(ph, name=f"{ph.name}{k}") for k in range(leg) for ph in phases]
    later = [replace(ph, name=f"{ph.name}{k}") for k in range(leg + 1, len(route)) for ph in phases]
    return done + phases + later


def _push_phases(sub: Any, c: SkillContext, local: int, on_table: bool, dest: str) -> list[Phase]:
    """One leg: raise, hover behind the object, descend, push along the leg's line, lift."""
    # still until the fingers touch it, and half hidden by the hand coming down behind it
    o = c.locked(sub.target) if local < PUSH_PHASE else c.obj(sub.target)
    # the tallest sighting: a half-hidden object looks lower, never higher
    height = max(float(o.hi[2] - c.table_z), float(c.memory.get("push_height_m", 0.0)))
    c.memory["push_height_m"] = height
    goal, u, contact, approach = c.memory["push_line"]
    goal, u = np.asarray(goal), np.asarray(u)
    z = c.table_z + float(np.clip(0.6 * height, 0.008, PUSH_Z_M))
    hover = z + c.hover_m * 0.7
    ig = (sub.target, dest)
    pre = o.center[:2] - u * (contact + approach)
    hidden = local == PUSH_PHASE and sub.target not in c.fresh
    # where the fingers draw back to: fixed when the push ends (a point taken from the hand at
    # each re-plan would run ahead of it)
    back = c.ee[:2] - u * PUSH_BACK_OFF_M
    if local == PUSH_PHASE + 1:
        back = np.asarray(c.memory.setdefault("push_back", back.tolist()))
    # hidden behind the hand pushing it, it is where the fingers push it, on the line
    reckoned: np.ndarray = c.ee[:2] + u * contact
    kept = c.memory.get(f"locked:{sub.target}")
    full = np.subtract(kept[2], kept[1]) if kept else None

    def where(q: GroundedObject | None) -> np.ndarray:
        """The object's centre as this image shows it; where the fingers push it when it is
        hidden, or seen only as a sliver (under half its size along an axis: the part beside
        the hand grounds centimetres off, and a push was called lost on it)."""
        if hidden or q is None or (full is not None and bool(np.any(q.hi - q.lo < 0.5 * full))):
            return reckoned
        return np.asarray(q.center[:2])

    if on_table:
        q = where(o)
        dist = float(np.linalg.norm(goal - q))
        v = (goal - q) / max(dist, 1e-9)
        end = q - v * contact + v * min(PUSH_ADVANCE_M, dist)
        speed = PUSH_SLOW_M if dist < PUSH_SLOW_NEAR_M else PUSH_SPEED_M
    else:
        end, speed = goal - u * contact, PUSH_SPEED_M

    def lost(at: np.ndarray) -> bool:
        """The fingers beside, or ahead of, not behind the object on its way to the goal."""
        w = _unit(goal - at)
        rel = c.ee[:2] - at
        beside = abs(float(rel[0] * w[1] - rel[1] * w[0])) > PUSH_OFF_LINE_M + 0.01
        return beside or float(rel @ w) > 0

    def arrived(objs: dict[str, GroundedObject]) -> bool:
        """At the goal, or past it along the line: pushing on from behind only drives it away
        (the verifier then asks for a new attempt from its other side). Near enough for the
        verifier but lost: as close as this attempt gets it (a retry from there only turns it;
        so near the goal, the direction to it swings with every centimetre of drift)."""
        at = where(objs.get(sub.target))
        dist = float(np.linalg.norm(at - goal))
        past = float((goal - at) @ u) < 0
        return on_table and (dist < 0.02 or past or (dist < PUSHED_NEAR_M and lost(at)))

    def off_line(objs: dict[str, GroundedObject]) -> bool:
        q = objs.get(sub.target)
        if q is None or arrived(objs):
            return False
        if on_table:
            return lost(where(q))
        rel = q.center[:2] - goal
        return abs(float(rel[0] * u[1] - rel[1] * u[0])) > PUSH_OFF_LINE_M

    # off the object, it is interference: a bend of the vertical moves goes away from it, not
    # into it (a 5 mm sideways lift from beside a block flicks it 5 cm away); and the lift starts
    # only once the fingers are off its face (a 3 mm bend of a lift still touching it did that)
    away = (dest,)
    return [
        Phase("raise", _at(c.ee[:2], max(float(c.ee[2]), hover)), 1.0, 0.02, ignore=away),
        Phase("hover", _at(pre, hover), 1.0, 0.02, avoid_also=(sub.target,), ignore=away),
        Phase("descend", _at(pre, z), 1.0, 0.008, ignore=away, speed_m=0.03),  # straight down
        Phase(
            "push",
            _at(end, z),
            1.0,
            0.0 if on_table else 0.01,  # steered: over when the object is there, not the hand
            ignore=ig,
            done_when=arrived,
            abort_when=off_line,
            speed_m=speed,
        ),
        Phase("back", _at(back, z), 1.0, 0.005, ignore=ig, speed_m=PUSH_SLOW_M),
        Phase("lift", _at(c.ee[:2], hover), 1.0, 0.02, ignore=away),
    ]


@skill("wipe", "clean")
def wipe(sub: Any, c: SkillContext) -> list[Phase]:
    """Lower the held tool beside the surface and sweep it across; the plan is fixed when the
    sweep starts, because the surface shrinks out of sight as it is wiped."""
    if "wipe_area" not in c.memory:
        s = c.obj(sub.destination or sub.target)
        c.memory["wipe_area"] = [s.lo.tolist(), s.hi.tolist()]
    lo, hi = (np.asarray(v) for v in c.memory["wipe_area"])
    area = GroundedObject("area", (lo + hi) / 2, lo, hi, 0)
    tool_half = np.asarray(c.memory.get("tool_half_m", [0.04, 0.02, 0.01]))
    z = c.table_z + float(c.memory.get("hang_m", 0.012))  # the held tool touching the table
    pts = sweep_points(area, tool_half)
    ig = (sub.target, sub.destination or "")
    phases = [Phase("hover", _at(pts[0], z + c.hover_m), 1.0, 0.02, ignore=ig)]
    phases.append(Phase("lower", _at(pts[0], z), 1.0, 0.008, ignore=ig, speed_m=0.03))
    phases += [
        Phase(f"sweep{i}", _at(q, z), 1.0, 0.01, ignore=ig, speed_m=0.02)
        for i, q in enumerate(pts[1:])
    ]
    phases.append(Phase("back", _at(pts[0], z), 1.0, 0.01, ignore=ig, speed_m=0.02))
    phases.append(Phase("lift", _at(c.ee[:2], z + c.hover_m), 1.0, 0.02, ignore=ig))
    return phases
