"""3-D grounding of boxes through depth and the camera (the paper's T)."""

from __future__ import annotations

import numpy as np
import pytest

from services.common.schemas import Box
from services.planner.traj.grounding import (
    GroundedObject,
    GroundingError,
    complete_hidden,
    ground_box,
    ground_boxes,
)
from tests.planner.traj.scene import TABLE_Z, camera, project_box, render_depth

W = H = 128
LO, HI = np.array([0.48, -0.05, 0.0]), np.array([0.54, 0.01, 0.08])


def test_box_on_table_grounds_to_its_centre_and_extent() -> None:
    cam = camera(W, H)
    depth = render_depth(cam, W, H, [(LO, HI)])
    obj = ground_box(project_box(cam, LO, HI, "cube"), depth, cam, table_z=TABLE_Z)
    assert obj.label == "cube"
    # the box pixels include table around the object: those are dropped, not averaged in
    assert np.allclose(obj.center[:2], (LO[:2] + HI[:2]) / 2, atol=0.012)
    assert abs(obj.hi[2] - HI[2]) < 0.01 and obj.lo[2] == pytest.approx(TABLE_Z)
    assert np.all(obj.hi[:2] - obj.lo[:2] > 0.03)  # extent, not a point
    assert np.all(obj.hi[:2] - obj.lo[:2] < 0.09)


def test_centre_pixel_hole_and_noise_do_not_matter() -> None:
    cam = camera(W, H)
    depth = render_depth(cam, W, H, [(LO, HI)])
    box = project_box(cam, LO, HI)
    u, v = (round(c) for c in box.center)
    holed = depth.copy()
    holed[v - 1 : v + 2, u - 1 : u + 2] = 0.0  # a hole where the centre pixel is
    holed[v + 3, u] = np.nan
    obj = ground_box(box, holed, cam, table_z=TABLE_Z)
    ref = ground_box(box, depth, cam, table_z=TABLE_Z)
    assert np.allclose(obj.center, ref.center, atol=0.005)


def test_flat_object_keeps_its_footprint() -> None:
    cam = camera(W, H)
    lo, hi = np.array([0.4, 0.1, 0.0]), np.array([0.5, 0.2, 0.002])
    depth = render_depth(cam, W, H, [(lo, hi)])
    obj = ground_box(project_box(cam, lo, hi, "spill"), depth, cam, table_z=TABLE_Z)
    assert np.allclose(obj.center[:2], [0.45, 0.15], atol=0.01)
    assert obj.hi[2] < 0.01
    assert obj.hi[0] - obj.lo[0] > 0.07


def test_box_without_depth_is_an_error_and_skipped_in_a_list() -> None:
    cam = camera(W, H)
    depth = render_depth(cam, W, H, [(LO, HI)])
    box = project_box(cam, LO, HI)
    with pytest.raises(GroundingError):
        ground_box(box, np.zeros_like(depth), cam)
    outside = Box(x1=500, y1=500, x2=600, y2=600, label="far")
    got = ground_boxes([outside, box], depth, cam, table_z=TABLE_Z)
    assert len(got) == 1 and got[0].label == ""


def test_board_with_a_block_on_it_keeps_the_board_footprint_and_height() -> None:
    cam = camera(W, H)
    board = (np.array([0.4, -0.15, 0.0]), np.array([0.7, 0.15, 0.004]))
    block = (np.array([0.5, 0.0, 0.004]), np.array([0.54, 0.04, 0.044]))
    depth = render_depth(cam, W, H, [board, block])
    obj = ground_box(project_box(cam, *board, "board"), depth, cam, table_z=TABLE_Z)
    assert np.allclose(obj.center[:2], [0.55, 0.0], atol=0.01)
    assert obj.hi[2] < 0.01  # the block standing on it is not the board's height
    assert obj.hi[0] - obj.lo[0] > 0.27


