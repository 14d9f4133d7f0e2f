"""The local backend's reasoning: next sub-goal (φC), direction (φs) and switcher (φD) rules.

Inputs are boxes found in the image (by any locator) and, when depth and camera are sent, their
3-D centres; never simulator state.

* Next sub-goal: start after the sub-tasks the caller reports as achieved and after the last one
  the image shows done: ``pick X`` is done when X is held (caller hint ``grasped``, or X's
  centre within ``near_m`` of the fingertips unless the hint ``gripper_closed`` is false),
  ``reach X`` when the gripper is at X (before a push: low, and on X's near side from where X
  goes), ``place X → Y`` /
  ``push X → region`` when X's centre lies inside Y. The sub-goal is X for pick/reach/push
  and Y for place/wipe/push-to-region.
* Switcher (w_D of Eq. 14): 0.5 with a goal image on the last (or only) sub-goal: the goal image
  and the sub-goal agree, and the pixel distance over a 64×64 prediction cannot see the last
  centimetres of a press or a grasp on its own (pixel cost alone pressed 1 of 2 buttons that the
  mix pressed); 0 without a goal image or while intermediate sub-goals remain (the pixel cost
  would pull the end effector straight to the final state); 0 in a wipe, even the last: the goal
  image shows the spill gone and the towel where the wipe ended, and the predicted spill fades
  under candidates that do not wipe it, so the pixel distance ranks wipes below chance
  (docs/planner.md); 1 for a goal image alone.
* Direction (Eq. 1): sign of the offset from the end effector to where it should go next, per
  world axis (3-D when depth and camera are given, else through the camera's projected axes),
  with a dead band. Picks and presses travel at hover height until within ``grasp_m`` of the
  target, then descend; a press aims ``press_depth_m`` below the part it presses; presses and
  pushes close the fingers (open fingers straddle a button cap or a block); a pick closes when
  the fingertips reach the target (a sphere: its equator), and a place opens over the
  destination. A pick target
  hidden behind the gripper is under it: descend with open fingers to grasp height above the
  table, then close. A wipe goes to the nearest part of the surface still seen.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.common.gateway_api import DirectionResult, SubTask
from services.common.geometry import Camera
from services.common.schemas import Box
from services.vlm_gateway.scene import GRIPPER, OFF_TABLE

RULES_ID = "local-rules"
RULES_VERSION = 20
"""Bumped when a rule changes (the prompt id/version of answers the rules give). v9: goal
plans where O_t looks like G (v8 refused them); every answer v8 gave is the same. v10: the
desk tasks' pull / slide (new classes and verbs); a request with no task infers, on a tie,
the task whose names cover more of the instruction (2 of 166 paraphrases change, to their
expected plan); the six tasks' templates and every planner episode are answered as in v9.
v11: φC's answer also gives the ``aim`` point (:func:`aim`); all else as in v10.
v12, pushes to a named area (move_to_area; dev seeds): closed fingers for the push and the reach
before it (open ones straddle a block pushed along the gap between them); the reach is
done only on the object's near side from its destination; a push whose object is not before
the fingers (slid aside, or gone past) comes behind it again; the object is there with its
centre in the inner half of the area's box; a pushed object hidden behind the gripper lies on
down the camera's line of sight, not under the fingers; an area's 3-D point is on its
surface's plane, not at the depth of an arm above it. The other five tasks: as in v11. v13: a
place is done with its object in the destination and the fingers open, also while they are
still beside it (dev seeds: long_horizon's peach was released on the plate, picked up again,
released, … until the step limit). v14: φC's answer also gives ``moved`` (X of a place or a
push to an area, as seen); all else as in v13. v15: the gripper's proprioceptive position
(all three axes) replaces the one seen, not its height alone (:func:`apply_proprioception`).
v16: φC's answer also gives ``aim_m``, the aim in the world (:func:`aim_m`); all else as in v15.
v17: φC's answer also gives ``destination_m`` (:func:`destination_m`) and, for a push off the
table, ``moved``; the aim is computed once for both its forms; all else as in v16. v18: φD
answers w_D = 0 in a wipe sub-task with a goal image (was 0.5 when it is the last); a pick of
a flat object (the towel) aims at half its top's height, not its top surface
(:func:`grasp_z`); all else as in v17. v19: φC's 3-D aim in a wipe holds the fingertips at the
height the towel is held at, not on the spill's surface (:func:`aim_m`); φs's direction and
everything else as in v18. v20: an object to pick that O_t does not show, which the caller
``recalled`` more than ``recall_far_m`` from the fingertips, is there, not under the gripper
(:func:`fill_occluded`); a request without ``recalled`` is answered as in v19."""


@dataclass(frozen=True)
class RuleParams:
    near_m: float = 0.06
    """Object centre this close to the gripper's → held / reached."""
    deadband_m: float = 0.015
    """Per-axis offsets smaller than this are 0 in the direction answer."""
    grasp_m: float = 0.03
    hover_m: float = 0.08
    """Height above a pick/place target the end effector travels at."""
    approach_m: float = 0.05
    """How far behind an object (from its destination) a push starts."""
    push_step_m: float = 0.05
    """Nominal push length: axes carrying under dead band / push_step_m of it are 0."""
    push_height_m: float = 0.015
    """Fingertips within this height of a pushed object's centre are low enough to push it
    (with the caller's ``ee_z_m``; the fingertips seen from the front read 2-3 cm high)."""
    deadband_px: float = 2.0
    press_depth_m: float = 0.02
    """A press aims this far below the pressed part's centre, so it keeps pushing until it gives."""
    table_z_m: float = 0.0
    """Height of the table top in the world frame the camera pose is given in."""
    grasp_height_m: float = 0.03
    table_y_m: tuple[float, float] = (-0.35, 0.35)
    """The table's side edges (world y): a push off the table goes over the nearer one."""
    corridor_m: float = 0.08
    """An object to avoid this close (world x) to a push off the table's path blocks that side."""
    push_off_approach_m: float = 0.08
    """A push off the table starts this far behind the object's centre (clear of a wide one)."""
    off_table_m: float = 0.05
    """Where a push off the table takes its object: this far past the edge (it tips over once
    its centre is half its width past the edge; a margin beyond any block's half width)."""
    hidden_surface_m: float = 0.05
    """A hidden surface being wiped is taken to lie this far past the gripper (line of sight)."""
    recall_far_m: float = 0.06
    """An object to pick that O_t does not show is looked for where the caller recalls it
    (``recalled``) when that is this far from the fingertips (horizontally); nearer, the
    gripper hides it and may have nudged it, so it is under the gripper."""
    area_inner: float = 0.5
    """An object pushed to a named area is there with its centre in this central fraction of
    the area's box (the box's edge is further from the area's centre than the area holds)."""
    hidden_pushed_z_m: float = 0.02
    """An object pushed to an area, hidden behind the gripper: its centre's height on the
    camera's line of sight through the fingertips (a block on the table)."""
    flat_m: float = 0.01
    """A target whose centre is this close to the table top is flat (a towel)."""
    flat_grasp_m: float = 0.04
    """A flat target is grasped with the fingertips seen this far above its centre."""
    round_grasp_below_m: float = 0.01
    """A round target is aimed this far below its equator: the descent stops (and the fingers
    close) within 5 mm above it, where a sphere cannot slip out upwards."""
    patch_m: float = 0.04
    """A wipe goes to the visible part of the surface within this of its nearest visible point
    (the middle of what is left can lie under the towel already)."""
    wipe_z_m: float = 0.012
    """φC's 3-D aim in a wipe holds the fingertips this high over the table: the fingers' ends
    (on the table once the fingertip point is below 8.6 mm) clear it, and the towel held between
    them slides on it. Lower, the fingers press into the table and the hand stalls (dev seed 45,
    docs/planner.md)."""
    pull_hook_m: float = 0.005
    """A drawer handle's seen centre lies between its bar and the face: the fingers come down
    this far short of it (along the pull), inside the bar."""
    slide_hook_m: float = 0.033
    """A sliding panel's knob: the fingers come down this far behind its centre (its half
    width, the fingers' and a gap)."""


