"""Instruction parser benchmark: parse accuracy per task and kind, refusals, latency.

    .venv/bin/python -m bench.parse_bench [--split dev|test|all] [--repeat 200]

The paraphrase set (``tests/vlm_gateway/data/paraphrases.psv``) holds instructions people
might say for the six tasks, each with the plan a correct parse gives or the refusal it must
get. A parse is correct when its sub-tasks (verb, target, destination, avoid) equal the
expected ones exactly; a refusal is correct when its kind matches. Latency is the wall time of
one uncached ``parse`` over the whole set, repeated (p50/p95 per instruction, ms), after the
first parse, which builds the vocabulary's lexicon (printed on its own). Tune the
parser on ``dev`` lines only; ``test`` lines are for the reported figures.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from services.common.gateway_api import SubTask
from services.vlm_gateway.parser import parse
from services.vlm_gateway.scene import Vocabulary

SET = Path(__file__).resolve().parents[1] / "tests" / "vlm_gateway" / "data" / "paraphrases.psv"


@dataclass(frozen=True)
class Case:
    split: str
    task: str
    kind: str
    text: str
    plan: tuple[SubTask, ...]  # empty when a refusal is expected
    refusal: str | None


def plan_of(spec: str) -> tuple[SubTask, ...]:
    """ "pick towel!bottle; wipe towel>spill!bottle" → sub-tasks."""
    out = []
    for step in spec.split(";"):
        head, _, avoid = step.strip().partition("!")
        verb, target = head.split(" ", 1)
        target, _, dest = target.partition(">")
        out.append(
            SubTask(
                verb=verb,
                target=target.strip(),
                destination=dest.strip() or None,
                avoid=[a.strip() for a in avoid.split(",") if a.strip()],
            )
        )
    return tuple(out)


def load(path: Path = SET) -> list[Case]:
    cases = []
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        split, task, kind, text, want = (f.strip() for f in line.split(" | "))
        if want.startswith("refuse:"):
            cases.append(Case(split, task, kind, text, (), want.removeprefix("refuse:")))
        else:
            cases.append(Case(split, task, kind, text, plan_of(want), None))
    return cases


def correct(case: Case, vocab: Vocabulary) -> bool:
    got = parse(case.text, vocab, case.task)
    if case.refusal is not None:
        return got.refusal is not None and got.refusal.kind == case.refusal
    return got.refusal is None and tuple(got.subtasks) == case.plan


def score(cases: list[Case], vocab: Vocabulary) -> dict[str, dict[str, tuple[int, int]]]:
    """{"task": {name: (right, n)}, "kind": {...}, "all": {"parse"|"refusal": (right, n)}}."""
    out: dict[str, dict[str, list[int]]] = defaultdict(lambda: defaultdict(lambda: [0, 0]))
    for c in cases:
        ok = int(correct(c, vocab))
        for axis, key in (
            ("task", c.task),
            ("kind", c.kind),
            ("all", "refusal" if c.refusal else "parse"),
        ):
            out[axis][key][0] += ok
            out[axis][key][1] += 1
    return {a: {k: (v[0], v[1]) for k, v in d.items()} for a, d in out.items()}


def latency_ms(cases: list[Case], vocab: Vocabulary, repeat: int) -> list[float]:
    times = []
    for _ in range(repeat):
        for c in cases:
            t0 = time.perf_counter()
            parse(c.text, vocab, c.task)
            times.append((time.perf_counter() - t0) * 1000)
    return times


def _pct(right: int, n: int) -> str:
    return f"{100 * right / n:5.1f} % ({right}/{n})"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", choices=("dev", "test", "all"), default="all")
    ap.add_argument("--repeat", type=int, default=200, help="latency passes over the set")
    args = ap.parse_args(argv)
    vocab = Vocabulary.load()
    cases = load()
    t0 = time.perf_counter()
    parse(cases[0].text, vocab, cases[0].task)  # builds the lexicon and compiles its patterns
    first_ms = (time.perf_counter() - t0) * 1000
    splits = ("dev", "test") if args.split == "all" else (args.split,)
    for split in splits:
        sub = [c for c in cases if c.split == split]
        s = score(sub, vocab)
        print(f"== {split}: {len(sub)} instructions")
        for axis in ("task", "kind"):
            for key, (r, n) in sorted(s[axis].items()):
                print(f"  {axis:4} {key:22} {_pct(r, n)}")
        for key in ("parse", "refusal"):
            r, n = s["all"].get(key, (0, 0))
            print(f"  {key + ' accuracy':27} {_pct(r, n) if n else 'n/a'}")
    times = latency_ms(cases, vocab, args.repeat)
    q = statistics.quantiles(times, n=100)
    print(f"first parse (builds the lexicon): {first_ms:.1f} ms")
    print(
        f"parse latency per instruction: p50 {q[49]:.3f} ms, p95 {q[94]:.3f} ms, "
        f"max {max(times):.3f} ms over {len(times)} parses (target <= 50 ms)"
    )


if __name__ == "__main__":
    main()
