"""The lightweight visual tracker VT of paper Eq. 11, batched over all N×T predicted frames.

The paper uses SiamRPN, a trained network we cannot download. Two trackers, chosen by name
(``TRACKERS``), both initialised by the boxes φC found on O_t and both vectorised over every
predicted frame at once (no Python loop over frames):

* ``colour`` (default; a few ms per box for N·T = 320 frames of 64²): the object's flat colour — the
  scene vocabulary's colour for its label, the gripper's magenta fiducial above all, else the
  median colour of the box centre on O_t — is back-projected into every frame and the box follows
  the shift of the colour-weighted centroid (one mean-shift step, as in CamShift);
* ``ncc``: normalised cross-correlation of the box's template from O_t (one FFT product over the
  N·T frames per box), plus the colour prior; for textured objects.

Frames of one rollout are not tracked one after another: the search at step τ is limited to a
disc around the box's position on O_t whose radius grows with τ (``window_px +
max_px_per_step·τ``), which bounds the motion the same way and keeps everything one tensor op.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F

Colour = tuple[float, float, float]
COLOUR_SIGMA = 40.0  # RGB distance at which a pixel counts ~60 % as the object's colour
COLOUR_FLOOR = 0.3  # closeness below this is background
MIN_MASS_FRACTION = 0.25  # less colour mass than this (of O_t's) = lost: the box stays put
MIN_TEMPLATE_PX = 3
TIE_BREAK = 1e-3  # per pixel of displacement: equal scores keep the box where it was


@dataclass(frozen=True)
class TrackerConfig:
    method: Literal["colour", "ncc"] = "colour"
    window_px: float = 4.0
    max_px_per_step: float = 6.0
    colour_weight: float = 0.5
    max_template_px: int = 12
    stride: int = 1  # colour tracker: use every stride-th pixel (4× less work at 2)
    hold: tuple[int, ...] = ()  # boxes kept where last seen once lost (the rest go back to O_t's)


def box_colours(
    first: torch.Tensor, boxes: torch.Tensor, known: list[Colour | None]
) -> torch.Tensor:
    """[K, 3] colour (0-255) per box: the known one, else the median of the box's central half."""
    h, w, _ = first.shape
    out = torch.empty((boxes.shape[0], 3))
    for i, (box, rgb) in enumerate(zip(boxes.tolist(), known, strict=True)):
        if rgb is not None:
            out[i] = torch.tensor(rgb)
            continue
        cu, cv = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        hu, hv = max((box[2] - box[0]) / 4, 1.0), max((box[3] - box[1]) / 4, 1.0)
        u0, u1 = int(max(0, round(cu - hu))), int(min(w, round(cu + hu) + 1))
        v0, v1 = int(max(0, round(cv - hv))), int(min(h, round(cv + hv) + 1))
        patch = first[v0 : max(v1, v0 + 1), u0 : max(u1, u0 + 1)].reshape(-1, 3).to(torch.float32)
        out[i] = patch.median(dim=0).values
    return out


def _closeness(pixels: torch.Tensor, rgb: torch.Tensor) -> torch.Tensor:
    """[..., 3] pixels and [K, 3] colours, both 0-255 → [..., K] colour weight in [0, 1]."""
    x = pixels.to(torch.float32) / COLOUR_SIGMA
    c = rgb.to(torch.float32) / COLOUR_SIGMA
    d2 = x.pow(2).sum(dim=-1, keepdim=True) - 2.0 * (x @ c.T) + c.pow(2).sum(dim=-1)
    m = torch.exp(d2.mul_(-0.5))
    return m.sub_(COLOUR_FLOOR).div_(1 - COLOUR_FLOOR).clamp_(min=0.0)


_BITS = 5  # colour look-up table: 32 levels per channel, bins of 8 (≪ COLOUR_SIGMA)
_q = torch.arange(1 << (3 * _BITS))
_BIN_CENTRES = torch.stack([(_q >> (2 * _BITS)) & 31, (_q >> _BITS) & 31, _q & 31], dim=-1).to(
    torch.float32
) * (1 << (8 - _BITS)) + (1 << (7 - _BITS))


def colour_mass(pixels: torch.Tensor, rgb: torch.Tensor) -> torch.Tensor:
    """uint8 [..., 3] → [..., K] colour weights through a per-call look-up table (5× faster)."""
    lut = _closeness(_BIN_CENTRES, rgb)  # [32768, K]
    q = (pixels >> (8 - _BITS)).to(torch.int32)
    idx = (q[..., 0] << (2 * _BITS)) | (q[..., 1] << _BITS) | q[..., 2]
    return lut.index_select(0, idx.reshape(-1)).view(*pixels.shape[:-1], rgb.shape[0])


