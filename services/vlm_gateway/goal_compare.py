"""The comparison behind goal-image reasoning: what O_t and G each show, by class.

Both images are segmented with every colour of the vocabulary (the local backend's colour
segmenter); each colour seen gets the class the vocabulary's scenes explain best (within one
scene no two objects share a colour, so a colour names one object), O_t's depth telling what
lies flat on the table. Objects are compared by
their segments only: centres, areas, boxes, and whether the pixels an object leaves show the
table. G comes without depth and needs none.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.common.geometry import Camera
from services.common.problems import ProblemError
from services.vlm_gateway.rules import REGION_FRACTIONS
from services.vlm_gateway.scene import GRIPPER, Vocabulary
from services.vlm_gateway.segment import ColourSegmenter

RGB = tuple[int, int, int]


@dataclass(frozen=True)
class GoalParams:
    moved_frac: float = 0.03
    """A centre shift beyond this fraction of the image side is a move (3.8 px at 128 px)."""
    area_change: float = 0.3
    """A visible area changed by more than this fraction is a difference too."""
    mess_left: float = 0.5
    """A mess whose visible area in G is under this fraction of O_t's is to be wiped."""
    areas_ratio: float = 4.5
    """A destination this many times the object's size (both sides) has named areas."""
    press_reach: float = 1.0
    """Fingertips within this many of a button's box sizes of its centre press it."""
    table_rgb_tol: float = 24.0
    """RGB distance to the surroundings' median colour under which a pixel shows the table."""
    flat_m: float = 0.005
    """Points of an object all this close to the table: it lies flat (a spill, not a block)."""
    table_z_m: float = 0.0
    """Height of the table top in the world frame (as ``RuleParams.table_z_m``)."""
    holder_ratio: float = 1.5
    """An object this many times another's size (both sides) can hold it."""


@dataclass(frozen=True)
class Seen:
    """One object's segment in one image (pixel units)."""

    mask: np.ndarray
    box: tuple[float, float, float, float]
    centre: tuple[float, float]
    area: int

    def contains(self, uv: tuple[float, float], region: str = "") -> bool:
        x1, y1, x2, y2 = self.box
        fx1, fy1, fx2, fy2 = REGION_FRACTIONS.get(region, (0.0, 0.0, 1.0, 1.0))
        w, h = x2 - x1, y2 - y1
        return x1 + fx1 * w <= uv[0] <= x1 + fx2 * w and y1 + fy1 * h <= uv[1] <= y1 + fy2 * h

    def region_of(self, uv: tuple[float, float]) -> str:
        """The named area (thirds of the box, :data:`rules.REGION_FRACTIONS`) ``uv`` lies in."""
        x1, y1, x2, y2 = self.box
        fu = (uv[0] - x1) / max(x2 - x1, 1e-6)
        fv = (uv[1] - y1) / max(y2 - y1, 1e-6)
        return min(
            REGION_FRACTIONS,
            key=lambda r: np.hypot(
                (REGION_FRACTIONS[r][0] + REGION_FRACTIONS[r][2]) / 2 - fu,
                (REGION_FRACTIONS[r][1] + REGION_FRACTIONS[r][3]) / 2 - fv,
            ),
        )

    @property
    def size(self) -> tuple[float, float]:
        return self.box[2] - self.box[0] + 1, self.box[3] - self.box[1] + 1


