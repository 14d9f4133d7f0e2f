"""Episode video: the observed frames with the φC boxes drawn (paper Fig. 4 colours), as a GIF."""

from __future__ import annotations

import io

import cv2
import imageio.v3 as iio
import numpy as np

from services.common.schemas import Box

# paper Fig. 4: green = end effector, yellow = next sub-goal, red = interference
ROLE_COLOURS = {"end_effector": (0, 200, 0), "sub_goal": (255, 220, 0), "interference": (255, 0, 0)}
SCALE = 2  # 128² frames are small on a screen


def draw_boxes(rgb: np.ndarray, boxes: list[tuple[str, Box]], caption: str = "") -> np.ndarray:
    """A copy of ``rgb`` upscaled ×SCALE with each (role, box) outlined, and an optional caption."""
    h, w = rgb.shape[:2]
    img = cv2.resize(rgb, (w * SCALE, h * SCALE), interpolation=cv2.INTER_NEAREST)
    for role, b in boxes:
        colour = ROLE_COLOURS.get(role, (255, 255, 255))
        p1 = (round(b.x1 * SCALE), round(b.y1 * SCALE))
        p2 = (round((b.x2 + 1) * SCALE) - 1, round((b.y2 + 1) * SCALE) - 1)
        cv2.rectangle(img, p1, p2, colour, 1)
    if caption:
        cv2.putText(img, caption, (3, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1)
    return img


def encode_gif(frames: list[np.ndarray], fps: float = 4.0) -> bytes:
    """uint8 RGB frames (same size) → GIF bytes, looping."""
    if not frames:
        raise ValueError("no frames to encode")
    buf = io.BytesIO()
    iio.imwrite(buf, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)
    return buf.getvalue()
