"""Episode collection from the sim core, and the evaluation metrics (PSNR, SSIM, sensitivity)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from services.predictor import collect, evaluate
from services.predictor.data import load_episodes


def test_explore_episode_moves_the_end_effector_as_commanded() -> None:
    ep = collect.record_episode("push_button", 0, "explore", 6, (32, 32))
    assert ep["frames"].shape == (7, 32, 32, 3) and ep["frames"].dtype == np.uint8
    assert ep["actions"].shape == (6, 7) and ep["ee"].shape == (7, 3)
    assert np.linalg.norm(ep["actions"][:, :3], axis=1).max() <= collect.MAX_STEP_M + 1e-6
    moved = np.diff(ep["ee"], axis=0)
    corr = np.corrcoef(moved.ravel(), ep["actions"][:, :3].ravel())[0, 1]
    assert corr > 0.9
    assert np.abs(np.diff(ep["frames"].astype(int), axis=0)).sum() > 0  # the images change


def test_shards_are_written_whole_and_skipped_on_rerun(tmp_path: Path) -> None:
    path = tmp_path / "push_button_s00003-00003.npz"
    assert collect._job((path, "push_button", [3], 2, (32, 32))) == (path.name, 3)
    ep = load_episodes(tmp_path)
    assert len(ep) == 3 and sorted(ep.policy.tolist()) == sorted(collect.POLICIES)
    assert set(ep.seed.tolist()) == {3} and ep.frames.shape[1:] == (3, 32, 32, 3)
    mtime = path.stat().st_mtime_ns
    assert collect._job((path, "push_button", [3], 2, (32, 32))) == (path.name, 0)
    assert path.stat().st_mtime_ns == mtime
    assert collect.parse_range("1000:1003") == [1000, 1001, 1002] and collect.parse_range("7") == [
        7
    ]


def test_psnr_and_ssim_known_values() -> None:
    x = torch.rand(2, 3, 32, 32)
    assert torch.allclose(evaluate.psnr(x, x.clamp(0, 1) * 0 + x), torch.full((2,), 100.0))
    y = (x + 0.1).clamp(0, 1)
    mse = (x - y).pow(2).mean((1, 2, 3))
    assert torch.allclose(evaluate.psnr(x, y), -10 * torch.log10(mse), atol=1e-4)
    assert torch.allclose(evaluate.ssim(x, x), torch.ones(2), atol=1e-5)
    noisy = evaluate.ssim((x + 0.2 * torch.randn_like(x)).clamp(0, 1), x)
    assert torch.all(noisy < 0.9) and torch.all(evaluate.ssim(y, x) > noisy)


def test_gripper_centroid_segments_the_fiducial_colour() -> None:
    frames = np.full((2, 16, 16, 3), 120, np.uint8)
    frames[0, 4:6, 10:14] = (230, 40, 230)
    frames[1, 0:2, 0:2] = (200, 60, 210)  # blended a little, still the fiducial
    c = evaluate.gripper_centroid(frames)
    assert c[0].tolist() == [11.5, 4.5] and c[1].tolist() == [0.5, 0.5]
    assert np.isnan(evaluate.gripper_centroid(np.zeros((16, 16, 3), np.uint8))).all()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_sensitivity_metric_on_the_sims_own_rollouts() -> None:
    """The oracle (the sim) must score high: checks projection and segmentation together."""
    scenes = evaluate.sensitivity_scenes(["push_button"], [2000], n=8, horizon=3, warmup=2, size=64)
    s = scenes[0]
    assert s["history"].shape == (2, 64, 64, 3) and s["oracle"].shape == (8, 3, 64, 64, 3)
    from services.predictor.model import ModelConfig
    from tests.predictor.conftest import randomised

    model = randomised(ModelConfig(name="t", widths=(8,) * 9, image_size=(64, 64)))
    result = evaluate.action_sensitivity(model, scenes, "routed")
    assert result["corr_commanded_vs_oracle"] > 0.8
    assert result["candidates"] == 8 and result["gripper_found_fraction"] > 0
