"""3-D grounding of image boxes: the paper's ``T c(·)`` (Eqs. for P_init, P_end), made robust.

A box's centre pixel may fall on a depth hole, on the background or on an object's edge, so the
point of a box is computed from *all* its pixels' 3-D points: invalid depths are dropped, so are
points of the robot's hand and arm, points floating above a gap in height (whatever hovers over
the object), and points on the table plane when the object stands out of it; the object's
position and axis-aligned extent come from trimmed percentiles of what is left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.common.geometry import Camera
from services.common.schemas import Box

GRIPPER = "gripper"  # the hand's label among the localised objects
MIN_POINTS = 3
"""Fewer valid pixels than this and a box cannot be grounded."""
ROBOT_RADIUS_M = 0.1  # the hand (about 20 cm wide) and the arm around the base–hand line
ROBOT_ABOVE_M = 0.02  # points this far above the end-effector point belong to the hand
FINGERTIP_BELOW_M = 0.015  # the fingertips reach this far below the end-effector point
BELOW_TABLE_M = 0.01
Z_GAP_M = 0.025  # a gap in height this large separates an object from what hovers over it
HAND_HIGH_M = 0.06  # above this the fingers cannot be told from objects on the table by height


class GroundingError(ValueError):
    """A box with no usable depth inside the image."""


@dataclass(frozen=True)
class GroundedObject:
    """An object in the world frame: a reference point and an axis-aligned extent (metres)."""

    label: str
    center: np.ndarray  # (3,) middle of the trimmed extent
    lo: np.ndarray  # (3,) lower corner
    hi: np.ndarray  # (3,) upper corner
    n_points: int

    @property
    def top(self) -> np.ndarray:
        """The centre of the top face (where a gripper presses or hovers)."""
        return np.array([self.center[0], self.center[1], self.hi[2]])

    @property
    def half_extent(self) -> np.ndarray:
        return np.asarray((self.hi - self.lo) / 2.0)

    def as_json(self) -> dict[str, object]:
        return {
            "label": self.label,
            "center_m": [round(float(x), 4) for x in self.center],
            "lo_m": [round(float(x), 4) for x in self.lo],
            "hi_m": [round(float(x), 4) for x in self.hi],
            "n_points": self.n_points,
        }


def box_points(
    box: Box, depth: np.ndarray, camera: Camera, max_depth_m: float = 10.0
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (P, 2) and world points (P, 3) of the box's pixels with a valid depth."""
    h, w = depth.shape
    u0, v0 = max(0, int(np.floor(box.x1))), max(0, int(np.floor(box.y1)))
    u1, v1 = min(w - 1, int(np.ceil(box.x2))), min(h - 1, int(np.ceil(box.y2)))
    if u1 < u0 or v1 < v0:
        return np.zeros((0, 2)), np.zeros((0, 3))
    vv, uu = np.mgrid[v0 : v1 + 1, u0 : u1 + 1]
    d = depth[v0 : v1 + 1, u0 : u1 + 1].astype(np.float64)
    valid = np.isfinite(d) & (d > 1e-4) & (d < max_depth_m)
    uv = np.stack([uu[valid], vv[valid]], axis=-1).astype(np.float64)
    return uv, camera.unproject(uv, d[valid])


def robot_points(pts: np.ndarray, ee: np.ndarray) -> np.ndarray:
    """Mask of points (P, 3) that can be the robot: above the fingertips and near the line from
    the base (the world origin) to the hand in x, y — the hand and the links that reach it."""
    e = np.asarray(ee[:2], float)
    t = np.clip(pts[:, :2] @ e / max(float(e @ e), 1e-9), 0.0, 1.0)
    off = np.linalg.norm(pts[:, :2] - t[:, None] * e, axis=1)
    return np.asarray((off < ROBOT_RADIUS_M) & (pts[:, 2] > ee[2] + ROBOT_ABOVE_M))


def resting_on_table(pts: np.ndarray, table_z: float) -> np.ndarray:
    """The points connected to the table in height: whatever floats above a gap of more than
    ``Z_GAP_M`` (an arm link, a held object over a plate) is not the object resting there, and
    what lies below the table top is the floor (or an object that has fallen off)."""
    pts = pts[pts[:, 2] > table_z - BELOW_TABLE_M]  # the floor beyond the table's edge
    if len(pts) == 0:
        return pts
    z = np.sort(pts[:, 2])
    if z[0] > table_z + Z_GAP_M:  # nothing of it near the table: leave it to the caller
        return pts
    gaps = np.nonzero(np.diff(z) > Z_GAP_M)[0]
    # cut only when what lies below the gap is most of the box: else the box is an object whose
    # lower part is hidden, standing on the table seen around it
    if len(gaps) == 0 or gaps[0] + 1 < 0.5 * len(z):
        return pts
    return np.asarray(pts[pts[:, 2] <= z[gaps[0]] + 1e-9])


