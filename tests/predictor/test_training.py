"""Loss, episode windows, the learning-rate schedule and the train command (resume, export)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from services.predictor import checkpoint, train
from services.predictor.data import (
    MIRROR_ACTION,
    Episodes,
    WindowSampler,
    gather_windows,
    load_episodes,
)
from services.predictor.loss import block_weights, dmvfn_loss, lap_loss, laplacian_pyramid
from services.predictor.model import CONFIGS, DMVFNAct


def test_laplacian_pyramid_collapses_back_to_the_image() -> None:
    x = torch.rand(2, 3, 32, 32)
    bands = laplacian_pyramid(x, 4)
    assert [b.shape[-1] for b in bands] == [32, 16, 8, 4]
    rec = bands[-1]
    for band in reversed(bands[:-1]):
        rec = band + F.interpolate(rec, size=band.shape[-2:], mode="bilinear", align_corners=False)
    assert torch.allclose(rec, x, atol=1e-5)


def test_lap_loss_is_zero_for_identical_images_and_grows_with_error() -> None:
    x = torch.rand(2, 3, 32, 32)
    assert lap_loss(x, x).item() == pytest.approx(0.0, abs=1e-7)
    small, large = lap_loss(x + 0.01 * torch.randn_like(x), x), lap_loss(torch.rand_like(x), x)
    assert 0 < small.item() < large.item()


def test_block_weights_and_weighted_sum() -> None:
    w = block_weights(9)
    assert w[-1] == 1.0 and w[0] == pytest.approx(0.8**8)
    target = torch.rand(1, 3, 16, 16)
    outs = [target.clone() for _ in range(8)] + [torch.zeros_like(target)]
    assert dmvfn_loss(outs, target).item() == pytest.approx(lap_loss(outs[-1], target).item())


def _episodes(e: int = 3, steps: int = 6, size: int = 32) -> Episodes:
    """Synthetic episodes where frame k of episode i is filled with the value 10·i + k and
    action k is (i, k, ...), so windows can be checked by value."""
    frames = np.zeros((e, steps + 1, size, size, 3), np.uint8)
    actions = np.zeros((e, steps, 7), np.float32)
    for i in range(e):
        for k in range(steps + 1):
            frames[i, k] = 10 * i + k
            frames[i, k, :, 0] = 200  # a left-edge stripe to see mirroring
        actions[i, :, 0] = i
        actions[i, :, 1] = np.arange(1, steps + 1)
    return Episodes(
        frames,
        actions,
        np.zeros((e, steps + 1, 3), np.float32),
        np.eye(3, dtype=np.float32),
        np.eye(4, dtype=np.float32),
        np.array(["t"] * e),
        np.arange(e),
        np.array(["explore"] * e),
    )


def test_windows_pair_history_actions_and_targets_as_eq5() -> None:
    ep = _episodes()
    prev, cur, past, acts, targets = gather_windows(ep, np.array([1, 1, 2]), np.array([0, 1, 3]), 2)
    # j = 0: the history repeats O_0 and the past actions are zeros (a planner's first step)
    assert prev[0, 5, 5, 0] == 10 and cur[0, 5, 5, 0] == 10 and not past[0].any()
    # j = 1: O_0, O_1; a_{t-1} = 0 (none), a_t = action 0 (which produced O_1)
    assert (prev[1, 5, 5, 0], cur[1, 5, 5, 0]) == (10, 11)
    assert past[1, 0, 1] == 0 and past[1, 1, 1] == 1
    # j = 3: O_2, O_3 with actions 2 and 3 (1-based), then actions 4, 5 → O_4, O_5
    assert (prev[2, 5, 5, 0], cur[2, 5, 5, 0]) == (22, 23)
    assert past[2, :, 1].tolist() == [2, 3] and acts[2, :, 1].tolist() == [4, 5]
    assert targets[2, :, 5, 5, 0].tolist() == [24, 25]


def test_mirroring_flips_frames_and_the_y_axis_of_actions() -> None:
    ep = _episodes()
    w = WindowSampler(ep, 2, seed=0, mirror=True).sample(64)
    flipped = w.cur[:, 0, 5, -1] > 0.5  # the stripe moved to the right edge
    assert 0 < int(flipped.sum()) < 64
    plain = WindowSampler(ep, 2, seed=0, mirror=False).sample(64)
    assert torch.allclose(
        w.actions[flipped], plain.actions[flipped] * torch.from_numpy(MIRROR_ACTION)
    )
    assert torch.allclose(w.actions[~flipped], plain.actions[~flipped])


def test_lr_schedule_warms_up_then_decays_to_the_floor() -> None:
    assert train.lr_factor(0, 0.0, 10, 0.01) == pytest.approx(0.1)
    assert train.lr_factor(9, 0.0, 10, 0.01) == pytest.approx(1.0)
    assert train.lr_factor(50, 0.5, 10, 0.01) == pytest.approx(0.505)
    assert train.lr_factor(99, 1.0, 10, 0.01) == pytest.approx(0.01)
    # the wall-time budget moves the schedule when it runs out before the steps do
    assert train.progress(10, 100, 30.0, 1.0) == pytest.approx(0.5)
    assert train.progress(80, 100, 30.0, 1.0) == pytest.approx(0.8)


def _write_shard(path: Path, ep: Episodes) -> None:
    np.savez_compressed(
        path,
        frames=ep.frames,
        actions=ep.actions,
        ee=ep.ee,
        K=ep.K,
        world_T_cam=ep.world_T_cam,
        task=ep.task,
        seed=ep.seed,
        policy=ep.policy,
    )


def test_train_command_learns_resumes_and_exports(tmp_path: Path) -> None:
    """A moving square whose shift is the action: a few steps must lower the loss."""
    rng = np.random.default_rng(0)
    e, steps, size = 8, 6, 32
    frames = np.zeros((e, steps + 1, size, size, 3), np.uint8)
    actions = np.zeros((e, steps, 7), np.float32)
    for i in range(e):
        x = 8
        for k in range(steps + 1):
            frames[i, k, 12:20, x : x + 6] = (230, 40, 230)
            if k < steps:
                dx = int(rng.integers(-2, 3))
                actions[i, k, 1] = dx * 0.01
                x = int(np.clip(x + dx, 0, size - 6))
    ep = _episodes(e, steps, size)
    ep.frames, ep.actions = frames, actions
    (tmp_path / "data").mkdir()
    _write_shard(tmp_path / "data" / "shard.npz", ep)
    assert len(load_episodes(tmp_path / "data")) == e

    ck, out = tmp_path / "run" / "ck.ckpt", tmp_path / "w.pt"
    common = [
        "--data",
        str(tmp_path / "data"),
        "--checkpoint",
        str(ck),
        "--config",
        "tiny",
        "--batch",
        "4",
        "--rollout",
        "1",
        "--threads",
        "1",
        "--warmup",
        "2",
        "--lr",
        "3e-3",
    ]
    torch.manual_seed(0)
    fresh = DMVFNAct(CONFIGS["tiny"]).eval()
    train.main([*common, "--steps", "3", "--save-every", "2"])
    assert checkpoint.load_state(ck)["step"] == 3
    train.main([*common, "--steps", "60", "--resume", "--export", str(out), "--log-every", "10"])
    state = checkpoint.load_state(ck)
    assert state["step"] == 60 and "optimizer" in state
    rows = [json.loads(line) for line in ck.with_suffix(".log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [10, 20, 30, 40, 50, 60]
    model, meta = checkpoint.load_model(out)
    assert meta["training"]["steps"] == 60 and meta["config"]["name"] == "tiny"
    # the trained model predicts the moved square better than the untrained one
    w = WindowSampler(load_episodes(tmp_path / "data"), 1, seed=123, mirror=False).sample(32)

    def error(m: DMVFNAct) -> float:
        cond = m.condition(w.past[:, 0], w.past[:, 1], w.actions[:, 0])
        pred = m.infer(w.prev, w.cur, cond, m.routes(w.prev, w.cur, cond, "routed"))
        return float(lap_loss(pred, w.targets[:, 0]))

    assert error(model) < 0.95 * error(fresh)
    assert "optimizer" not in checkpoint.load_state(out)  # the shipped file is slim
