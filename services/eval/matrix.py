"""The evaluation matrix (tasks × methods × task inputs × seeds) and where results live."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson

from services.common.planner_api import METHOD_INPUTS
from services.common.seeds import SPLITS, split_seeds

TASKS = (
    "push_button",
    "push_off_table",
    "put_in_bowl",
    "move_to_area",
    "wipe_spill",
    "long_horizon",
)
OBSTRUCTED = tuple(
    f"{t}+obstacles" for t in ("push_button", "put_in_bowl", "wipe_spill", "long_horizon")
)
"""The obstructed variants (docs/sim.md): not in ``all``; ``--tasks obstructed`` or by name."""
NEW = ("open_drawer", "open_slide", "move_blocks_to_areas")
"""The tasks from the paper's benchmarks (docs/sim.md): not in ``all``; ``--tasks new``."""
KNOWN_TASKS = TASKS + OBSTRUCTED + NEW
METHODS = (
    "vlmpc",
    "vlmpc-prior",
    "vlmpc-rs",
    "vlmpc-pd",
    "vlmpc-vs",
    "vlmpc-oracle",
    "traj-vlmpc",
    "traj-straight",
)
BASELINES = {"vlmpc": "vlmpc-prior", "traj-vlmpc": "traj-straight"}
"""Each planner's own baseline: what it does without looking ahead / without searching."""
INPUTS = ("language", "goal")
"""Task input as in the paper's Table 2: the language instruction, or a goal image."""


@dataclass(frozen=True, order=True)
class EpisodeKey:
    task: str
    method: str
    task_input: str
    seed: int

    @property
    def slug(self) -> str:
        return f"{self.task}__{self.method}__{self.task_input}__{self.seed:04d}"


def parse_seeds(spec: str) -> list[int]:
    """``"0-9"``, ``"0,3,7"``, ``"0-4,10-14"`` → sorted seeds; ``"test:20"`` → the first 20
    seeds of the test split, ``"test:20-29"`` → its 21st to 30th (``services.common.seeds``)."""
    name, sep, rest = spec.partition(":")
    if sep:
        if name not in SPLITS:
            raise ValueError(f"unknown seed split {name!r} (known: {', '.join(SPLITS)})")
        if "-" in rest:
            lo, hi = (int(x) for x in rest.split("-", 1))
            if hi < lo:
                raise ValueError(f"empty seed range {spec!r}")
            return split_seeds(name, hi - lo + 1, offset=lo)
        return split_seeds(name, int(rest))
    seeds: set[int] = set()
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            lo, hi = (int(x) for x in part.split("-", 1))
            if hi < lo:
                raise ValueError(f"empty seed range {part!r}")
            seeds.update(range(lo, hi + 1))
        else:
            seeds.add(int(part))
    if not seeds:
        raise ValueError("no seeds given")
    return sorted(seeds)


def parse_tasks(spec: str) -> list[str]:
    """``all`` (the six families), ``obstructed`` (their variants), ``new`` (the benchmark tasks)
    or a comma list of any of them."""
    named = {"all": TASKS, "obstructed": OBSTRUCTED, "new": NEW}
    return list(named[spec]) if spec in named else parse_names(spec, KNOWN_TASKS, "task")


def parse_names(spec: str, allowed: tuple[str, ...], what: str) -> list[str]:
    names = list(allowed) if spec == "all" else [s.strip() for s in spec.split(",") if s.strip()]
    unknown = sorted(set(names) - set(allowed))
    if unknown:
        raise ValueError(f"unknown {what}: {', '.join(unknown)} (known: {', '.join(allowed)})")
    return names


def build_matrix(
    tasks: list[str], methods: list[str], inputs: list[str], seeds: list[int]
) -> list[EpisodeKey]:
    """Every combination a method accepts (``vlmpc-pd`` only on goal input, ``traj-*`` only on
    language: ``METHOD_INPUTS``)."""
    return [
        EpisodeKey(*k)
        for k in itertools.product(tasks, methods, inputs, seeds)
        if k[2] in METHOD_INPUTS.get(k[1], INPUTS)
    ]


class RunDir:
    """``runs/<name>/``: one JSON per finished episode (the resume marker), and the reports."""

    def __init__(self, root: Path, name: str) -> None:
        self.path = root / name
        self.episodes = self.path / "episodes"
        self.gifs = self.path / "gifs"
        self.episodes.mkdir(parents=True, exist_ok=True)
        self.gifs.mkdir(parents=True, exist_ok=True)

    def result_path(self, key: EpisodeKey) -> Path:
        return self.episodes / f"{key.slug}.json"

    def done(self, key: EpisodeKey) -> bool:
        return self.result_path(key).exists()

    def save(self, key: EpisodeKey, result: dict[str, object]) -> None:
        tmp = self.result_path(key).with_suffix(".tmp")
        tmp.write_bytes(orjson.dumps(result) + b"\n")
        tmp.replace(self.result_path(key))  # atomic: a killed run never leaves half a result

    def results(self) -> list[dict[str, Any]]:
        return [orjson.loads(p.read_bytes()) for p in sorted(self.episodes.glob("*.json"))]