@dataclass
class SceneState:
    boxes: dict[str, Box]
    centres: dict[str, np.ndarray] = field(default_factory=dict)
    """World-frame centres (metres), only when depth and camera were sent."""
    hints: dict[str, bool | int | float | str] = field(default_factory=dict)
    hidden: set[str] = field(default_factory=set)
    """Objects not seen and assumed behind the gripper (:func:`fill_occluded`)."""
    points: dict[str, np.ndarray] = field(default_factory=dict)
    """World points (K×3) of the visible part of surfaces being wiped."""
    tops: dict[str, float] = field(default_factory=dict)
    """Height of the highest visible points of round objects (a sphere's top)."""
    flat_tops: dict[str, float] = field(default_factory=dict)
    """The same for flat objects (a towel's top surface)."""


REGION_FRACTIONS: dict[str, tuple[float, float, float, float]] = {
    "top_left": (0.0, 0.0, 1 / 3, 1 / 3),
    "top_right": (2 / 3, 0.0, 1.0, 1 / 3),
    "bottom_left": (0.0, 2 / 3, 1 / 3, 1.0),
    "bottom_right": (2 / 3, 2 / 3, 1.0, 1.0),
    "center": (1 / 3, 1 / 3, 2 / 3, 2 / 3),
    "top": (1 / 3, 0.0, 2 / 3, 1 / 3),
    "bottom": (1 / 3, 2 / 3, 2 / 3, 1.0),
    "left": (0.0, 1 / 3, 1 / 3, 2 / 3),
    "right": (2 / 3, 1 / 3, 1.0, 2 / 3),
}
"""Named board areas as fractions of the board's box as the camera sees it."""


