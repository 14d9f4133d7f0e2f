"""The three disjoint seed ranges of the evaluation protocol, defined once.

``train`` seeds feed the predictor's training data; ``dev`` seeds are for everything that is
tuned (local rules, hyperparameters, thresholds) and for the predictor's held-out figures;
``test`` seeds only produce reported tables and are never looked at while tuning. The ranges
are disjoint; the seeds used before the protocol existed (0–39 for training, 0–9 for the old
table and for tuning) all lie in ``dev``.
"""

from __future__ import annotations

SPLITS: dict[str, range] = {
    "dev": range(0, 10_000),
    "train": range(10_000, 20_000),
    "test": range(20_000, 30_000),
}


def split_of(seed: int) -> str | None:
    """The split a seed belongs to (``None`` beyond every range)."""
    return next((name for name, r in SPLITS.items() if seed in r), None)


def split_seeds(name: str, count: int, offset: int = 0) -> list[int]:
    """The first ``count`` seeds of split ``name`` after ``offset``: ``split_seeds("test", 20)``."""
    try:
        r = SPLITS[name]
    except KeyError:
        raise ValueError(f"unknown seed split {name!r} (known: {', '.join(SPLITS)})") from None
    if count < 1 or offset < 0 or offset + count > len(r):
        raise ValueError(f"{name} holds {len(r)} seeds; asked for {count} after {offset}")
    return list(r[offset : offset + count])