def test_hand_above_the_object_is_not_part_of_it() -> None:
    cam = camera(W, H)
    hand = (np.array([0.49, -0.04, 0.09]), np.array([0.53, 0.0, 0.16]))  # 1 cm above it
    depth = render_depth(cam, W, H, [(LO, HI), hand])
    box = project_box(cam, LO, HI)
    box = Box(x1=box.x1, y1=box.y1 - 8, x2=box.x2, y2=box.y2)  # the box reaches up to the hand
    ee = np.array([0.51, -0.02, 0.07])
    with_hand = ground_box(box, depth, cam, table_z=TABLE_Z)
    obj = ground_box(box, depth, cam, table_z=TABLE_Z, robot_ee=ee)
    assert with_hand.hi[2] > 0.1
    assert abs(obj.hi[2] - HI[2]) < 0.01


def test_what_floats_above_an_object_is_not_part_of_it() -> None:
    cam = camera(W, H)
    plate = (np.array([0.45, -0.07, 0.0]), np.array([0.6, 0.07, 0.012]))
    arm = (np.array([0.48, -0.02, 0.2]), np.array([0.56, 0.02, 0.3]))  # a link far above it
    depth = render_depth(cam, W, H, [plate, arm])
    box = project_box(cam, *plate, "plate")
    box = Box(x1=box.x1, y1=box.y1 - 20, x2=box.x2, y2=box.y2)  # the box takes the link in
    obj = ground_box(box, depth, cam, table_z=TABLE_Z)
    assert obj.hi[2] < 0.02
    assert np.allclose(obj.center[:2], [0.525, 0.0], atol=0.01)


def test_floor_beyond_the_table_edge_is_not_the_object() -> None:
    cam = camera(W, H)
    depth = render_depth(cam, W, H, [(LO, HI)])
    box = project_box(cam, LO, HI, "cube")
    floored = depth.copy()
    v = int(box.y2)
    floored[v - 2 : v + 1] *= 1.6  # the bottom rows see far past the table, down to the floor
    obj = ground_box(box, floored, cam, table_z=TABLE_Z)
    assert obj.lo[2] >= TABLE_Z - 1e-6 and abs(obj.hi[2] - HI[2]) < 0.01
    assert np.allclose(obj.center[:2], (LO[:2] + HI[:2]) / 2, atol=0.015)


def _box(lo: list[float], hi: list[float], n: int = 50) -> GroundedObject:
    a, b = np.asarray(lo), np.asarray(hi)
    return GroundedObject("block", (a + b) / 2, a, b, n)


def test_partial_sighting_is_completed_on_the_side_the_hand_hides() -> None:
    eye = np.array([0.95, 0.0, 0.85])
    full = _box([0.43, -0.02, 0.0], [0.47, 0.02, 0.04], 100)
    # the hand just on the robot's side of the block: its shadow hides the block's −x half
    half = _box([0.452, -0.02, 0.0], [0.472, 0.02, 0.04])
    done = complete_hidden(half, full, np.array([0.46, 0.0, 0.02]), eye, 0.15)
    assert np.allclose(done.lo, [0.432, -0.02, 0.0]) and np.allclose(done.hi, half.hi)
    # beside it along y: the missing part is on the hand's side
    side = _box([0.43, 0.0, 0.0], [0.47, 0.02, 0.04])
    done = complete_hidden(side, full, np.array([0.45, -0.06, 0.02]), eye, 0.15)
    assert np.isclose(done.lo[1], -0.02) and np.isclose(done.hi[1], 0.02)
    # far from the hand, or flat (a board, a spill being wiped): a sighting is what it is
    assert complete_hidden(half, full, np.array([0.7, 0.2, 0.2]), eye, 0.15) is half
    flat_full, flat = (
        _box([0.4, -0.1, 0.0], [0.5, 0.1, 0.002]),
        _box([0.45, -0.1, 0.0], [0.5, 0.1, 0.002]),
    )
    assert complete_hidden(flat, flat_full, np.array([0.45, 0.0, 0.05]), eye, 0.15) is flat