def region_box(place: str, boxes: dict[str, Box]) -> Box | None:
    """A destination's box: a class ("bowl") or a named area of one ("board:top_left")."""
    name, _, region = place.partition(":")
    base = boxes.get(name)
    if base is None or not region:
        return base
    fx1, fy1, fx2, fy2 = REGION_FRACTIONS[region]
    w, h = base.x2 - base.x1, base.y2 - base.y1
    return Box(
        x1=base.x1 + fx1 * w,
        y1=base.y1 + fy1 * h,
        x2=base.x1 + fx2 * w,
        y2=base.y1 + fy2 * h,
        label=place,
        score=base.score,
    )


def sub_goal_of(task: SubTask) -> str:
    if task.verb in ("place", "wipe") and task.destination:
        return task.destination
    if task.verb == "push" and task.destination and task.destination != OFF_TABLE:
        return task.destination
    return task.target


def _near(a: str, b: str, s: SceneState, p: RuleParams, radius_m: float | None = None) -> bool:
    if a in s.centres and b in s.centres:
        return float(np.linalg.norm(s.centres[a] - s.centres[b])) < (radius_m or p.near_m)
    ba, bb = s.boxes.get(a), s.boxes.get(b)
    if ba is None or bb is None:
        return False
    (ua, va), (ub, vb) = ba.center, bb.center
    reach = 0.5 * max(bb.x2 - bb.x1, bb.y2 - bb.y1, ba.x2 - ba.x1, ba.y2 - ba.y1)
    return float(np.hypot(ua - ub, va - vb)) < reach


def _inside(obj: str, place: str, s: SceneState, inner: float = 1.0) -> bool:
    """``obj``'s box centre inside ``place``'s box, shrunk about its centre to ``inner``."""
    box, dest = s.boxes.get(obj), region_box(place, s.boxes)
    if box is None or dest is None:
        return False
    (u, v), (cu, cv) = box.center, dest.center
    hw, hh = inner * (dest.x2 - dest.x1) / 2, inner * (dest.y2 - dest.y1) / 2
    return abs(u - cu) <= hw and abs(v - cv) <= hh


def _hint(s: SceneState, name: str) -> bool | None:
    v = s.hints.get(name)
    return None if v is None else bool(v)


def subtask_done(task: SubTask, s: SceneState, p: RuleParams, nxt: SubTask | None = None) -> bool:
    if task.verb == "pick":
        held = _hint(s, "grasped")
        if held is not None:
            return held
        # near the fingertips and (when the caller says) the fingers closed
        return _near(task.target, GRIPPER, s, p) and _hint(s, "gripper_closed") is not False
    if task.verb == "reach":  # a push starts from behind the object, at its height
        obj, ee = s.centres.get(task.target), s.centres.get(GRIPPER)
        if obj is not None and ee is not None:
            low = abs(float(ee[2] - obj[2])) < p.push_height_m
            line = _push_line(task, nxt, s, p)
            # past the object's centre (it slid out from before the fingers): not behind it
            behind = line is None or float((ee - obj)[:2] @ line[:2]) < 0.0
            return low and behind and float(np.hypot(*(ee - obj)[:2])) < p.near_m + p.approach_m
        return _near(task.target, GRIPPER, s, p)
    if moves_to_destination(task) and task.destination:  # (the second for the type checker)
        # while the gripper holds something, an object it carries over Y is not yet placed:
        # the carried object's centre can sit further from the fingertips than near_m
        radius = 2 * p.near_m if _hint(s, "grasped") else p.near_m
        # an area of a surface (a third of the board) is reached well inside it, not at its edge
        inner = p.area_inner if task.verb == "push" and ":" in task.destination else 1.0
        if not _inside(task.target, task.destination, s, inner):
            return False
        if task.verb == "place" and _hint(s, "gripper_closed") is False:
            # in Y with the fingers opened: let go there, even while they are still beside it
            # (else the next step picks it up again, and the two alternate)
            return True
        return not _near(task.target, GRIPPER, s, p, radius)
    return False  # press / push off / wipe: the last word belongs to the task's success check


