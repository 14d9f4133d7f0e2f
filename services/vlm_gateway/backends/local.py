"""``local`` (the embedded default) and ``oracle`` locators: colour segmentation / given boxes."""

from __future__ import annotations

import orjson

from services.common.problems import ProblemError
from services.common.schemas import Box
from services.vlm_gateway.backends.base import Answer, Detected, Located, Prepared, register
from services.vlm_gateway.rules import RULES_VERSION
from services.vlm_gateway.scene import Vocabulary
from services.vlm_gateway.segment import ColourSegmenter
from services.vlm_gateway.settings import GatewaySettings

LOCAL_VERSION = 1
"""Bumped when the segmentation or the rules change: part of the cache key."""


def scene_of(p: Prepared, vocab: Vocabulary, phrases: list[str]) -> tuple[str, ...]:
    """Classes the scene can hold: the request's task, else the one its text implies."""
    task = p.req.task or vocab.infer_task(" . ".join([p.req.instruction, *phrases]))
    try:
        return vocab.scene(task)
    except KeyError as e:
        raise ProblemError(422, str(e.args[0])) from e


def resolve_phrases(
    phrases: list[str], vocab: Vocabulary, scene: tuple[str, ...]
) -> dict[str, str | None]:
    return {ph: vocab.resolve(ph, scene) for ph in phrases}


def _raw(found: dict[str, list[Detected]]) -> str:
    return orjson.dumps({ph: [d.box.model_dump() for d in ds] for ph, ds in found.items()}).decode()


class LocalBackend:
    """Finds the vocabulary's classes by colour (and shape); never reads simulator state."""

    name = "local"
    reasons = False

    def __init__(self, settings: GatewaySettings) -> None:
        self.vocab = Vocabulary.load(settings.vocabulary_path)
        self.segmenter = ColourSegmenter(self.vocab)
        self.model = f"colour-segmentation-v{LOCAL_VERSION}"

    def fingerprint(self, endpoint: str) -> str:
        return f"{self.model}|rules=v{RULES_VERSION}|vocabulary={self.vocab_id}"

    @property
    def vocab_id(self) -> str:
        return ",".join(f"{n}:{c.rgb}" for n, c in self.vocab.classes.items())

    async def locate(self, p: Prepared, phrases: list[str], threshold: float) -> Located:
        assert p.image is not None
        scene = scene_of(p, self.vocab, phrases)
        classes = resolve_phrases(phrases, self.vocab, scene)
        wanted = tuple(dict.fromkeys(c for c in classes.values() if c))
        dets = self.segmenter.detect(p.image, wanted)
        found: dict[str, list[Detected]] = {}
        for ph, cls in classes.items():
            d = dets.get(cls) if cls else None
            if d is not None and d.score >= threshold:
                box = Box(
                    x1=d.box[0], y1=d.box[1], x2=d.box[2], y2=d.box[3], label=ph, score=d.score
                )
                found[ph] = [Detected(box, d.mask)]
            else:
                found[ph] = []
        return Located(found, _raw(found), self.model, "local-segmentation", LOCAL_VERSION)

    async def ask(self, prompt_id: str, p: Prepared, values: dict[str, str]) -> Answer:
        raise ProblemError(422, "the local backend answers prompts by rules, not templates")

    async def aclose(self) -> None:
        return None


class OracleBackend(LocalBackend):
    """Ground-truth boxes passed by the caller (evaluation upper bound; labelled ``oracle``)."""

    name = "oracle"

    def __init__(self, settings: GatewaySettings) -> None:
        super().__init__(settings)
        self.model = "oracle-ground-truth"

    async def locate(self, p: Prepared, phrases: list[str], threshold: float) -> Located:
        given = p.req.oracle_boxes
        if given is None:
            raise ProblemError(422, "the oracle backend needs oracle_boxes (class -> Box)")
        scene = scene_of(p, self.vocab, phrases)
        classes = resolve_phrases(phrases, self.vocab, scene)
        found: dict[str, list[Detected]] = {}
        for ph, cls in classes.items():
            box = given.get(cls) if cls else given.get(ph)
            found[ph] = [Detected(box.model_copy(update={"label": ph}))] if box else []
        return Located(found, _raw(found), self.model, "oracle", 1)


register("local")(LocalBackend)
register("oracle")(OracleBackend)
