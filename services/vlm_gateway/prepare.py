"""Request preparation: input limits, decoding once, the cache key, 3-D centres of boxes."""

from __future__ import annotations

import base64
import binascii
import hashlib
import json

import numpy as np
import orjson

from services.common import codecs
from services.common.gateway_api import GatewayRequest
from services.common.geometry import Camera, check_camera
from services.common.problems import ProblemError
from services.vlm_gateway.backends.base import Detected, Prepared
from services.vlm_gateway.settings import GatewaySettings

_BINARY_FIELDS = {"image", "goal_image", "depth"}
VISIBLE_SURFACE_OFFSET_M = 0.012
"""Visible surface → body centre, along the ground-plane view direction (measured on the sim's
hand and 4 cm blocks: the uncorrected estimate sat 1.4 cm towards the camera)."""


def _b64(text: str, name: str, max_bytes: int) -> bytes:
    if text.startswith("data:"):
        text = text.partition(",")[2]
    if len(text) * 3 // 4 > max_bytes:
        raise ProblemError(413, f"{name} exceeds the limit of {max_bytes} bytes")
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as e:
        raise ProblemError(422, f"{name}: not valid base64 ({e})") from e


def _png(text: str, name: str, s: GatewaySettings) -> tuple[np.ndarray, bytes]:
    data = _b64(text, name, s.max_image_bytes)
    try:
        w, h = codecs.png_size(data)
    except codecs.CodecError as e:
        raise ProblemError(422, f"{name}: {e}") from e
    if w > s.max_image_side or h > s.max_image_side or w * h > s.max_image_pixels:
        raise ProblemError(
            413,
            f"{name} of {w}×{h} pixels exceeds the limit ({s.max_image_side} per side, "
            f"{s.max_image_pixels} in all)",
        )
    try:
        return codecs.decode_png_bytes(data, channels=3, max_pixels=s.max_image_pixels), data
    except codecs.CodecError as e:
        raise ProblemError(422, f"{name}: {e}") from e


def prepare(endpoint: str, req: GatewayRequest, s: GatewaySettings) -> Prepared:
    """Check limits and decode; 413 for oversize, 422 for what does not decode."""
    texts = [req.instruction, getattr(req, "prompt", "")]
    if any(len(t) > s.max_text_chars for t in texts):
        raise ProblemError(422, f"text longer than the limit of {s.max_text_chars} characters")
    p = Prepared(req=req, endpoint=endpoint)
    if req.image is not None:
        p.image, p.image_png = _png(req.image, "image", s)
    if req.goal_image is not None:
        p.goal, p.goal_png = _png(req.goal_image, "goal_image", s)
    if req.depth is not None:
        if p.image is None:
            raise ProblemError(422, "depth was sent without an image")
        raw = _b64(req.depth, "depth", s.max_image_bytes * 2)
        try:
            depth = codecs.decode_npy(raw, dtype=np.float32, ndim=2)
        except codecs.CodecError as e:
            raise ProblemError(422, f"depth: {e}") from e
        if depth.shape != p.image.shape[:2]:
            raise ProblemError(422, f"depth is {depth.shape}, the image {p.image.shape[:2]}")
        p.depth = depth
    if (req.intrinsics is None) != (req.world_T_cam is None):
        raise ProblemError(422, "intrinsics and world_T_cam go together")
    if req.intrinsics is not None and req.world_T_cam is not None:
        K, pose = np.asarray(req.intrinsics, float), np.asarray(req.world_T_cam, float)
        h, w = p.image.shape[:2] if p.image is not None else (None, None)
        try:
            check_camera(K, pose, w, h)
        except ValueError as e:
            raise ProblemError(422, str(e)) from e
        p.camera = Camera(K, pose)
    for item in req.achieved:
        if isinstance(item, dict):
            p.hints.update(item)
        else:
            p.achieved.append(item)
    return p


def key_parts(p: Prepared, backend: str, fingerprint: str) -> list[bytes | str]:
    """What the cache key hashes: backend, model/prompts/decoding, decoded pixels, the text."""
    fields = p.req.model_dump(mode="json", exclude=_BINARY_FIELDS | {"backend"})
    parts: list[bytes | str] = [p.endpoint, backend, fingerprint]
    for arr in (p.image, p.goal, p.depth):
        if arr is None:
            parts.append(b"-")
        else:
            parts.append(f"{arr.dtype}{arr.shape}")
            parts.append(hashlib.sha256(np.ascontiguousarray(arr).data).digest())
    try:
        parts.append(orjson.dumps(fields, option=orjson.OPT_SORT_KEYS))
    except orjson.JSONEncodeError:  # integers beyond 64 bits, which orjson does not write
        parts.append(json.dumps(fields, sort_keys=True, separators=(",", ":")).encode())
    return parts


def surface_points(det: Detected, depth: np.ndarray, camera: Camera) -> np.ndarray | None:
    """World points (K×3) of a detection's visible surface: its mask's pixels (else the box's
    inner half) with a valid depth."""
    if det.mask is not None:
        vs, us = np.nonzero(det.mask)
    else:
        b = det.box
        cu, cv, hw, hh = (b.x1 + b.x2) / 2, (b.y1 + b.y2) / 2, (b.x2 - b.x1) / 4, (b.y2 - b.y1) / 4
        h, w = depth.shape
        u0, u1 = int(max(0, cu - hw)), int(min(w, cu + hw + 1))
        v0, v1 = int(max(0, cv - hh)), int(min(h, cv + hh + 1))
        vv, uu = np.mgrid[v0:v1, u0:u1]
        vs, us = vv.ravel(), uu.ravel()
    if len(us) == 0:
        return None
    d = depth[vs, us]
    ok = np.isfinite(d) & (d > 0)
    if not ok.any():
        return None
    pts: np.ndarray = camera.unproject(np.stack([us[ok], vs[ok]], -1), d[ok])
    return pts


def centre_3d(
    det: Detected,
    depth: np.ndarray,
    camera: Camera,
    tool: bool = False,
    pts: np.ndarray | None = None,
) -> np.ndarray | None:
    """World centre of a detection from its mask's points (else the box's inner half)."""
    pts = surface_points(det, depth, camera) if pts is None else pts
    if pts is None:
        return None
    # mid-range of robust extremes: the visible surface's density does not bias the centre
    lo, hi = np.percentile(pts, [10, 90], axis=0)
    centre: np.ndarray = (lo + hi) / 2
    if tool:  # the gripper acts at its fingertips, the lowest visible points, not its middle
        centre[2] = np.percentile(pts[:, 2], 5)
    # the camera sees the near side of a body: its centre lies further along the view direction
    view = centre[:2] - camera.world_T_cam[:2, 3]
    norm = float(np.linalg.norm(view))
    if norm > 1e-6:
        centre[:2] += view / norm * VISIBLE_SURFACE_OFFSET_M
    return centre