def _number(s: SceneState, name: str) -> float | None:
    v = s.hints.get(name)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def apply_proprioception(s: SceneState) -> None:
    """The caller's fingertip position (hints ``ee_x_m``, ``ee_y_m``, ``ee_z_m``, world frame)
    replaces the one seen, and stands in for a gripper out of view; a height alone replaces
    only the seen height.

    Seen from the front, the lowest visible gripper points are not the fingertips once the
    fingers reach into or behind an object: the seen height was measured up to 7 cm too high
    with the fingertips on the table, and a pick then keeps descending into it. Toward the
    table's sides the seen centre drifts sideways with the part of the hand in view (3-10 cm at
    |y| > 0.25 m on long_horizon's dev seeds), and a pick comes down with a finger on the
    object. A gripper that has left the camera's view would otherwise get no direction at all.
    """
    xyz = [_number(s, f"ee_{a}_m") for a in "xyz"]
    if all(v is not None for v in xyz):
        s.centres[GRIPPER] = np.array(xyz, dtype=np.float64)
    elif GRIPPER in s.centres and xyz[2] is not None:
        s.centres[GRIPPER][2] = xyz[2]


def fill_occluded(
    subtasks: list[SubTask],
    s: SceneState,
    camera_at: np.ndarray | None = None,
    p: RuleParams | None = None,
    recalled: dict[str, list[float]] | None = None,
) -> list[str]:
    """Plan objects the camera cannot see while the gripper is visible are behind it (the
    camera faces the robot): for the rules they sit at the gripper. A surface being wiped
    (the spill under the towel) lies on, past the gripper along the camera's line of sight, so
    the wipe carries on into it; so does an object pushed to an area (the gripper comes down
    behind it on the camera's side), down that line to a block's height. ``camera_at``: the
    camera's world position (x, y, and z for the pushed objects). An object to pick that the
    caller ``recalled`` from an earlier frame, far from the fingertips, is there instead (the
    arm hides it, not the hand: it is neither behind the gripper nor reported hidden).
    Returns the names put behind the gripper."""
    p = p or RuleParams()
    hidden = []
    wiped = [t.destination for t in subtasks if t.verb == "wipe" and t.destination]
    pushed = {t.target for t in subtasks if t.verb == "push" and moves_to_destination(t)}
    picked, far = {t.target for t in subtasks if t.verb == "pick"}, p.recall_far_m
    for name in dict.fromkeys([*(t.target for t in subtasks), *wiped]):
        if name in s.boxes or GRIPPER not in s.boxes:
            continue
        s.boxes[name] = s.boxes[GRIPPER].model_copy(update={"label": name, "score": 0.3})
        ee = s.centres.get(GRIPPER)
        at = (recalled or {}).get(name) if name in picked else None
        if ee is not None and at is not None and np.hypot(at[0] - ee[0], at[1] - ee[1]) > far:
            s.centres[name] = np.asarray(at, dtype=np.float64)  # the arm hides it, not the hand
            continue
        if ee is not None:
            s.centres[name] = ee.copy()
            if name in pushed and camera_at is not None and len(camera_at) == 3:
                ray = ee - camera_at
                if ray[2] < 0 and ee[2] > p.hidden_pushed_z_m:
                    s.centres[name] = ee + ray * (p.hidden_pushed_z_m - ee[2]) / ray[2]
            elif name in wiped and camera_at is not None:
                view = ee[:2] - camera_at[:2]
                norm = float(np.linalg.norm(view))
                if norm > 1e-6:
                    s.centres[name][:2] += view / norm * p.hidden_surface_m
        hidden.append(name)
    s.hidden.update(hidden)
    return hidden


