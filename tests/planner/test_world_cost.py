"""Eq. 12 in world coordinates (services/planner/world_cost.py) against the paper's image form."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import torch

from services.common.gateway_api import LocalizeResult, SubTask
from services.common.geometry import Camera, intrinsics_from_fov, look_at
from services.common.schemas import Box
from services.planner import world_cost as wc
from services.planner.base import make_planner
from services.planner.settings import PlannerSettings

# the sim's camera (services/sim/world.py): in front of the robot, looking back and down
CAMERA = Camera(
    K=intrinsics_from_fov(64, 64, 38.0),
    world_T_cam=look_at(np.array([0.95, 0.0, 0.85]), np.array([0.5, 0.0, 0.03])),
)
HAND_M = np.array([0.0, 0.0, 0.07])  # the hand seen above its fingertips
GREY, RED, MAGENTA, YELLOW = (120, 120, 120), (200, 30, 30), (230, 40, 230), (240, 200, 30)


def _px(point: np.ndarray) -> tuple[float, float]:
    (u, v), _ = CAMERA.project(np.asarray(point, np.float64))
    return float(u), float(v)


def _depth_of_planes(boxes: list[tuple[tuple[float, float, float, float], float]]) -> np.ndarray:
    """A 64² depth image of the table (z = 0) with flat tops at the given heights in boxes."""
    vv, uu = np.mgrid[0:64, 0:64]
    uv = np.stack([uu, vv], axis=-1).astype(np.float64)
    height = np.zeros((64, 64))
    for (x1, y1, x2, y2), z in boxes:
        height[(uu >= x1) & (uu <= x2) & (vv >= y1) & (vv <= y2)] = z
    points = wc.lift(CAMERA, torch.from_numpy(uv), torch.from_numpy(height)).double().numpy()
    return CAMERA.project(points)[1].astype(np.float32)


def _context(o_t: np.ndarray, depth: np.ndarray, ee_m: np.ndarray) -> Any:
    """What ``_vlm_cost`` reads of an episode: O_t, its depth, the camera, the fingertips."""
    return SimpleNamespace(
        rgb=o_t, depth=depth, camera=CAMERA,
        observation=SimpleNamespace(ee_pose=SimpleNamespace(position_m=list(ee_m))),
    )  # fmt: skip


def test_lift_puts_a_pixel_back_on_the_world_point_it_came_from() -> None:
    rng = np.random.default_rng(0)
    points = np.column_stack(
        [rng.uniform(0.3, 0.7, 20), rng.uniform(-0.3, 0.3, 20), rng.uniform(0.0, 0.2, 20)]
    )
    uv, _ = CAMERA.project(points)
    back = wc.lift(CAMERA, torch.from_numpy(uv), torch.from_numpy(points[:, 2])).numpy()
    assert back == pytest.approx(points, abs=1e-4)


def test_a_box_half_hidden_by_the_hand_has_the_objects_height_not_the_hands() -> None:
    block = (30.0, 24.0, 40.0, 30.0)
    hand_over_top = (30.0, 24.0, 40.0, 26.0)  # the upper third of the box sees the hand
    depth = _depth_of_planes([(block, 0.04), (hand_over_top, 0.17)])
    z = wc.surface_heights(np.array([block]), depth, CAMERA)
    assert z[0] == pytest.approx(0.04, abs=2e-3)
    depth[:] = np.nan  # nothing measured there: no height
    assert np.isnan(wc.surface_heights(np.array([block]), depth, CAMERA)[0])


def test_the_fingertips_path_is_the_sum_of_the_commanded_translations() -> None:
    seq = torch.zeros((1, 3, 7))
    seq[0, :, 1] = 0.02
    path = wc.fingertip_path(np.array([0.4, 0.0, 0.1]), seq)
    assert path[0, :, 1].tolist() == pytest.approx([0.02, 0.04, 0.06])
    assert path[0, :, 0].tolist() == pytest.approx([0.4] * 3)


def _square(img: np.ndarray, uv: tuple[float, float], half: int, rgb: tuple[int, ...]) -> None:
    u, v = round(uv[0]), round(uv[1])
    img[v - half : v + half, u - half : u + half] = rgb


E0, BLOCK = np.array([0.45, -0.10, 0.10]), np.array([0.45, 0.05, 0.04])
STEPS = {"A": np.array([0.0, 0.02, -0.01]), "B": np.array([0.02, 0.02, 0.0])}


def _two_candidates() -> tuple[LocalizeResult, Any, np.ndarray, torch.Tensor, torch.Tensor]:
    """Candidate A brings the fingertips down toward the block; candidate B moves them toward
    the camera, which on the image brings the *hand's* box centre nearer the block's while the
    fingertips end up 13 cm from it. → (φC's answer, context, O_t, frames, sequences)."""
    seq = torch.zeros((2, 5, 7))
    frames = np.zeros((2, 5, 64, 64, 3), np.uint8)
    frames[:] = GREY
    for n, d in enumerate(STEPS.values()):
        seq[n, :, :3] = torch.from_numpy(np.tile(d, (5, 1)))
        for t in range(5):
            _square(frames[n, t], _px(BLOCK), 3, RED)
            _square(frames[n, t], _px(E0 + d * (t + 1) + HAND_M), 2, MAGENTA)
    o_t = np.zeros((64, 64, 3), np.uint8)
    o_t[:] = GREY
    _square(o_t, _px(BLOCK), 3, RED)
    _square(o_t, _px(E0 + HAND_M), 2, MAGENTA)
    (bu, bv), (hu, hv) = _px(BLOCK), _px(E0 + HAND_M)
    loc = LocalizeResult(
        end_effector=Box(x1=hu - 2, y1=hv - 2, x2=hu + 2, y2=hv + 2, label="gripper"),
        sub_goal=Box(x1=bu - 3, y1=bv - 3, x2=bu + 3, y2=bv + 3, label="cube"),
        sub_goal_name="cube", subtask_index=0, num_subtasks=1,
    )  # fmt: skip
    top = (bu - 3, bv - 3, bu + 3, bv + 3)
    ctx = _context(o_t, _depth_of_planes([(top, 0.04)]), E0)
    return loc, ctx, o_t, torch.from_numpy(frames), seq


def _costs(loc: LocalizeResult, **settings: Any) -> list[float]:
    _, ctx, o_t, frames, seq = _two_candidates()
    planner: Any = make_planner("vlmpc", PlannerSettings(**settings))
    cost, _ = planner._vlm_cost(loc, ctx, o_t, frames, seq, {})
    return list(cost.tolist())


def test_world_space_follows_the_fingertips_where_the_image_follows_the_hand() -> None:
    """The paper's image-space Eq. 12 prefers B (the hand's box nears the block), the
    world-space form A (the fingertips do)."""
    loc = _two_candidates()[0]
    costs = {space: _costs(loc, vlm_cost_space=space) for space in ("image", "world")}
    assert costs["image"][1] < costs["image"][0]
    assert costs["world"][0] < costs["world"][1]
    # metres: Σ_τ ‖e_τ − s‖ of A's commanded path against the block's top (0.475 m)
    assert costs["world"][0] == pytest.approx(0.475, abs=0.02)


def test_world_space_attracts_to_the_3d_aim_when_asked() -> None:
    """φC's aim_m where B's fingertips end: ``vlm_cost_target: aim`` prefers B, Σ_τ of its
    distances to that fixed point; without aim_m, the lifted sub-goal as before."""
    loc = _two_candidates()[0]
    aim = E0 + 5 * STEPS["B"]
    aimed = loc.model_copy(update={"aim_m": aim.tolist()})
    assert _costs(aimed, vlm_cost_target="sub_goal") == _costs(loc, vlm_cost_target="sub_goal")
    costs = _costs(aimed, vlm_cost_target="aim")
    assert costs[1] < costs[0]
    path_b = E0 + np.outer(np.arange(1, 6), STEPS["B"])
    assert costs[1] == pytest.approx(float(np.linalg.norm(path_b - aim, axis=1).sum()), abs=1e-4)
    assert _costs(loc, vlm_cost_target="aim") == _costs(loc, vlm_cost_target="sub_goal")


def _push_candidates() -> tuple[LocalizeResult, Any, np.ndarray, torch.Tensor, torch.Tensor]:
    """A push off the table: candidate A pushes the block 2 cm a step toward +y, the fingertips
    6 cm behind it all along; candidate B stays put. The fingertips keep their distance to the
    block in both, so only where the block goes tells them apart."""
    block, e0, push = np.array([0.45, 0.20, 0.04]), np.array([0.45, 0.14, 0.04]), [0.0, 0.02, 0.0]
    seq = torch.zeros((2, 5, 7))
    seq[0, :, :3] = torch.tensor(push)
    frames = np.zeros((2, 5, 64, 64, 3), np.uint8)
    frames[:] = GREY
    for n in range(2):
        for t in range(5):
            shift = seq[n, : t + 1, :3].sum(0).numpy()
            _square(frames[n, t], _px(block + shift), 3, YELLOW)
            _square(frames[n, t], _px(e0 + shift + HAND_M), 2, MAGENTA)
    o_t = np.zeros((64, 64, 3), np.uint8)
    o_t[:] = GREY
    _square(o_t, _px(block), 3, YELLOW)
    _square(o_t, _px(e0 + HAND_M), 2, MAGENTA)
    (bu, bv), (hu, hv) = _px(block), _px(e0 + HAND_M)
    flat = Box(x1=bu - 3, y1=bv - 3, x2=bu + 3, y2=bv + 3, label="flat_block")
    loc = LocalizeResult(
        end_effector=Box(x1=hu - 2, y1=hv - 2, x2=hu + 2, y2=hv + 2, label="gripper"),
        sub_goal=flat, sub_goal_name="flat_block", subtask_index=0, num_subtasks=1, moved=flat,
        destination_m=[0.45, 0.40, 0.04],
    )  # fmt: skip
    ctx = _context(o_t, _depth_of_planes([((flat.x1, flat.y1, flat.x2, flat.y2), 0.04)]), e0)
    return loc, ctx, o_t, torch.from_numpy(frames), seq


def test_a_push_off_the_table_is_scored_by_where_the_block_goes() -> None:
    """With φC's destination_m the moved-object term prefers the candidate that pushes, by the
    way the block travels toward it (Σ_τ 2 cm·τ = 0.30 m in world space); without it the block
    measured against itself adds nothing and the two candidates tie on the sub-goal term."""
    loc, ctx, o_t, frames, seq = _push_candidates()

    def costs(answer: LocalizeResult, **settings: Any) -> list[float]:
        planner: Any = make_planner("vlmpc", PlannerSettings(**settings))
        cost, _ = planner._vlm_cost(answer, ctx, o_t, frames, seq, {})
        return list(cost.tolist())

    plain = costs(loc, w_moved=0.0)
    assert plain[0] == pytest.approx(plain[1], abs=0.02)
    world = costs(loc, w_moved=1.0)
    assert world[1] - world[0] == pytest.approx(0.30, abs=0.03)
    undirected = loc.model_copy(update={"destination_m": None})
    assert costs(undirected, w_moved=1.0) == pytest.approx(plain, abs=0.02)
    image = costs(loc, w_moved=1.0, vlm_cost_space="image")
    image_plain = costs(loc, w_moved=0.0, vlm_cost_space="image")
    # on the image, the destination projected: the block's ~2 px a step, Σ_τ ≈ 30 px more for A
    gain_px = (image[1] - image[0]) - (image_plain[1] - image_plain[0])
    assert image[0] < image[1] and gain_px == pytest.approx(30.0, abs=4.0)


def test_a_wipe_draws_the_fingertips_to_the_aims_height_not_the_surface() -> None:
    """Two candidates over the same ground track, one coming down 1 cm a step toward the
    block's top (4 cm), one holding its height (10 cm). On the surface's height the first is
    preferred; in a wipe (``aim_height_verbs``) with φC's aim at 10 cm, the second, Σ_τ of its
    distances to the tracked sub-goal raised to that height. Other verbs keep the surface."""
    loc, ctx, o_t, frames, seq = _two_candidates()
    seq[:, :, :3] = torch.tensor([[0.0, 0.02, -0.01], [0.0, 0.02, 0.0]]).unsqueeze(1)
    aim = [0.45, 0.05, 0.10]
    wipe = loc.model_copy(
        update={"aim_m": aim, "subtask": SubTask(verb="wipe", target="towel", destination="cube")}
    )

    def costs(answer: LocalizeResult, **settings: Any) -> list[float]:
        planner: Any = make_planner("vlmpc", PlannerSettings(**settings))
        return list(planner._vlm_cost(answer, ctx, o_t, frames, seq, {})[0].tolist())

    surface = costs(wipe, aim_height_verbs=())
    assert surface[0] < surface[1]
    held = costs(wipe)  # the default: ("wipe", "place")
    assert held[1] < held[0]
    path = E0 + np.outer(np.arange(1, 6), [0.0, 0.02, 0.0])
    want = float(np.linalg.norm(path - np.array(aim), axis=1).sum())
    assert held[1] == pytest.approx(want, abs=0.01)  # the tracked block is at the aim's x, y
    reach = wipe.model_copy(update={"subtask": SubTask(verb="reach", target="cube")})
    assert costs(reach) == costs(reach, aim_height_verbs=())
    assert costs(wipe.model_copy(update={"aim_m": None})) == surface
