"""The batched tracker (Eq. 11): boxes follow synthetic objects through all N×T frames."""

from __future__ import annotations

import pytest
import torch

from services.common.schemas import Box
from services.planner.tracker import TrackerConfig, centres, hold_last_seen, track_boxes
from services.planner.vlmpc import VLMPC

MAGENTA = (230, 40, 230)
RED = (220, 35, 35)


def _scene(shifts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """O_t and N×T frames: a magenta 6×6 square moved by ``shifts`` [N, T, 2] (dx, dy), a static
    red square, on a textured grey background."""
    n, t = shifts.shape[:2]
    g = torch.Generator().manual_seed(0)
    bg = (100 + torch.randint(0, 20, (48, 48, 1), generator=g)).expand(48, 48, 3)
    first = bg.clone().to(torch.uint8)
    first[20:26, 10:16] = torch.tensor(MAGENTA, dtype=torch.uint8)
    first[30:38, 32:40] = torch.tensor(RED, dtype=torch.uint8)
    frames = first.expand(n, t, 48, 48, 3).clone()
    for i in range(n):
        for j in range(t):
            dx, dy = shifts[i, j].tolist()
            frames[i, j, 20:26, 10:16] = first[20:26, 0:6]  # erase (background copy)
            frames[i, j, 20 + dy : 26 + dy, 10 + dx : 16 + dx] = torch.tensor(
                MAGENTA, dtype=torch.uint8
            )
    return first, frames


@pytest.mark.parametrize(
    "cfg",
    [
        TrackerConfig(method="colour"),
        TrackerConfig(method="colour", stride=2),
        TrackerConfig(method="ncc"),
    ],
)
def test_boxes_follow_the_moving_and_the_static_object(cfg: TrackerConfig) -> None:
    shifts = torch.tensor(
        [[[1, 0], [2, 1], [4, 2]], [[0, -2], [-1, -4], [-2, -6]], [[0, 0], [0, 0], [0, 0]]]
    )
    first, frames = _scene(shifts)
    boxes = torch.tensor([[10.0, 20.0, 15.0, 25.0], [32.0, 30.0, 39.0, 37.0]])
    colours = [MAGENTA, None]  # the fiducial's colour known, the other one read from O_t
    out = track_boxes(first, frames, boxes, colours, cfg)
    assert out.shape == (2, 3, 3, 4)
    moved = centres(out[0]) - centres(boxes[0])
    tol = 1.01 if cfg.stride > 1 else 1e-4
    assert torch.allclose(moved, shifts.to(torch.float32), atol=tol)
    assert torch.allclose(out[1], boxes[1].expand(3, 3, 4), atol=tol)


def test_search_window_bounds_the_motion_per_step() -> None:
    # the object jumps 20 px at the first step: outside 2 + 3·1 px, so the box stays put
    shifts = torch.tensor([[[20, 0], [20, 0]]])
    first, frames = _scene(shifts)
    boxes = torch.tensor([[10.0, 20.0, 15.0, 25.0]])
    out = track_boxes(
        first, frames, boxes, [MAGENTA], TrackerConfig(window_px=2, max_px_per_step=3)
    )
    assert torch.allclose(out[0, 0, 0], boxes[0])


def test_no_boxes_gives_an_empty_result() -> None:
    first, frames = _scene(torch.zeros(2, 2, 2, dtype=torch.int64))
    assert track_boxes(first, frames, torch.zeros(0, 4)).shape == (0, 2, 2, 4)


@pytest.mark.parametrize(("lost", "held"), [("origin", False), ("last_seen", True)])
def test_a_lost_box_stays_at_o_t_or_where_it_was_last_seen(lost: str, held: bool) -> None:
    # the square moves 2 px, then 4 px, then leaves the frame (pushed off the table): erased
    shifts = torch.tensor([[[2, 0], [4, 0], [0, 0]]])
    first, frames = _scene(shifts)
    frames[0, 2, 20:26, 10:16] = first[20:26, 0:6]
    boxes = torch.tensor([[10.0, 20.0, 15.0, 25.0]])
    cfg = TrackerConfig(method="colour", hold=(0,) if lost == "last_seen" else ())
    moved = centres(track_boxes(first, frames, boxes, [MAGENTA], cfg)[0, 0]) - centres(boxes[0])
    assert torch.allclose(moved[:2], torch.tensor([[2.0, 0.0], [4.0, 0.0]]), atol=1e-4)
    assert torch.allclose(moved[2], torch.tensor([4.0, 0.0]) if held else torch.zeros(2))


def test_hold_last_seen_fills_forward_and_keeps_o_t_before_the_first_sighting() -> None:
    shift = torch.arange(1.0, 6.0).view(1, 5, 1, 1).expand(2, 5, 1, 2).clone()
    ok = torch.tensor([[False, True, False, False, True], [True, True, True, False, False]])
    out = hold_last_seen(shift, ok[..., None])[..., 0, 0]
    assert out.tolist() == [[0.0, 2.0, 2.0, 2.0, 5.0], [1.0, 2.0, 3.0, 3.0, 3.0]]


@pytest.mark.parametrize(
    ("hold", "held"), [((0, 1), True), ((0,), True), ((1,), False), ((), False)]
)
def test_last_seen_holds_only_the_boxes_it_is_given(hold: tuple[int, ...], held: bool) -> None:
    # box 0 is the magenta square, pushed 2, 4 px and then lost; box 1 the static red square
    first, frames = _scene(torch.tensor([[[2, 0], [4, 0], [0, 0]]]))
    frames[0, 2, 20:26, 10:16] = first[20:26, 0:6]
    boxes = torch.tensor([[10.0, 20.0, 15.0, 25.0], [32.0, 30.0, 39.0, 37.0]])
    cfg = TrackerConfig(method="colour", hold=hold)
    out = (
        centres(track_boxes(first, frames, boxes, [MAGENTA, RED], cfg)[:, 0])
        - centres(boxes)[:, None]
    )
    assert torch.allclose(out[0, 2], torch.tensor([4.0, 0.0]) if held else torch.zeros(2))
    assert torch.allclose(out[1], torch.zeros(3, 2), atol=1e-4)  # the red square never moved


def test_moved_mode_holds_the_boxes_labelled_as_the_moved_object() -> None:
    def box(label: str) -> Box:
        return Box(x1=0, y1=0, x2=4, y2=4, label=label)

    named = [(box("gripper"), "gripper"), (box("red block"), "red block"), (box("cup"), "cup")]
    named.append((box("red block"), "red block"))
    assert VLMPC._held(named, box("red block"), "moved") == (1, 3)
    assert VLMPC._held(named, None, "moved") == ()
    assert VLMPC._held(named, box("red block"), "origin") == ()
    assert VLMPC._held(named, None, "last_seen") == (0, 1, 2, 3)