def current_subtask(subtasks: list[SubTask], start: int, s: SceneState, p: RuleParams) -> int:
    """Index of the sub-task to work on: after ``start`` and after the last one the image shows
    done (a cube in the bowl means it was picked, whatever the gripper does now)."""
    last = len(subtasks) - 1
    done = [
        subtask_done(t, s, p, subtasks[j + 1] if j < last else None) for j, t in enumerate(subtasks)
    ]
    # only an object seen at its destination settles the past; a held object (or the caller's
    # "grasped") says nothing about *which* pick is done, so picks advance one by one
    settled = [j + 1 for j, t in enumerate(subtasks) if done[j] and t.verb in ("place", "push")]
    i = min(max(start, *settled, 0), last)
    while i < last and done[i]:
        i += 1
    return i


def switch_weight(subtasks: list[SubTask], index: int, has_goal: bool) -> tuple[float, str]:
    """w_D ∈ {0, 0.5, 1} (Eq. 14), the rule in this module's docstring."""
    if not has_goal:
        return 0.0, "no goal image: the pixel cost is undefined"
    goals = {sub_goal_of(t) for t in subtasks}
    avoid = {a for t in subtasks for a in t.avoid}
    if not subtasks:
        return 1.0, "a goal image and no instruction: the goal image says it all"
    if subtasks[index].verb == "wipe":
        return 0.0, "a wipe: the goal image shows where it ends, not how the sweep gets there"
    if len(goals) == 1 or index == len(subtasks) - 1:
        why = " and interference to avoid" if avoid else ""
        return 0.5, f"last sub-goal{why}: goal image and sub-goal agree, both costs"
    return 0.0, "intermediate sub-goal: the goal image would skip it"


def is_press(task: SubTask) -> bool:
    """A push with nowhere to go ("press the red button"): push down on it."""
    return task.verb == "push" and not task.destination


def is_push_off(task: SubTask) -> bool:
    """A push over the table's edge ("push the flat block off the table")."""
    return task.verb == "push" and task.destination == OFF_TABLE


def moves_to_destination(task: SubTask) -> bool:
    """A place, or a push with somewhere to go on the table: X ends at Y (``place X → Y``,
    ``push X → board:<area>``)."""
    return (
        task.verb in ("place", "push") and bool(task.destination) and task.destination != OFF_TABLE
    )


def is_opening(task: SubTask) -> bool:
    """Open a drawer (pull) or a sliding panel (slide, with nowhere else to go)."""
    return task.verb == "pull" or (task.verb == "slide" and not task.destination)


def _joint_axis(task: SubTask, s: SceneState) -> np.ndarray | None:
    """The ground-plane axis the part opens along, from its handle and the body it is on (the
    largest object seen besides): a drawer's handle stands out of the body, so it pulls out
    away from the body's centre; a slide's knob sits on one half, so it slides to the other."""
    handle = s.centres.get(task.target)
    others = [n for n in s.boxes if n not in (GRIPPER, task.target) and n in s.centres]
    if handle is None or not others:
        return None
    body = max(others, key=lambda n: s.boxes[n].area)
    d = (handle - s.centres[body])[:2]
    k = int(np.argmax(np.abs(d)))
    axis = np.zeros(3)
    axis[k] = np.sign(d[k]) if task.verb == "pull" else -np.sign(d[k])
    return axis if axis.any() else None


def _opening_offset(task: SubTask, s: SceneState, p: RuleParams) -> np.ndarray | None:
    """Above the hook point behind the handle, down to it, then along the joint's axis."""
    ee, handle, axis = s.centres.get(GRIPPER), s.centres.get(task.target), _joint_axis(task, s)
    if ee is None or handle is None or axis is None:
        return None
    hook = handle - axis * (p.pull_hook_m if task.verb == "pull" else p.slide_hook_m)
    delta: np.ndarray = hook - ee
    if float(np.hypot(delta[0], delta[1])) > p.grasp_m:
        delta[2] += p.hover_m  # travel above, come down behind the handle
    elif delta[2] > -p.deadband_m:  # down at the handle: move it along its joint
        delta = axis * p.push_step_m
    return delta


def nearest_patch(points: np.ndarray, at: np.ndarray, radius_m: float) -> np.ndarray:
    """Centre of the points within ``radius_m`` (ground plane) of the one nearest to ``at``."""
    d = np.hypot(*(points[:, :2] - at[:2]).T)
    near = points[np.hypot(*(points[:, :2] - points[int(d.argmin()), :2]).T) < radius_m]
    lo, hi = np.percentile(near, [10, 90], axis=0)
    centre: np.ndarray = (lo + hi) / 2
    return centre