@dataclass
class Comparison:
    """What each image shows, by class, and the names the plan may use."""

    vocab: Vocabulary
    now: dict[str, Seen]
    goal: dict[str, Seen]
    images: tuple[np.ndarray, np.ndarray]
    params: GoalParams
    unseen: tuple[str, ...] = ()
    """Classes of the scene that explains the colours, seen in neither image (hidden)."""
    differs: list[str] = field(default_factory=list)

    def moved(self, cls: str) -> bool:
        a, b = self.now.get(cls), self.goal.get(cls)
        if a is None or b is None:
            return (a is None) != (b is None)
        shift = float(np.hypot(a.centre[0] - b.centre[0], a.centre[1] - b.centre[1]))
        return bool(shift > self.params.moved_frac * max(self.images[0].shape[:2]))

    def box(self, cls: str) -> Seen:
        """A class's segment, its box the union of both images' boxes: a destination stays
        put, and what hides part of it in one image (the arm, the gripper) only shrinks it."""
        a, b = self.now.get(cls), self.goal.get(cls)
        if a is None or b is None:
            seen = a or b
            assert seen is not None
            return seen
        box = (*np.minimum(a.box[:2], b.box[:2]), *np.maximum(a.box[2:], b.box[2:]))
        return Seen(a.mask | b.mask, tuple(map(float, box)), b.centre, b.area)  # type: ignore[arg-type]

    def shows_table(self, cls: str) -> float:
        """Fraction of ``cls``'s pixels in O_t that show the table in G (the median colour of
        the unlabelled pixels around it in O_t): it left; else something hides it in G."""
        now, (image, goal) = self.now[cls], self.images
        x1, y1, x2, y2 = (int(v) for v in now.box)
        h, w = now.mask.shape
        pad = max(2, (x2 - x1 + y2 - y1) // 4)
        rows = slice(max(0, y1 - pad), min(h, y2 + pad + 1))
        cols = slice(max(0, x1 - pad), min(w, x2 + pad + 1))
        ring = np.zeros_like(now.mask)
        ring[rows, cols] = True
        for seen in self.now.values():
            ring &= ~seen.mask
        if not ring.any():
            return 0.0
        table = np.median(image[ring].astype(np.float32), axis=0)
        dist = np.linalg.norm(goal[now.mask].astype(np.float32) - table, axis=1)
        return float(np.mean(dist < self.params.table_rgb_tol))

    def static(self, cls: str) -> bool:
        """Its boxes in O_t and G overlap (a moved object's do not; a hidden part only
        shrinks one)."""
        a, b = self.now.get(cls), self.goal.get(cls)
        if a is None or b is None:
            return True
        (ax1, ay1, ax2, ay2), (bx1, by1, bx2, by2) = a.box, b.box
        return ax1 <= bx2 and bx1 <= ax2 and ay1 <= by2 and by1 <= ay2

    def occluded(self, cls: str) -> bool:
        """Seen in both images, with a good part of it hidden in G."""
        a, b = self.now.get(cls), self.goal.get(cls)
        return a is not None and b is not None and b.area < (1 - self.params.area_change) * a.area

    def has_word(self, cls: str, words: tuple[str, ...]) -> bool:
        return any(w in s for s in self.vocab.classes[cls].synonyms for w in words)

    def objects(self) -> list[str]:
        """Classes seen in either image, the gripper aside, in vocabulary order."""
        seen = self.now.keys() | self.goal.keys()
        return [c for c in self.vocab.classes if c in seen and c != GRIPPER]


def colour_classes(
    vocab: Vocabulary, seen: set[RGB], lying_flat: frozenset[RGB] = frozenset()
) -> tuple[dict[RGB, str], tuple[str, ...]]:
    """Class of each seen colour: the vocabulary scene that explains the most seen colours,
    then gives the fewest colours ``lying_flat`` on the table a class that is not flat, then
    leaves the fewest of its own classes unseen (ties: vocabulary order); colours no scene
    explains get the first class of that colour. Also returns that scene's classes not seen."""
    best: dict[RGB, str] = {}
    best_score = (0, 0, 0)
    for members in vocab.tasks.values():
        by_rgb = {vocab.classes[m].rgb: m for m in members}
        solid = sum(vocab.classes[by_rgb[k]].shape != "flat" for k in lying_flat & by_rgb.keys())
        score = (len(seen & by_rgb.keys()), -solid, -len(by_rgb.keys() - seen))
        if score > best_score:
            best, best_score = by_rgb, score
    out = {}
    for rgb in seen:
        out[rgb] = best.get(rgb) or next(n for n, k in vocab.classes.items() if k.rgb == rgb)
    return out, tuple(m for k, m in best.items() if k not in seen)


def segment_colours(seg: ColourSegmenter, image: np.ndarray) -> dict[RGB, Seen]:
    """Every colour of the vocabulary found in ``image`` (one segment per colour)."""
    reps = tuple({c.rgb: n for n, c in reversed(seg.vocab.classes.items())}.values())
    out = {}
    for name, d in seg.detect(image, reps).items():
        vs, us = np.nonzero(d.mask)
        centre = (float(us.mean()), float(vs.mean()))
        out[seg.vocab.classes[name].rgb] = Seen(d.mask, d.box, centre, int(d.mask.sum()))
    return out


def _lying_flat(
    now: dict[RGB, Seen], depth: np.ndarray | None, camera: Camera | None, p: GoalParams
) -> frozenset[RGB]:
    """Colours whose O_t pixels all lie within ``flat_m`` of the table (needs depth)."""
    if depth is None or camera is None:
        return frozenset()
    out = set()
    for rgb, seen in now.items():
        vs, us = np.nonzero(seen.mask)
        d = depth[vs, us]
        ok = np.isfinite(d) & (d > 0)
        if ok.sum() < 3:
            continue
        z = camera.unproject(np.stack([us[ok], vs[ok]], -1), d[ok])[:, 2]
        if float(np.percentile(z, 95)) < p.table_z_m + p.flat_m:
            out.add(rgb)
    return frozenset(out)


def compare(
    seg: ColourSegmenter,
    image: np.ndarray,
    goal: np.ndarray,
    params: GoalParams | None = None,
    depth: np.ndarray | None = None,
    camera: Camera | None = None,
    goal_colours: dict[RGB, Seen] | None = None,
) -> Comparison:
    """Segment both images with every colour of the vocabulary and name what is seen (O_t's
    depth, when sent, tells a spill from a block of the same colour). ``goal_colours``:
    :func:`segment_colours` of ``goal`` when already known (G is the same all episode)."""
    vocab, params = seg.vocab, params or GoalParams()
    if goal.shape != image.shape:
        raise ProblemError(422, f"goal_image is {goal.shape[:2]}, the image {image.shape[:2]}")
    now = segment_colours(seg, image)
    then = segment_colours(seg, goal) if goal_colours is None else goal_colours
    grip = vocab.classes[GRIPPER].rgb
    flat = _lying_flat(now, depth, camera, params)
    names, unseen = colour_classes(vocab, (now.keys() | then.keys()) - {grip}, flat)
    names[grip] = GRIPPER
    c = Comparison(
        vocab,
        {names[k]: v for k, v in now.items()},
        {names[k]: v for k, v in then.items()},
        (image, goal),
        params,
        unseen,
    )
    for cls in [GRIPPER, *c.objects()]:
        a, b = c.now.get(cls), c.goal.get(cls)
        area_changed = (
            a is not None
            and b is not None
            and abs(b.area - a.area) > (c.params.area_change * max(a.area, b.area))
        )
        if c.moved(cls) or area_changed:
            c.differs.append(cls)
    return c