def track_colour(
    first: torch.Tensor,
    frames: torch.Tensor,
    boxes: torch.Tensor,
    colours: list[Colour | None] | None = None,
    cfg: TrackerConfig | None = None,
) -> torch.Tensor:
    """Colour back-projection + windowed centroid: boxes [K, 4] on O_t → [K, N, T, 4]."""
    cfg = cfg or TrackerConfig()
    n, t, h, w, _ = frames.shape
    k = boxes.shape[0]
    rgb = box_colours(first, boxes, colours or [None] * k)
    b = boxes.to(torch.float32)
    st = max(1, cfg.stride)
    first, frames = first[::st, ::st], frames[:, :, ::st, ::st]
    hs, ws = first.shape[:2]
    vv, uu = torch.meshgrid(
        torch.arange(0, h, st, dtype=torch.float32),
        torch.arange(0, w, st, dtype=torch.float32),
        indexing="ij",
    )
    uv = torch.stack([uu.reshape(-1), vv.reshape(-1)], dim=1)  # [HW, 2]
    # centroid of the colour inside each box on O_t (the reference the shifts are measured from)
    inbox = (uv[:, None, :] >= b[None, :, :2] - 1) & (uv[:, None, :] <= b[None, :, 2:] + 1)
    m0 = colour_mass(first.reshape(-1, 3), rgb) * inbox.all(dim=-1)  # [HW, K]
    mass0 = m0.sum(dim=0)  # [K]
    c0 = (m0.T @ uv) / mass0.clamp(min=1e-6)[:, None]  # [K, 2]
    # search discs [T, HW, K]: motion bound + the object's own half extent
    half = torch.maximum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]) / 2.0
    radius = cfg.window_px + cfg.max_px_per_step * torch.arange(1, t + 1, dtype=torch.float32)
    dist = torch.cdist(uv, c0)  # [HW, K]
    disc = dist[None] <= (radius[:, None] + half[None, :])[:, None, :]
    m = colour_mass(frames.reshape(n, t, hs * ws, 3), rgb).mul_(disc)  # [N, T, HW, K]
    mass = m.sum(dim=2)  # [N, T, K]
    c = (m.transpose(2, 3) @ uv) / mass.clamp(min=1e-6)[..., None]  # [N, T, K, 2]
    ok = (mass >= MIN_MASS_FRACTION * mass0) & (mass0 > 1e-3)
    d = torch.where(ok[..., None], c - c0, torch.zeros(()))  # [N, T, K, 2]
    if cfg.hold:
        sel = torch.zeros(k, dtype=torch.bool)
        sel[list(cfg.hold)] = True
        d = torch.where(sel[:, None], hold_last_seen(d, ok), d)
    shift = torch.cat([d, d], dim=-1).permute(2, 0, 1, 3)  # [K, N, T, 4]
    return b[:, None, None, :] + shift