def grasp_z(goal_name: str, goal: np.ndarray, s: SceneState, p: RuleParams) -> float:
    """Height a pick aims the fingertips at: the target's centre; for a round target resting
    on the table, below its equator (half its top's height; the camera sees only its upper
    half, whose centre lies ~1.5 cm above the equator of a 5 cm sphere); for a flat one, half
    its top's height (its seen centre is its top surface: fingers closed within the dead band
    above that hold a 2 cm towel by its upper edge, and it slips out while it is dragged)."""
    flat = goal_name in s.flat_tops
    top = s.flat_tops[goal_name] if flat else s.tops.get(goal_name)
    if top is None or top > p.table_z_m + p.hover_m:  # neither, or held up in the air
        return float(goal[2])
    return (top + p.table_z_m) / 2 - (0.0 if flat else p.round_grasp_below_m)


def _signs(delta: np.ndarray, deadband: float) -> list[int]:
    return [int(np.sign(d)) if abs(d) > deadband else 0 for d in delta]


def _image_delta_to_world(
    ee: Box, goal: Box, camera: Camera | None, depth_m: float
) -> tuple[np.ndarray, float]:
    """Image offset ee→goal as a world (dx, dy, 0) direction in metres (no depth available)."""
    du, dv = goal.center[0] - ee.center[0], goal.center[1] - ee.center[1]
    if camera is None:  # documented default: a camera facing the robot from the front
        return np.array([dv, du, 0.0]) * 1e-3, 1e-3
    # ground-plane motion seen at the end effector's pixel: solve [u_x u_y] [dx dy]^T = [du dv]
    origin = camera.unproject(np.array(ee.center), np.array(depth_m))
    axes = origin + np.eye(3)[:2] * 0.01
    (uv0, _), (uvs, _) = camera.project(origin), camera.project(axes)
    J = (uvs - uv0).T / 0.01  # pixels per metre, 2×2
    dxy = np.linalg.lstsq(J, np.array([du, dv]), rcond=None)[0]
    return np.array([dxy[0], dxy[1], 0.0]), 1.0 / max(1e-6, float(np.abs(J).max()))


def _off_table_line(push: SubTask, s: SceneState, p: RuleParams) -> np.ndarray | None:
    """Toward the nearer side edge of the table (the near edge is under the robot, the far one
    out of reach), unless an object to avoid stands in that corridor."""
    obj = s.centres.get(push.target)
    if obj is None:
        return None
    sides = sorted((1.0, -1.0), key=lambda side: abs(p.table_y_m[side > 0] - obj[1]))
    for side in sides:
        blocked = any(
            (q := s.centres.get(a)) is not None
            and abs(q[0] - obj[0]) < p.corridor_m
            and (q[1] - obj[1]) * side > 0
            for a in push.avoid
        )
        if not blocked:
            return np.array([0.0, side, 0.0])
    return np.array([0.0, sides[0], 0.0])


def _push_line(
    task: SubTask, nxt: SubTask | None, s: SceneState, p: RuleParams
) -> np.ndarray | None:
    """Unit ground-plane direction object → destination of the push this sub-task serves."""
    push = task if task.verb == "push" else nxt if task.verb == "reach" else None
    if push is None or push.verb != "push" or not push.destination:
        return None
    if push.destination == OFF_TABLE:
        return _off_table_line(push, s, p)
    obj, dest = s.centres.get(push.target), s.centres.get(push.destination)
    if obj is None or dest is None:
        return None
    d = (dest - obj)[:2]
    n = float(np.linalg.norm(d))
    return np.array([d[0] / n, d[1] / n, 0.0]) if n > 1e-6 else None