def ground_box(
    box: Box,
    depth: np.ndarray,
    camera: Camera,
    table_z: float | None = None,
    robot_ee: np.ndarray | None = None,
    robot_box: Box | None = None,
    trim: float = 2.0,
    above_table_m: float = 0.005,
    raised_fraction: float = 0.3,
) -> GroundedObject:
    """One box → a :class:`GroundedObject` (raises :class:`GroundingError` when it has no depth).

    ``robot_ee``: points that can be the robot's hand or arm are dropped (:func:`robot_points`),
    and, given the gripper's own box ``robot_box``, the fingers' pixels inside it, so a hand
    hovering over or in front of an object does not pull its extent up.
    """
    uv, pts = box_points(box, depth, camera)
    if robot_ee is not None:
        drop = robot_points(pts, robot_ee)
        high = table_z is None or robot_ee[2] > table_z + HAND_HIGH_M
        if robot_box is not None and high:  # the fingers: in the gripper's box, above the tips
            inside = (uv[:, 0] >= robot_box.x1) & (uv[:, 0] <= robot_box.x2)
            inside &= (uv[:, 1] >= robot_box.y1) & (uv[:, 1] <= robot_box.y2)
            drop |= inside & (pts[:, 2] > robot_ee[2] - FINGERTIP_BELOW_M)
        pts = pts[~drop]
    if len(pts) < MIN_POINTS:
        raise GroundingError(f"box {box.label or '?'} has fewer than {MIN_POINTS} valid depths")
    if table_z is not None:
        pts = resting_on_table(pts, table_z)
        if len(pts) < MIN_POINTS:
            raise GroundingError(f"box {box.label or '?'} has no points on the table")
    flat_z = None
    if table_z is not None:
        raised = pts[:, 2] > table_z + above_table_m
        if raised.mean() >= raised_fraction:
            pts = pts[raised]  # an object standing out of the table: drop the table around it
        elif (~raised).sum() >= MIN_POINTS:
            # a flat object (board, spill): its footprint is the box on the table; whatever stands
            # on it (a block on the board) is a minority and says nothing about its height
            flat_z = pts[~raised, 2]
    lo = np.percentile(pts, trim, axis=0)
    hi = np.percentile(pts, 100.0 - trim, axis=0)
    if flat_z is not None:
        lo[2], hi[2] = float(flat_z.min()), float(flat_z.max())
    if table_z is not None:
        lo[2] = min(lo[2], table_z)  # an object on the table reaches down to it
        hi[2] = max(hi[2], table_z)
    # the middle of the trimmed extent, not the mean of the points: the camera sees the top and
    # the near faces, so the points' mean leans towards the camera
    center = 0.5 * (lo + hi)
    return GroundedObject(box.label, center, lo, hi, len(pts))


def ground_boxes(
    boxes: list[Box],
    depth: np.ndarray,
    camera: Camera,
    table_z: float | None = None,
    robot_ee: np.ndarray | None = None,
    robot_box: Box | None = None,
) -> list[GroundedObject]:
    """Ground every box that has depth; boxes without any are skipped (they cannot be avoided)."""
    out = []
    for b in boxes:
        try:
            out.append(ground_box(b, depth, camera, table_z, robot_ee, robot_box))
        except GroundingError:
            continue
    return out


HAND_CENTRE_ABOVE_M = 0.06  # the middle of the hand body above the fingertip point
PARTIAL_M = 0.005  # a sighting this much shorter than the object's full extent is partial
FLAT_M = 0.01  # flat objects (a board, a spill) are not completed: they shrink for real


def complete_hidden(
    o: GroundedObject, full: GroundedObject, ee: np.ndarray, eye: np.ndarray, near_m: float
) -> GroundedObject:
    """A partial sighting of ``o`` next to the hand, grown back to its ``full`` extent on the side
    the hand hides.

    Next to the hand the camera sees only part of an object: its extent shrinks and its middle
    moves away from the hand by up to half its size (2 cm for a block, enough to call a push off
    its line). The hand hides what lies under its shadow, cast from the camera onto the object's
    top: per horizontal axis the missing part is on the side of that shadow, and the object's
    size is that of its fullest sighting with the hand away (``full``). The middle of the hand
    is the shadow's reference, so a part is only added where the seen extent is short.
    """
    size, full_size = o.hi - o.lo, full.hi - full.lo
    if float(full_size[2]) < FLAT_M or float(np.linalg.norm(ee[:2] - o.center[:2])) > near_m:
        return o
    hand = np.array([ee[0], ee[1], ee[2] + HAND_CENTRE_ABOVE_M])
    top = float(o.hi[2])
    s = (eye[2] - top) / max(float(eye[2] - hand[2]), 1e-6)
    shadow = eye + (hand - eye) * s if hand[2] > top else hand  # on the object's top plane
    lo, hi = o.lo.copy(), o.hi.copy()
    for a in range(2):
        if float(full_size[a] - size[a]) <= PARTIAL_M:
            continue
        if shadow[a] > o.center[a]:
            hi[a] = lo[a] + full_size[a]
        else:
            lo[a] = hi[a] - full_size[a]
    hi[2] = max(float(hi[2]), float(lo[2] + full_size[2]))  # the top seen lower, never higher
    return GroundedObject(o.label, 0.5 * (lo + hi), lo, hi, o.n_points)