def hold_last_seen(shift: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    """Shifts [N, T, K, 2] where the object is lost at τ (``ok`` [N, T, K] false) replaced by
    the shift of the last step it was seen at, O_t's (zero) before it was seen at all.

    An object pushed off the table, dropped behind another or hidden by the fingers is last
    seen where it went, not back where O_t shows it: with ``origin`` the candidate that pushes
    a block over the edge has it tracked at its start, the worst place (docs/planner.md)."""
    steps = torch.arange(shift.shape[1]).view(1, -1, 1).expand_as(ok)
    last = torch.where(ok, steps, torch.full_like(steps, -1)).cummax(dim=1).values
    held = shift.gather(1, last.clamp(min=0)[..., None].expand_as(shift))
    return torch.where((last >= 0)[..., None], held, torch.zeros(()))


def _template_slice(box: torch.Tensor, size: int, limit: int, max_px: int) -> tuple[int, int]:
    """Integer [start, stop) of the pixels a box covers along one axis, clipped and sized."""
    lo, hi = float(box[0]), float(box[1])
    start = max(0, int(torch.ceil(torch.tensor(lo))))
    stop = min(size, int(torch.floor(torch.tensor(hi))) + 1)
    centre = (lo + hi) / 2.0
    want = min(max(stop - start, MIN_TEMPLATE_PX), max_px, limit)
    start = round(centre - (want - 1) / 2.0)
    start = min(max(start, 0), size - want)
    return start, start + want


def _window_sums(integral: torch.Tensor, th: int, tw: int) -> torch.Tensor:
    """Sums over every th×tw window from an integral image [B, H+1, W+1] → [B, H-th+1, W-tw+1]."""
    i = integral
    return i[:, th:, tw:] - i[:, :-th, tw:] - i[:, th:, :-tw] + i[:, :-th, :-tw]


def _integral(x: torch.Tensor) -> torch.Tensor:
    """[B, H, W] → [B, H+1, W+1] with a zero first row and column (float64: no cancellation)."""
    return F.pad(x.to(torch.float64).cumsum(1).cumsum(2), (1, 0, 1, 0))


def track_ncc(
    first: torch.Tensor,
    frames: torch.Tensor,
    boxes: torch.Tensor,
    colours: list[Colour | None] | None = None,
    cfg: TrackerConfig | None = None,
) -> torch.Tensor:
    """Template matching by NCC (+ colour prior): boxes [K, 4] on O_t → [K, N, T, 4].

    The correlation of every frame with a template is one product in the Fourier domain (the
    frames' FFT is shared by all boxes); window means and energies come from integral images.
    A tracked box is the original box translated by the best match of its centre-cropped
    template inside the step's search disc.
    """
    cfg = cfg or TrackerConfig()
    n, t, h, w, _ = frames.shape
    k = boxes.shape[0]
    colours = colours or [None] * k
    batch = frames.reshape(n * t, h, w, 3).permute(0, 3, 1, 2).to(torch.float32) / 255.0
    img0 = first.permute(2, 0, 1).to(torch.float32) / 255.0
    spectrum = torch.fft.rfft2(batch)  # [B, 3, H, W//2+1], shared by every box
    s1_int = _integral(batch.sum(dim=1))
    s2_int = _integral((batch * batch).sum(dim=1))
    known = [(i, c) for i, c in enumerate(colours) if c is not None and cfg.colour_weight > 0]
    colour_int = {}
    if known:
        back = colour_mass(frames.reshape(n * t, h, w, 3), torch.tensor([c for _, c in known]))
        colour_int = {i: _integral(back[..., j]) for j, (i, _) in enumerate(known)}
    out = boxes.to(torch.float32)[:, None, None, :].expand(k, n, t, 4).clone()
    radius = cfg.window_px + cfg.max_px_per_step * torch.arange(1, t + 1, dtype=torch.float32)
    for i in range(k):  # a handful of boxes; every frame of the batch is matched at once
        x0, x1 = _template_slice(boxes[i, [0, 2]], w, w, cfg.max_template_px)
        y0, y1 = _template_slice(boxes[i, [1, 3]], h, h, cfg.max_template_px)
        th, tw = y1 - y0, x1 - x0
        tz = img0[:, y0:y1, x0:x1] - img0[:, y0:y1, x0:x1].mean()
        kernel = torch.fft.rfft2(F.pad(tz, (0, w - tw, 0, h - th)))
        corr = torch.fft.irfft2((spectrum * kernel.conj()).sum(dim=1), s=(h, w))
        num = corr[:, : h - th + 1, : w - tw + 1]  # valid (non-wrapping) positions
        count = float(tz.numel())
        s1 = _window_sums(s1_int, th, tw)
        var = (_window_sums(s2_int, th, tw) - s1 * s1 / count).clamp(min=1e-6).to(torch.float32)
        score = num / (var.sqrt() * tz.norm() + 1e-6)  # NCC in [-1, 1]
        if i in colour_int:
            frac = _window_sums(colour_int[i], th, tw).to(torch.float32) / (th * tw)
            score = score + cfg.colour_weight * frac
        score = score.view(n, t, h - th + 1, w - tw + 1)
        # displacement of every candidate top-left corner from the template's own corner
        dy = torch.arange(h - th + 1, dtype=torch.float32) - y0
        dx = torch.arange(w - tw + 1, dtype=torch.float32) - x0
        dist = torch.sqrt(dy[:, None] ** 2 + dx[None, :] ** 2)  # [H', W']
        inside = dist[None] <= radius[:, None, None]  # [T, H', W']
        score = torch.where(inside[None], score - TIE_BREAK * dist, torch.tensor(-torch.inf))
        best = score.flatten(start_dim=2).argmax(dim=2)  # [N, T]
        shift = torch.stack([dx[best % (w - tw + 1)], dy[best // (w - tw + 1)]], dim=-1)
        out[i] += torch.cat([shift, shift], dim=-1)
    return out


Tracker = Callable[
    [torch.Tensor, torch.Tensor, torch.Tensor, list[Colour | None] | None, TrackerConfig | None],
    torch.Tensor,
]
TRACKERS: dict[str, Tracker] = {"colour": track_colour, "ncc": track_ncc}


def track_boxes(
    first: torch.Tensor,
    frames: torch.Tensor,
    boxes: torch.Tensor,
    colours: list[Colour | None] | None = None,
    cfg: TrackerConfig | None = None,
) -> torch.Tensor:
    """VT(V_t | e_t, s_t, I_t) (Eq. 11): boxes [K, 4] on O_t → tracked boxes [K, N, T, 4].

    ``first`` is O_t [H, W, 3] and ``frames`` the predictions [N, T, H, W, 3], both uint8 at the
    same resolution; ``boxes`` are ``[x1, y1, x2, y2]`` in its pixels; ``colours`` the known flat
    colour (0-255) per box, or ``None`` where unknown. A tracked box is the O_t box translated.
    """
    cfg = cfg or TrackerConfig()
    if boxes.shape[0] == 0:
        n, t = frames.shape[:2]
        return torch.zeros((0, n, t, 4))
    return TRACKERS[cfg.method](first, frames, boxes, colours, cfg)


def centres(boxes: torch.Tensor) -> torch.Tensor:
    """c(·) of Eq. 12: [..., 4] boxes → [..., 2] centres (u, v)."""
    return torch.stack(
        [(boxes[..., 0] + boxes[..., 2]) / 2.0, (boxes[..., 1] + boxes[..., 3]) / 2.0], dim=-1
    )
