"""Colour segmentation of flat-painted objects (the local backend's detector), vectorised.

The sim (and a real cell with painted fiducials) shades each flat colour ``c`` to roughly
``k·c`` with ``k`` from the lighting (ambient + diffuse). A pixel ``p`` belongs to class ``c`` when
its chromaticity matches (small residual after the best ``k``) and ``k`` lies in the lit range.
Connected components clean up edge pixels; where colours repeat across scenes a shape cue
(circularity, fill) picks among classes sharing a colour.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.vlm_gateway.scene import Vocabulary

SHAPE_ROUNDNESS = {"sphere": 1.0, "bowl": 0.9, "button": 0.9, "cylinder": 0.6, "gripper": 0.3}
"""Expected circularity 4πA/P² of each shape's image (boxes and flat sheets: rectangular)."""


@dataclass(frozen=True)
class SegmentParams:
    max_residual: float = 0.04
    """Colour residual ``|p/|c| − k·ĉ|`` allowed, as a fraction of the colour's norm."""
    min_gain: float = 0.45
    max_gain: float = 1.25
    min_area_frac: float = 2e-4
    """Components smaller than this fraction of the image are edge noise..."""
    min_area_rel: float = 0.02
    """... and so are those under this fraction of the class's largest component."""


@dataclass(frozen=True)
class Detection:
    label: str
    box: tuple[float, float, float, float]  # x1, y1, x2, y2 (pixel edges)
    score: float
    mask: np.ndarray  # H×W bool


def label_pixels(
    image: np.ndarray, colours: np.ndarray, params: SegmentParams
) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel: index of the best-matching colour (−1 = none) and its residual.

    ``image`` H×W×3 uint8, ``colours`` C×3 (0–255). Vectorised over pixels × colours.
    """
    p = image.reshape(-1, 3).astype(np.float32)
    c = colours.astype(np.float32)
    cc = (c * c).sum(1)  # C
    gain = (p @ c.T) / cc  # N×C: best k for each colour (least squares)
    # |p − k·c|² / |c|² = |p|²/|c|² − k² (the least-squares residual), no N×C×3 temporaries
    r2 = np.maximum((p * p).sum(1)[:, None] / cc - gain * gain, 0.0)
    # greyish colours sit close to the grey robot and background: they get a tighter tolerance
    chroma = (c.max(1) - c.min(1)) / np.maximum(c.max(1), 1.0)
    tol = params.max_residual * np.minimum(1.0, chroma / 0.5)
    ok = (gain >= params.min_gain) & (gain <= params.max_gain) & (r2 <= tol * tol)
    resid = np.where(ok, np.sqrt(r2), np.inf)
    best = resid.argmin(1)
    best_res = resid[np.arange(len(best)), best]
    labels = np.where(np.isfinite(best_res), best, -1).reshape(image.shape[:2])
    return labels, best_res.reshape(image.shape[:2])


def _roundness(mask: np.ndarray) -> float:
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return 0.0
    cnt = max(contours, key=cv2.contourArea)
    area, perim = cv2.contourArea(cnt), cv2.arcLength(cnt, True)
    return float(4 * np.pi * area / perim**2) if perim > 0 else 0.0


class ColourSegmenter:
    """Detect the vocabulary's classes in an RGB image by colour (and shape where needed)."""

    def __init__(self, vocab: Vocabulary, params: SegmentParams | None = None) -> None:
        self.vocab = vocab
        self.params = params or SegmentParams()

    def detect(self, image: np.ndarray, classes: tuple[str, ...]) -> dict[str, Detection]:
        """Boxes of ``classes`` (those found); each class's colour is searched once."""
        if not classes:
            return {}
        by_colour: dict[tuple[int, int, int], list[str]] = {}
        for name in classes:
            by_colour.setdefault(self.vocab.classes[name].rgb, []).append(name)
        colours = np.array(list(by_colour), dtype=np.float32)
        labels, resid = label_pixels(image, colours, self.params)
        h, w = labels.shape
        min_area = max(2, int(self.params.min_area_frac * h * w))
        out: dict[str, Detection] = {}
        for i, names in enumerate(by_colour.values()):
            mask = labels == i
            if not mask.any():
                continue
            _, comp, stats, _ = cv2.connectedComponentsWithStats(
                mask.astype(np.uint8), connectivity=8
            )
            areas = stats[1:, cv2.CC_STAT_AREA]
            floor = max(min_area, self.params.min_area_rel * float(areas.max()))
            keep = [int(j) + 1 for j in np.flatnonzero(areas >= floor)]
            if not keep:
                continue
            if len(names) == 1:
                groups = {names[0]: keep}
            else:
                groups = self._assign_by_shape(comp, stats, keep, names)
            for name, comps in groups.items():
                m = np.isin(comp, comps)
                ys, xs = np.nonzero(m)
                fit = 1.0 - min(1.0, float(np.mean(resid[m])) / self.params.max_residual)
                area_score = min(1.0, len(xs) / (4.0 * min_area))
                score = float(np.clip(0.5 + 0.5 * fit * area_score, 0.0, 1.0))
                box = (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))
                out[name] = Detection(name, box, score, m)
        return out

    def _assign_by_shape(
        self, comp: np.ndarray, stats: np.ndarray, keep: list[int], names: list[str]
    ) -> dict[str, list[int]]:
        """Several classes share a colour: give each component to the class whose shape fits."""
        groups: dict[str, list[int]] = {}
        for j in keep:
            r = _roundness(comp == j)
            name = min(
                names,
                key=lambda n: abs(SHAPE_ROUNDNESS.get(self.vocab.classes[n].shape, 0.7) - r),
            )
            groups.setdefault(name, []).append(j)
        return groups
