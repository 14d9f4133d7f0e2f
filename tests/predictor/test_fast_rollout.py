"""The serving rollout computes the reference rollout's function: shipped weights, sim frames.

An evaluation is run with the reference implementation, so the fast one must give the same
frames (float rounding only) on what the planner sends: the shipped checkpoint, frames rendered
by the sim on dev seeds, N = 64 candidates of T = 5 from the planner's conditional sampling.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from services.common.seeds import split_seeds
from services.planner import conditional_sampling as cs
from services.planner.settings import PlannerSettings
from services.predictor import checkpoint, collect, kernels
from services.predictor.engine import Engine, to_uint8_nhwc
from services.predictor.fast_rollout import FastRollout, phase_weights
from services.predictor.model import DMVFNAct
from tests.predictor.conftest import randomised

TOL = 1e-4  # on [0, 1] frames; measured ≈ 2e-6


@pytest.fixture(scope="module")
def shipped() -> DMVFNAct:
    return checkpoint.load_model(checkpoint.DEFAULT_WEIGHTS)[0]


def _planner_candidates(n: int, t: int, seed: int) -> torch.Tensor:
    """N×T candidates as the planner samples them (Eqs. 1-3) around a VLM direction."""
    s = PlannerSettings(num_samples=n, horizon=t)
    cfg = cs.SamplingConfig(
        num_samples=n, horizon=t, sigma=(s.sigma_m,) * 3 + (s.sigma_r,) * 3,
        max_step_m=s.max_step_m, max_rot_rad=s.max_rot_rad,
    )  # fmt: skip
    direction = torch.tensor([1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0])
    mu = cs.blend_mean(cs.mu_vlm(direction, s.w_m, s.w_r), None, 0.5, 0.5)
    return cs.sample_sequences(mu, cfg, torch.Generator().manual_seed(seed))


@pytest.fixture(scope="module")
def sim_states() -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """(history frames [2,3,64,64], past actions [2,7], candidates [64,5,7]) on dev seeds."""
    states = []
    seeds = split_seeds("dev", 2, offset=3000)
    for task, seed in zip(("push_button", "put_in_bowl"), seeds, strict=True):
        ep = collect.record_episode(task, seed, "mixed", 6, (64, 64))
        frames = torch.from_numpy(ep["frames"][4:6]).permute(0, 3, 1, 2).float() / 255.0
        past = torch.from_numpy(ep["actions"][3:5]).float()
        states.append((frames, past, _planner_candidates(64, 5, seed)))
    return states


@pytest.mark.parametrize("compiled", [True, False], ids=["kernel", "pytorch"])
def test_fast_rollout_equals_reference_on_shipped_weights_and_sim_frames(
    shipped: DMVFNAct, sim_states: list, compiled: bool
) -> None:
    fast = FastRollout(shipped, compiled=compiled)
    if compiled and fast.kernel is None:
        pytest.skip("no C++ toolchain: the kernel could not be built")
    for frames, past, actions in sim_states:
        ref = shipped.rollout(frames, past, actions)
        out = fast.rollout(frames, past, actions)
        assert out.shape == ref.shape == (64, 5, 3, 64, 64)
        assert (out - ref).abs().max() < TOL
        # the frames do differ between candidates: the comparison is not of copies of O_t
        assert (ref[:, -1] - ref[:1, -1]).abs().amax((1, 2, 3)).max() > 0.05
        # several sub-batches (sorted by route, scattered back) give the same frames
        assert (fast.rollout(frames, past, actions, chunk=24) - ref).abs().max() < TOL


def _diverse_routes(model: DMVFNAct) -> DMVFNAct:
    """Routing from the actions alone, random per block: samples take different routes."""
    with torch.no_grad():
        model.routing.head.weight.zero_()
        model.routing.head.weight[:, 32:] = (
            torch.randn(9, 21, generator=torch.Generator().manual_seed(1)) * 2
        )
        model.routing.head.bias.zero_()
    return model


@pytest.mark.parametrize("compiled", [True, False], ids=["kernel", "pytorch"])
@pytest.mark.parametrize("mode", ["routed", "dense"])
def test_fast_rollout_equals_reference_with_per_sample_routes(compiled: bool, mode: str) -> None:
    model = _diverse_routes(randomised())
    g = torch.Generator().manual_seed(7)
    frames = torch.rand(2, 3, 32, 32, generator=g)
    past = torch.randn(2, 7, generator=g) * 0.02
    actions = torch.randn(9, 3, 7, generator=g) * 0.03
    cond = model.condition(past[:1].expand(9, -1), past[1:].expand(9, -1), actions[:, 0])
    routes = model.routes(frames[:1].expand(9, -1, -1, -1), frames[1:].expand(9, -1, -1, -1),
                          cond, "routed")  # fmt: skip
    assert routes is not None and len({tuple(r) for r in routes.tolist()}) > 4
    assert 0 < int(routes[:, 1].sum()) < 9  # a block that runs on some samples only
    fast = FastRollout(model, compiled=compiled)
    for chunk in (64, 4):
        ref = model.rollout(frames, past, actions, mode, chunk)
        out = fast.rollout(frames, past, actions, mode, chunk)
        assert (out - ref).abs().max() < TOL, chunk


def test_phase_weights_compute_the_transposed_conv() -> None:
    torch.manual_seed(0)
    deconv = torch.nn.ConvTranspose2d(12, 5, 4, 2, 1)
    x = torch.randn(2, 12, 9, 7)
    w2, b2 = phase_weights(deconv)
    u = F.conv2d(x, w2, b2, padding=1)  # [2, 20, 10, 8]: phase (a, b) of channel o at (2a+b)·5+o
    out = torch.empty(2, 5, 18, 14)
    for a in (0, 1):
        for b in (0, 1):
            c = (a * 2 + b) * 5
            out[:, :, a::2, b::2] = u[:, c : c + 5, a : a + 9, b : b + 7]
    torch.testing.assert_close(out, deconv(x), atol=1e-5, rtol=1e-5)


def test_engine_serves_the_same_frames_with_either_rollout(shipped: DMVFNAct, sim_states) -> None:
    frames, past, actions = sim_states[0]
    history = (frames.permute(0, 2, 3, 1) * 255).round().to(torch.uint8).numpy()
    args = (history, past.numpy(), actions.numpy())
    path = checkpoint.DEFAULT_WEIGHTS
    fast, ref = Engine.load(path, threads=1), Engine.load(path, threads=1, rollout="reference")
    a, b = fast.predict(*args), ref.predict(*args)
    assert a.shape == (64, 5, 64, 64, 3) and a.dtype == np.uint8
    # rounding to uint8: a value within 2e-6 of a .5 boundary may land one step apart
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 1
    assert np.mean(a != b) < 1e-4
    assert fast.info()["rollout"] == "fast" and ref.info()["rollout"] == "reference"
    with pytest.raises(ValueError, match="rollout must be one of"):
        Engine.load(path, rollout="quick")


def test_without_a_compiler_the_fast_rollout_falls_back_to_pytorch(monkeypatch) -> None:
    import torch.utils.cpp_extension as ext

    def fail(*_a: object, **_k: object) -> None:
        raise RuntimeError("Error building extension: no C++ compiler")

    monkeypatch.setattr(ext, "load", fail)
    kernels.module.cache_clear()
    try:
        fast = FastRollout(randomised())
        assert fast.kernel is None
        frames, actions = torch.rand(2, 3, 32, 32), torch.randn(3, 2, 7) * 0.03
        ref = fast.model.rollout(frames, torch.zeros(2, 7), actions)
        assert (fast.rollout(frames, torch.zeros(2, 7), actions) - ref).abs().max() < TOL
    finally:
        kernels.module.cache_clear()


def test_a_build_lock_left_by_a_killed_build_is_removed(tmp_path) -> None:
    import os
    import time

    lock = tmp_path / "lock"
    lock.touch()
    assert not kernels.clear_stale_lock(tmp_path)  # a build in progress: left alone
    assert lock.exists()
    old = time.time() - kernels.STALE_LOCK_S - 1
    os.utime(lock, (old, old))
    assert kernels.clear_stale_lock(tmp_path) and not lock.exists()
    assert not kernels.clear_stale_lock(tmp_path)  # nothing there: nothing to do


def test_kernel_refuses_a_state_of_the_wrong_layout() -> None:
    module = kernels.module()
    if module is None:
        pytest.skip("no C++ toolchain: the kernel could not be built")
    base, norm = torch.zeros(32, 32, 4), torch.ones(4)
    x = torch.zeros(2, 17, 32, 32)  # NCHW, not channels-last
    u = torch.zeros(2, 20, 17, 17).contiguous(memory_format=torch.channels_last)
    with pytest.raises(RuntimeError, match="channels-last"):
        module.block_update(x, u, base, norm)


def test_uint8_answer_rounds_like_torch() -> None:
    video = torch.rand(3, 2, 3, 8, 8, generator=torch.Generator().manual_seed(2))
    video[0, 0, 0, 0, :6] = torch.tensor([0.5, 1.5, 2.5, 254.5, -3.0, 300.0]) / 255.0
    expected = (video.permute(0, 1, 3, 4, 2) * 255.0).round().clamp(0, 255).to(torch.uint8)
    out = to_uint8_nhwc(video)
    assert out.shape == (3, 2, 8, 8, 3) and torch.equal(out, expected)
    strided = video.transpose(3, 4).contiguous().transpose(3, 4)  # same values, not contiguous
    assert not strided.is_contiguous() and torch.equal(to_uint8_nhwc(strided), expected)


def test_candidate_shards_serve_the_frames_of_one_process(sim_states) -> None:
    """Shipped weights, sim frames, the planner's 64×5 candidates: two shard workers answer with
    the frames the in-process engine gives (each candidate's rollout depends only on the history
    and its own actions; a smaller batch may pick another convolution algorithm, so a value
    within float rounding of a .5 boundary may land one uint8 step apart)."""
    frames, past, actions = sim_states[1]
    history = (frames.permute(0, 2, 3, 1) * 255).round().to(torch.uint8).numpy()
    path = checkpoint.DEFAULT_WEIGHTS
    one, two = Engine.load(path, threads=1), Engine.load(path, threads=2, shards=2)
    try:
        for n in (64, 5):  # 32 + 32, then an uneven split (3 + 2)
            args = (history, past.numpy(), actions[:n].numpy())
            a, b = two.predict(*args), one.predict(*args)
            assert a.shape == b.shape == (n, 5, 64, 64, 3)
            assert np.abs(a.astype(int) - b.astype(int)).max() <= 1 and np.mean(a != b) < 1e-4
        assert two.info()["shards"] == 2 and one.info()["shards"] == 1
    finally:
        two.close()
