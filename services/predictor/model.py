"""DMVFN-Act: DMVFN (dynamic multi-scale voxel flow network) conditioned on actions (paper §3.2).

Nine multi-scale voxel-flow blocks (MVFB) refine two optical flows (one per history frame) and a
blend mask; a routing module picks, per sample, which blocks run. The output frame is
``warp(img0)·σ(m) + warp(img1)·(1−σ(m))`` (voxel flow), so the model moves pixels it has seen
instead of painting new ones — which is why a small network can move the robot arm.

Action conditioning (Eq. 5): the actions ``a_{t-1}, a_t, a^n_{t+1}`` tiled to the image size and
concatenated to the frames. A convolution over a spatially constant map is a per-sample bias, so
each block's input convolutions take the tiled actions as ``Linear(cond)`` added to their output:
the same function as the concatenation (with replicate padding for the action maps) at a fraction
of the cost. Eq. 5 lists the actions beside both frames; the copies are redundant for a linear
layer, so they enter once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from services.common.schemas import ACTION_DIM

COND_DIM = 3 * ACTION_DIM  # a_{t-1}, a_t, a^n_{t+1}  (Eq. 5)
FLOW_CH = 4  # two 2-D flows in pixels, one per history frame
OUT_CH = FLOW_CH + 1  # Δflow and Δmask, the output of a block
BLOCK_CH = 12 + OUT_CH  # block input: img0, img1, warp(img0), warp(img1), flow, mask
WARPED, FLOW, MASK, FLOW_MASK = slice(6, 12), slice(12, 16), slice(16, 17), slice(12, 17)
# The blend starts almost entirely on O_t (σ(−4) ≈ 0.02) with zero flow: an untrained model
# copies the last frame, so training starts from that baseline and only has to learn motion.
MASK_INIT = -4.0


@dataclass(frozen=True)
class ModelConfig:
    """Architecture hyper-parameters (stored in every checkpoint)."""

    name: str = "lean"
    widths: tuple[int, ...] = (64, 64, 64, 32, 32, 32, 24, 24, 24)
    scales: tuple[int, ...] = (4, 4, 4, 2, 2, 2, 1, 1, 1)
    route_budget: float = 4.5  # expected number of active blocks while training (DMVFN)
    route_threshold: float = 0.5  # inference: block i runs where its routing probability > this
    # Actions are divided by these before entering the network (metres, radians, gripper).
    action_scale: tuple[float, ...] = (0.05, 0.05, 0.05, 0.25, 0.25, 0.25, 1.0)  # sim limits
    image_size: tuple[int, int] = (64, 64)  # (H, W) the model was trained at

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> ModelConfig:
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**kw)  # type: ignore[arg-type]


CONFIGS: dict[str, ModelConfig] = {
    # The DMVFN paper's widths (~3.6 M parameters): kept to measure the lean one against.
    "reference": ModelConfig(name="reference", widths=(160, 160, 160, 80, 80, 80, 44, 44, 44)),
    "lean": ModelConfig(),
    "tiny": ModelConfig(name="tiny", widths=(16, 16, 16, 16, 16, 16, 8, 8, 8)),  # for tests
}


def conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1), nn.PReLU(cout))


class ActConv(nn.Module):
    """3×3 conv over ``[x, tile(cond)]`` computed as ``conv(x) + Linear(cond)`` (Eq. 5)."""

    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, stride, 1)
        self.act = nn.Linear(COND_DIM, cout, bias=False)
        self.prelu = nn.PReLU(cout)

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        out: Tensor = self.prelu(self.conv(x) + self.act(cond)[:, :, None, None])
        return out


def _subpixel_taps() -> Tensor:
    """``S[a, d, k]`` = 1 where output phase ``a`` reads input offset ``d−1`` through tap ``k``.

    A ConvTranspose2d(k=4, s=2, p=1) writes output row ``2i+a`` from input rows ``i+d−1`` with
    tap ``k = 2(i−j)+a+1``: phase 0 uses (d=0, k=3), (d=1, k=1); phase 1 uses (d=1, k=2),
    (d=2, k=0).
    """
    taps = torch.zeros(2, 3, 4)
    for a, d, k in ((0, 0, 3), (0, 1, 1), (1, 1, 2), (1, 2, 0)):
        taps[a, d, k] = 1.0
    return taps


_TAPS = _subpixel_taps()


def up_conv(x: Tensor, deconv: nn.ConvTranspose2d) -> Tensor:
    """``deconv(x)`` for a 4×4, stride-2, padding-1 transposed conv, computed exactly as a 3×3
    conv to 4× the channels at the input resolution followed by a pixel shuffle.

    The transposed conv spends most of its time scattering a few output channels at full
    resolution (measured 7 ms of a 21 ms block at N=64); the sub-pixel form is one dense conv.
    """
    w = deconv.weight  # [cin, cout, 4, 4]
    cout = w.shape[1]
    taps = _TAPS.to(w)
    # W'[co, a, b, ci, dy, dx] = Σ_{ky,kx} S[a,dy,ky] · S[b,dx,kx] · W[ci, co, ky, kx]
    w3 = torch.einsum("ayk,bxl,cokl->oabcyx", taps, taps, w).reshape(4 * cout, w.shape[0], 3, 3)
    bias = None if deconv.bias is None else deconv.bias.repeat_interleave(4)
    return F.pixel_shuffle(F.conv2d(x, w3, bias, padding=1), 2)


class MVFB(nn.Module):
    """One multi-scale voxel-flow block: a coarse path at 1/(4·scale) and a full-res path."""

    def __init__(self, width: int, scale: int) -> None:
        super().__init__()
        self.scale = scale
        self.conv0a = ActConv(BLOCK_CH, width // 2, 2)
        self.conv0b = conv(width // 2, width, 2)
        self.convblock = nn.Sequential(conv(width, width), conv(width, width), conv(width, width))
        self.conv_sq = conv(width, width // 4)
        self.conv1 = ActConv(BLOCK_CH, 8, 2)
        self.convblock1 = conv(8, 8)
        self.lastconv = nn.ConvTranspose2d(width // 4 + 8, OUT_CH, 4, 2, 1)
        with torch.no_grad():  # small first updates keep the start near copy-last-frame
            self.lastconv.weight.mul_(0.1)
            self.lastconv.bias.zero_()  # type: ignore[union-attr]  # made with a bias
        # Flow is in pixels: pooling by `scale` must divide it by `scale` too.
        cs = torch.ones(BLOCK_CH)
        cs[FLOW] = 1.0 / scale
        self.register_buffer("coarse_scale", cs.view(1, -1, 1, 1), persistent=False)

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        """``x`` = [img0, img1, warp0, warp1, flow, mask] → Δ[flow, mask] ``[B, 5, H, W]``."""
        s = self.scale
        coarse = x if s == 1 else F.avg_pool2d(x, s) * cast(Tensor, self.coarse_scale)
        f = self.conv0b(self.conv0a(coarse, cond))
        f = self.conv_sq(self.convblock(f) + f)
        f = F.interpolate(f, scale_factor=2 * s, mode="bilinear", align_corners=False)
        g = self.convblock1(self.conv1(x, cond))
        return up_conv(torch.cat((f, g), 1), self.lastconv)


class Routing(nn.Module):
    """Per-sample probabilities of running each block, from the frames and the actions."""

    def __init__(self, n_blocks: int) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(6, 32, 3, 2, 1), nn.ReLU(), nn.Conv2d(32, 32, 3, 2, 1), nn.ReLU()
        )
        self.head = nn.Linear(32 + COND_DIM, n_blocks)

    def forward(self, img0: Tensor, img1: Tensor, cond: Tensor) -> Tensor:
        """Frames ``[B or 1, 3, H, W]`` (one pair for all when shared), ``cond`` ``[B, 21]``."""
        f = self.features(torch.cat((img0, img1), 1)).mean((2, 3))
        return torch.sigmoid(self.head(torch.cat((f.expand(cond.shape[0], -1), cond), 1)))


_base_grid: dict[tuple[int, int, torch.device], tuple[Tensor, Tensor]] = {}


def _make_base_grid(h: int, w: int, device: torch.device) -> tuple[Tensor, Tensor]:
    ys, xs = torch.meshgrid(
        torch.linspace(-1, 1, h, device=device),
        torch.linspace(-1, 1, w, device=device),
        indexing="ij",
    )
    # (x, y) twice: one grid per history frame, filled by one fused multiply-add
    base = torch.stack((xs, ys, xs, ys), -1)
    norm = torch.tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)] * 2, device=device)
    return base, norm


def base_grid(h: int, w: int, device: torch.device) -> tuple[Tensor, Tensor]:
    """(zero-flow grid ``[H, W, 4]``, pixels → grid units ``[4]``), built once per size."""
    key = (h, w, device)
    if key not in _base_grid:
        # a normal tensor even when first built under inference_mode: training reuses it
        with torch.inference_mode(False):
            _base_grid[key] = _make_base_grid(h, w, device)
    return _base_grid[key]


def warp_grid(flow_nhwc: Tensor) -> Tensor:
    """Sampling grids ``[B, H, W, 4]`` (frame 0's xy, frame 1's) from flows in pixels, NHWC."""
    base, norm = base_grid(flow_nhwc.shape[1], flow_nhwc.shape[2], flow_nhwc.device)
    return torch.addcmul(base, flow_nhwc, norm)


def warp_pair(img0: Tensor, img1: Tensor, flow: Tensor) -> Tensor:
    """Backward-warp both history frames: ``out_k(p) = img_k(p + flow_k(p))``.

    ``flow`` ``[B, 4, H, W]`` in pixels (frame 0's xy, then frame 1's) → ``[B, 6, H, W]`` =
    (warp(img0), warp(img1)); bilinear, border padding. The grid is built from a contiguous
    copy of the flow: broadcasting over a strided channel slice is several times slower.
    """
    grid = warp_grid(flow.permute(0, 2, 3, 1).contiguous())
    kw: dict[str, Any] = {"mode": "bilinear", "padding_mode": "border", "align_corners": True}
    w0 = F.grid_sample(img0, grid[..., :2], **kw)
    w1 = F.grid_sample(img1, grid[..., 2:], **kw)
    return torch.cat((w0, w1), 1)


def merge(warped: Tensor, mask: Tensor) -> Tensor:
    """``warp(img0)·σ(m) + warp(img1)·(1−σ(m))``, clamped to [0, 1]."""
    m = torch.sigmoid(mask)
    return (warped[:, 3:] + (warped[:, :3] - warped[:, 3:]) * m).clamp(0, 1)


def initial_flow_mask(img: Tensor) -> Tensor:
    """Zero flows and the initial blend mask, ``[B, 5, H, W]``."""
    fm = img.new_zeros(img.shape[0], OUT_CH, *img.shape[2:])
    fm[:, FLOW_CH:] = MASK_INIT
    return fm


class DMVFNAct(nn.Module):
    """``Ô_{t+1} = DMVFN-Act(O'_{t-1}, O'_t)`` (Eq. 6); frames in [0, 1], NCHW."""

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config or CONFIGS["lean"]
        if len(self.config.widths) != len(self.config.scales):
            raise ValueError("widths and scales must have one entry per block")
        self.blocks = nn.ModuleList(
            MVFB(w, s) for w, s in zip(self.config.widths, self.config.scales, strict=True)
        )
        self.routing = Routing(len(self.blocks))
        self.register_buffer(
            "action_scale", torch.tensor(self.config.action_scale, dtype=torch.float32)
        )

    def condition(self, a_prev: Tensor, a_cur: Tensor, a_next: Tensor) -> Tensor:
        """The three actions of Eq. 5, normalised, as one ``[B, 21]`` vector."""
        s = cast(Tensor, self.action_scale)
        return torch.cat((a_prev / s, a_cur / s, a_next / s), 1)

    def route_probs(self, img0: Tensor, img1: Tensor, cond: Tensor) -> Tensor:
        p = self.routing(img0, img1, cond)
        # DMVFN: normalise so that about `route_budget` blocks are expected to run.
        probs: Tensor = (p / (p.sum(1, keepdim=True) + 1e-6) * self.config.route_budget).clamp(0, 1)
        return probs

    def forward_train(
        self, img0: Tensor, img1: Tensor, cond: Tensor, gates: Tensor | None = None
    ) -> list[Tensor]:
        """All blocks, gated by Bernoulli routing samples (straight-through); every output.

        ``gates`` ``[B, 9]`` overrides the routing (1 = run), e.g. all ones for a dense pass.
        """
        base = torch.cat((img0, img1), 1)
        if gates is None:
            p = self.route_probs(img0, img1, cond)
            gates = p + (torch.bernoulli(p) - p).detach()
        warped, fm = base, initial_flow_mask(img0)
        outs = []
        for i, block in enumerate(self.blocks):
            fm = fm + block(torch.cat((base, warped, fm), 1), cond) * gates[:, i, None, None, None]
            warped = warp_pair(img0, img1, fm[:, :FLOW_CH])
            outs.append(merge(warped, fm[:, FLOW_CH:]))
        return outs

    def _step(self, i: int, x: Tensor, img0: Tensor, img1: Tensor, cond: Tensor) -> None:
        """Block i on the in-place state ``x`` (inference only: no autograd through it)."""
        x[:, FLOW_MASK] += self.blocks[i](x, cond)
        x[:, WARPED] = warp_pair(img0, img1, x[:, FLOW])

    @torch.inference_mode()
    def infer(self, img0: Tensor, img1: Tensor, cond: Tensor, active: Tensor | None) -> Tensor:
        """One predicted frame per sample; ``active`` ``[B, 9]`` bool (None = every block).

        Block i runs only on the samples whose route selects it, so skipped blocks cost nothing.
        """
        x = torch.cat((img0, img1, img0, img1, initial_flow_mask(img0)), 1).contiguous(
            memory_format=torch.channels_last
        )
        for i in range(len(self.blocks)):
            if active is None or bool(active[:, i].all()):
                self._step(i, x, img0, img1, cond)
                continue
            idx = active[:, i].nonzero().squeeze(1)
            if idx.numel() == 0:
                continue
            sub = x.index_select(0, idx)
            pick = [t.index_select(0, idx) for t in (img0, img1, cond)]
            self._step(i, sub, *pick)
            x.index_copy_(0, idx, sub)
        return merge(x[:, WARPED], x[:, MASK])

    @torch.inference_mode()
    def routes(self, img0: Tensor, img1: Tensor, cond: Tensor, mode: str) -> Tensor | None:
        """Which blocks run for each sample under ``mode`` (a key of :data:`ROUTE_MODES`)."""
        return ROUTE_MODES[mode](self, img0, img1, cond)

    @torch.inference_mode()
    def rollout(
        self,
        frames: Tensor,
        past_actions: Tensor,
        actions: Tensor,
        mode: str = "routed",
        chunk: int = 64,
    ) -> Tensor:
        """Eq. 7: N candidate action sequences ``[N, T, 7]`` → videos ``[N, T, 3, H, W]``.

        ``frames`` ``[2, 3, H, W]`` = (O_{t-1}, O_t) and ``past_actions`` ``[2, 7]`` =
        (a_{t-1}, a_t) are shared by all candidates. Each step runs the N candidates as one
        batch, in sub-batches of samples that share a route (sorted by route), so that a
        chunk mostly runs or skips a block as a whole.
        """
        n, t_len, _ = actions.shape
        img0 = frames[0:1].expand(n, -1, -1, -1)
        img1 = frames[1:2].expand(n, -1, -1, -1)
        a_prev = past_actions[0:1].expand(n, -1)
        a_cur = past_actions[1:2].expand(n, -1)
        weights = 2 ** torch.arange(len(self.blocks))
        out = []
        for t in range(t_len):  # autoregressive: step t+1 needs the prediction of step t
            a_next = actions[:, t]
            cond = self.condition(a_prev, a_cur, a_next)
            active = self.routes(img0, img1, cond, mode)
            order = torch.arange(n) if active is None else torch.argsort(active.long() @ weights)
            pred = torch.empty_like(frames[0:1].expand(n, -1, -1, -1))
            for start in range(0, n, chunk):
                idx = order[start : start + chunk]
                sel = None if active is None else active[idx]
                pred[idx] = self.infer(img0[idx], img1[idx], cond[idx], sel)
            out.append(pred)
            img0, img1, a_prev, a_cur = img1, pred, a_cur, a_next
        return torch.stack(out, 1)


def _route_dense(model: DMVFNAct, img0: Tensor, img1: Tensor, cond: Tensor) -> Tensor | None:
    return None


def _route_threshold(model: DMVFNAct, img0: Tensor, img1: Tensor, cond: Tensor) -> Tensor:
    # Deterministic and per sample (never one sample's route for the whole batch).
    return model.route_probs(img0, img1, cond) > model.config.route_threshold


ROUTE_MODES: dict[str, Callable[[DMVFNAct, Tensor, Tensor, Tensor], Tensor | None]] = {
    "dense": _route_dense,
    "routed": _route_threshold,
}


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