def _offset_3d(
    task: SubTask, nxt: SubTask | None, goal_name: str, s: SceneState, p: RuleParams
) -> np.ndarray | None:
    """World offset from the fingertips to where they should go next (None without 3-D)."""
    ee = s.centres.get(GRIPPER)
    if ee is None:
        return None
    if is_opening(task):
        return _opening_offset(task, s, p)
    line = _push_line(task, nxt, s, p)
    if task.verb == "push" and line is not None:
        obj = s.centres[task.target]
        rel = (ee - obj)[:2]
        along = float(rel @ line[:2])
        lateral = float(np.linalg.norm(rel - along * line[:2]))
        back = p.push_off_approach_m
        off = is_push_off(task)
        # off the table: fingertips a dead band below the centre (a 2 cm block leaves no room)
        push_z = obj[2] - p.deadband_m
        low = float(ee[2]) < float(obj[2]) if off else float(ee[2] - obj[2]) < p.push_height_m
        # hidden behind the fingers that push it: keep pushing
        placed = task.target in s.hidden or (
            low and lateral < p.grasp_m and -(back + p.grasp_m) < along < 0.0
        )
        if off and not placed:
            # no reach sub-task before a push off the table: get behind the object first
            behind: np.ndarray = obj - line * back - ee
            behind[2] = push_z - ee[2]
            if float(np.hypot(behind[0], behind[1])) > p.grasp_m:
                behind[2] += p.hover_m
            return behind
        if not off and not placed:
            # the object is not before the fingers (it slid aside, or they went past it)
            return _come_behind(obj, line, ee, p)
        # push along object → destination, low: descend only when too high to touch it
        if not off:
            push_z = obj[2] if ee[2] - obj[2] > p.push_height_m else ee[2]
        return np.array([line[0] * p.push_step_m, line[1] * p.push_step_m, push_z - ee[2]])
    if task.verb == "reach" and line is not None:
        return _come_behind(s.centres[task.target], line, ee, p)
    goal = s.centres.get(goal_name)
    if goal is None:
        return None
    if task.verb == "wipe" and goal_name in s.points:
        goal = nearest_patch(s.points[goal_name], ee, p.patch_m)
    if task.verb == "pick" and goal_name in s.hidden:
        if _hint(s, "gripper_closed") and not _hint(s, "grasped"):
            # closed on nothing: it was not under the fingers; lift to see it again
            return np.array([0.0, 0.0, p.hover_m])
        # under the gripper: straight down to grasp height (then close, see `direction`)
        return np.array([0.0, 0.0, min(0.0, p.table_z_m + p.grasp_height_m - float(ee[2]))])
    delta = np.asarray(goal - ee, dtype=np.float64)
    if task.verb == "pick":
        delta[2] = grasp_z(goal_name, goal, s, p) - ee[2]
    pressing = is_press(task)
    if pressing:
        delta[2] -= p.press_depth_m
    far = float(np.hypot(delta[0], delta[1])) > p.grasp_m
    if far and (task.verb in ("pick", "place") or pressing):
        delta[2] += p.hover_m + (p.press_depth_m if pressing else 0.0)  # travel above it
    return delta


def _come_behind(obj: np.ndarray, line: np.ndarray, ee: np.ndarray, p: RuleParams) -> np.ndarray:
    """To the far side of the object from its destination, at its height, to push it from."""
    delta: np.ndarray = obj - line * p.approach_m - ee
    # hysteresis from the height it is at: once down, a start point that shifts as the
    # gripper hides part of the object does not send it back up
    tol = 2 * p.grasp_m if ee[2] - obj[2] < p.hover_m - p.deadband_m / 3 else p.grasp_m
    if float(np.hypot(delta[0], delta[1])) > tol:
        delta[2] += p.hover_m  # travel above, descend behind the object
    return delta


def aim_m(
    task: SubTask, goal_name: str, s: SceneState, p: RuleParams, nxt: SubTask | None = None
) -> np.ndarray | None:
    """φC's aim in the world: where φs's offset (:func:`_offset_3d`) puts the fingertips, in
    metres; in a wipe, at the sweep's height (``wipe_z_m``). None without 3-D."""
    ee = s.centres.get(GRIPPER)
    delta = None if ee is None else _offset_3d(task, nxt, goal_name, s, p)
    if ee is None or delta is None or not np.all(np.isfinite(delta)):
        return None
    at: np.ndarray = np.asarray(ee + delta, dtype=np.float64)
    if task.verb == "wipe":
        # φs descends toward the surface within its dead band (steps of 2 cm land anywhere in
        # it); a finer aim says where in that band the sweep is held
        at[2] = p.table_z_m + p.wipe_z_m
    return at


