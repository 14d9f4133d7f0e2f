"""DMVFN-Act: block routing per sample, skipping really skips, Eq. 5-7 wiring."""

from __future__ import annotations

import torch
from torch import Tensor

from services.predictor.model import (
    CONFIGS,
    DMVFNAct,
    ModelConfig,
    parameter_count,
    up_conv,
    warp_pair,
)
from tests.predictor.conftest import SMALL, randomised


def _inputs(b: int, seed: int = 0, size: int = 32) -> tuple[Tensor, Tensor, Tensor]:
    g = torch.Generator().manual_seed(seed)
    img0 = torch.rand(b, 3, size, size, generator=g)
    img1 = torch.rand(b, 3, size, size, generator=g)
    cond = torch.randn(b, 21, generator=g)
    return img0, img1, cond


def _forced_routes(model: DMVFNAct, pattern: Tensor) -> None:
    """Make the routing head ignore its input and pick ``pattern`` [9] for every sample."""
    with torch.no_grad():
        model.routing.head.weight.zero_()
        model.routing.head.bias.copy_(torch.where(pattern, 10.0, -10.0))


def test_dense_inference_equals_training_forward_with_all_gates_open() -> None:
    model = randomised()
    img0, img1, cond = _inputs(3)
    with torch.no_grad():
        train_out = model.forward_train(img0, img1, cond, gates=torch.ones(3, 9))[-1]
    assert torch.allclose(model.infer(img0, img1, cond, None), train_out, atol=1e-5)


def test_routed_inference_equals_gated_training_forward() -> None:
    model = randomised()
    img0, img1, cond = _inputs(4)
    active = torch.tensor(
        [[1, 0, 1, 0, 1, 0, 1, 0, 1], [0, 1, 1, 1, 0, 0, 0, 1, 1], [1] * 9, [0] * 9],
        dtype=torch.bool,
    )
    with torch.no_grad():
        gated = model.forward_train(img0, img1, cond, gates=active.float())[-1]
    assert torch.allclose(model.infer(img0, img1, cond, active), gated, atol=1e-5)
    # no block at all: zero flow and the initial blend, i.e. (almost) a copy of O_t
    assert (model.infer(img0[3:], img1[3:], cond[3:], active[3:]) - img1[3:]).abs().max() < 0.03


def test_each_block_runs_only_on_the_samples_that_select_it() -> None:
    model = randomised()
    img0, img1, cond = _inputs(5)
    active = torch.rand(5, 9, generator=torch.Generator().manual_seed(3)) > 0.5
    seen: list[int] = []
    hooks = [
        b.register_forward_hook(lambda mod, args, out: seen.append(int(args[0].shape[0])))
        for b in model.blocks
    ]
    model.infer(img0, img1, cond, active)
    for h in hooks:
        h.remove()
    expected = [int(n) for n in active.sum(0) if n > 0]
    assert seen == expected  # skipped samples never enter a block
    assert sum(seen) == int(active.sum())


def test_routing_is_per_sample_and_deterministic() -> None:
    model = randomised()
    img0, img1, cond = _inputs(6, seed=4)
    routes = model.routes(img0, img1, cond, "routed")
    assert routes is not None and routes.shape == (6, 9) and routes.dtype == torch.bool
    assert torch.equal(routes, model.routes(img0, img1, cond, "routed"))
    # the batch-element-0 bug would give every sample the route of sample 0
    _forced_routes(model, torch.tensor([True] * 4 + [False] * 5))
    solo = [
        model.rollout(
            img0[i : i + 1].expand(2, -1, -1, -1).clone(), torch.zeros(2, 7), torch.zeros(1, 1, 7)
        )[0, 0]
        for i in range(2)
    ]
    assert not torch.allclose(solo[0], solo[1])
    # a sample's prediction does not depend on which other samples share the batch
    full = model.infer(img0, img1, cond, model.routes(img0, img1, cond, "routed"))
    for i in range(6):
        one = model.infer(
            img0[i : i + 1],
            img1[i : i + 1],
            cond[i : i + 1],
            model.routes(img0[i : i + 1], img1[i : i + 1], cond[i : i + 1], "routed"),
        )
        assert torch.allclose(full[i], one[0], atol=1e-5)


def test_routes_differ_between_samples_when_the_head_says_so() -> None:
    model = randomised()
    img0, img1, cond = _inputs(2)
    with torch.no_grad():
        model.routing.head.weight.zero_()
        model.routing.head.weight[:, 32] = torch.linspace(-20, 20, 9)  # reads cond[0]
        model.routing.head.bias.zero_()
    cond[0, 0], cond[1, 0] = 1.0, -1.0
    routes = model.routes(img0, img1, cond, "routed")
    assert routes is not None and not torch.equal(routes[0], routes[1])