def aim(at_m: np.ndarray | None, s: SceneState, camera: Camera | None) -> list[float] | None:
    """The same aim on the image: the gripper's box centre shifted by the projection of the
    fingertips' way to ``at_m`` (:func:`aim_m`). None without it, the camera or the box."""
    ee_box, ee = s.boxes.get(GRIPPER), s.centres.get(GRIPPER)
    if at_m is None or camera is None or ee_box is None or ee is None:
        return None
    (u0, v0), (u1, v1) = camera.project(np.stack([ee, at_m]))[0]
    if not np.all(np.isfinite([u0, v0, u1, v1])):
        return None
    cu, cv = ee_box.center
    return [round(float(cu + u1 - u0), 2), round(float(cv + v1 - v0), 2)]


def destination_m(task: SubTask, s: SceneState, p: RuleParams) -> np.ndarray | None:
    """Where a push off the table takes its object, in the world: past the edge it is pushed
    over, at the object's height — a destination that is no object of the scene, for the
    moved-object term of Eq. 12. None for other sub-tasks or without 3-D."""
    obj = s.centres.get(task.target)
    line = _off_table_line(task, s, p) if is_push_off(task) else None
    if obj is None or line is None:
        return None
    side = float(line[1])
    return np.array([obj[0], p.table_y_m[side > 0] + side * p.off_table_m, obj[2]], np.float64)


def direction(
    task: SubTask,
    goal_name: str,
    s: SceneState,
    p: RuleParams,
    camera: Camera | None,
    nxt: SubTask | None = None,
    default_depth_m: float = 1.0,
) -> DirectionResult:
    """φs (Eq. 1) as a rule: signs of the offset from the end effector to where it goes next."""
    # presses and pushes use closed fingers: open ones straddle a button cap, land on the edge
    # of a wide flat block, and let a block pushed along the gap between them pass through
    close = (
        task.verb in ("place", "wipe", "push")
        or (task.verb == "reach" and _push_line(task, nxt, s, p) is not None)
        or is_opening(task)
        or (task.verb == "pick" and _near(goal_name, GRIPPER, s, p))
    )
    ee_box, goal_box = s.boxes.get(GRIPPER), region_box(goal_name, s.boxes)
    # out of view, placed by proprioception (3-D only)
    felt = ee_box is None and GRIPPER in s.centres and goal_name in s.centres
    if (ee_box is None and not felt) or goal_box is None:
        missing = GRIPPER if ee_box is None else goal_name
        return DirectionResult(
            dx=0, dy=0, dz=0, g=int(close), target=goal_name, reasoning=f"{missing} not visible"
        )
    delta = _offset_3d(task, nxt, goal_name, s, p)
    if delta is not None:
        horiz = float(np.hypot(delta[0], delta[1]))
        if task.verb == "pick":  # close with the fingertips at the target's height
            # a flat target (its centre at the table): the fingertips seen over it cannot get
            # closer than the height of the fingers' pads
            goal_z = float(s.centres[goal_name][2]) if goal_name in s.centres else np.inf
            tol = p.flat_grasp_m if goal_z < p.table_z_m + p.flat_m else p.deadband_m
            low = -p.deadband_m < delta[2] <= 0.0 if goal_name in s.hidden else delta[2] > -tol
            close = (horiz < p.grasp_m and low) or _hint(s, "grasped") is True
            if _hint(s, "gripper_closed") and _hint(s, "grasped") is False:
                close = False  # closed on nothing: open, then grasp again
        if task.verb == "place":
            close = not (horiz < p.grasp_m)  # open once over the destination
        signs = _signs(delta, p.deadband_m)
        ee_z = float(s.centres[GRIPPER][2])
        why = f"3-D offset to {goal_name}: {np.round(delta, 3).tolist()} m, fingertips z {ee_z:.3f}"
    elif ee_box is None:  # felt, not seen, and no 3-D offset to go by (an opening's lost handle)
        return DirectionResult(
            dx=0, dy=0, dz=0, g=int(close), target=goal_name, reasoning=f"{GRIPPER} not visible"
        )
    else:
        depth = default_depth_m
        if camera is not None and GRIPPER in s.centres:
            depth = float(camera.project(s.centres[GRIPPER])[1])  # camera z, not world z
        delta, m_per_px = _image_delta_to_world(ee_box, goal_box, camera, depth)
        signs = _signs(delta, p.deadband_px * m_per_px)
        why = f"image offset to {goal_name} mapped to the ground plane"
    return DirectionResult(
        dx=signs[0], dy=signs[1], dz=signs[2], g=int(close), target=goal_name, reasoning=why
    )