def test_rollout_feeds_its_predictions_back_in_eq7_order() -> None:
    model = randomised()
    frames = torch.rand(2, 3, 32, 32, generator=torch.Generator().manual_seed(5))
    past = torch.randn(2, 7) * 0.02
    actions = torch.randn(3, 4, 7) * 0.02
    video = model.rollout(frames, past, actions, "routed", chunk=2)
    assert video.shape == (3, 4, 3, 32, 32)
    for n in range(3):
        img0, img1, a_prev, a_cur = frames[0:1], frames[1:2], past[0:1], past[1:2]
        for t in range(4):
            a_next = actions[n : n + 1, t]
            cond = model.condition(a_prev, a_cur, a_next)
            pred = model.infer(img0, img1, cond, model.routes(img0, img1, cond, "routed"))
            assert torch.allclose(video[n, t], pred[0], atol=1e-5), (n, t)
            img0, img1, a_prev, a_cur = img1, pred, a_cur, a_next


def test_chunking_and_route_sorting_do_not_change_the_result() -> None:
    model = randomised()
    frames = torch.rand(2, 3, 32, 32)
    actions = torch.randn(7, 3, 7) * 0.03
    a = model.rollout(frames, torch.zeros(2, 7), actions, "routed", chunk=3)
    b = model.rollout(frames, torch.zeros(2, 7), actions, "routed", chunk=64)
    assert torch.allclose(a, b, atol=1e-5)
    dense = model.rollout(frames, torch.zeros(2, 7), actions, "dense", chunk=2)
    assert dense.shape == a.shape and torch.all((dense >= 0) & (dense <= 1))


def test_candidate_actions_change_the_prediction() -> None:
    """Eq. 5: the next action enters every block, so two candidates give two futures."""
    model = randomised()
    frames = torch.rand(2, 3, 32, 32)
    actions = torch.zeros(2, 1, 7)
    actions[1, 0, :3] = torch.tensor([0.05, -0.05, 0.0])
    video = model.rollout(frames, torch.zeros(2, 7), actions, "dense")
    assert (video[0] - video[1]).abs().mean() > 1e-3


def test_untrained_model_starts_at_the_copy_last_frame_baseline() -> None:
    torch.manual_seed(0)
    model = DMVFNAct(SMALL).eval()
    img0, img1, cond = _inputs(2)
    out = model.infer(img0, img1, cond, None)
    assert (out - img1).abs().mean() < 0.05 < (out - img0).abs().mean()


def test_configs_and_parameter_counts() -> None:
    ref = DMVFNAct(CONFIGS["reference"])
    lean = DMVFNAct(CONFIGS["lean"])
    assert 3.4e6 < parameter_count(ref) < 3.7e6  # the DMVFN widths: ~3.56 M
    assert parameter_count(lean) < parameter_count(ref) / 4
    cfg = ModelConfig.from_dict(CONFIGS["lean"].to_dict())
    assert cfg == CONFIGS["lean"]


def test_sub_pixel_conv_equals_the_transposed_conv_it_replaces() -> None:
    torch.manual_seed(0)
    deconv = torch.nn.ConvTranspose2d(12, 5, 4, 2, 1)
    x = torch.randn(2, 12, 9, 7)
    out = up_conv(x, deconv)
    assert out.shape == (2, 5, 18, 14)
    torch.testing.assert_close(out, deconv(x), atol=1e-5, rtol=1e-5)
    # gradients reach the transposed conv's parameters, so training uses the same path
    out.sum().backward()
    assert deconv.weight.grad is not None and deconv.weight.grad.abs().sum() > 0


def test_warp_moves_each_frame_by_its_own_flow() -> None:
    img = torch.zeros(1, 3, 16, 16)
    img[..., 5, 7] = 1.0  # one bright pixel at (x=7, y=5)
    flow = torch.zeros(1, 4, 16, 16)
    flow[:, 0] = 2.0  # frame 0 sampled 2 px to the right: the dot appears at x=5
    flow[:, 3] = -1.0  # frame 1 sampled 1 px up: the dot appears at y=6
    out = warp_pair(img, img, flow)
    assert out.shape == (1, 6, 16, 16)
    assert out[0, 0].argmax().item() == 5 * 16 + 5
    assert out[0, 3].argmax().item() == 6 * 16 + 7
