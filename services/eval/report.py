"""Reports of an evaluation run: CSV, Markdown tables in the paper's layout, plots, README."""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: files only
import matplotlib.pyplot as plt

CSV_FIELDS = (
    "task",
    "method",
    "task_input",
    "seed",
    "success",
    "task_success",
    "interference_moved",
    "steps",
    "wall_time_s",
    "vlm_calls",
    "cache_hits",
    "baseline_chosen_share",
    "prompts",
    "error",
)
README_START = "<!-- results:start -->"
README_END = "<!-- results:end -->"


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate (sane at 0 % and 100 %, unlike ±1.96·SE)."""
    if n == 0:
        return (0.0, 0.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass
class Cell:
    n: int = 0
    successes: int = 0
    task_successes: int = 0
    interference: int = 0
    steps_sum: int = 0
    time_sum_s: float = 0.0
    success_time_sum_s: float = 0.0
    errors: int = 0

    def add(self, r: Mapping[str, Any]) -> None:
        self.n += 1
        ok = bool(r.get("success"))
        self.successes += ok
        self.task_successes += bool(r.get("task_success", ok))
        self.interference += bool(r.get("interference_moved"))
        self.steps_sum += int(r.get("steps") or 0)
        t = float(r.get("wall_time_s") or 0.0)
        self.time_sum_s += t
        self.success_time_sum_s += t if ok else 0.0
        self.errors += bool(r.get("error"))

    @property
    def rate(self) -> float:
        return self.successes / self.n if self.n else 0.0

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.n)

    @property
    def mean_time_s(self) -> float:
        return self.time_sum_s / self.n if self.n else float("nan")

    @property
    def mean_steps(self) -> float:
        return self.steps_sum / self.n if self.n else float("nan")

    def rate_ci(self) -> str:
        """``85 [64–95]``: success % and its Wilson 95 % interval."""
        lo, hi = self.interval
        return f"{100 * self.rate:.0f} [{100 * lo:.0f}–{100 * hi:.0f}]"


def resolved(a: Cell, b: Cell) -> bool:
    """Two success rates differ only where their 95 % intervals do not overlap."""
    (alo, ahi), (blo, bhi) = a.interval, b.interval
    return ahi < blo or bhi < alo


def aggregate(
    results: Iterable[Mapping[str, Any]], by: Sequence[str]
) -> dict[tuple[Any, ...], Cell]:
    cells: dict[tuple[Any, ...], Cell] = defaultdict(Cell)
    for r in results:
        cells[tuple(r[k] for k in by)].add(r)
    return dict(cells)


def write_csv(results: Sequence[Mapping[str, Any]], path: Path) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for r in sorted(
            results, key=lambda r: (r["task"], r["method"], r["task_input"], r["seed"])
        ):
            row = {k: r.get(k, "") for k in CSV_FIELDS}
            row["prompts"] = " ".join(r.get("prompts") or [])
            w.writerow(row)


def _order(values: Iterable[str], preferred: Sequence[str]) -> list[str]:
    vs = set(values)
    return [v for v in preferred if v in vs] + sorted(vs - set(preferred))


def markdown_tables(
    results: Sequence[Mapping[str, Any]], tasks: Sequence[str], methods: Sequence[str]
) -> str:
    """Success % with its Wilson 95 % interval (n) per task and method, one table per input."""
    out: list[str] = []
    for task_input in _order({r["task_input"] for r in results}, ("language", "goal")):
        rows = [r for r in results if r["task_input"] == task_input]
        cells = aggregate(rows, ("method", "task"))
        ts = _order({r["task"] for r in rows}, tasks)
        ms = _order({r["method"] for r in rows}, methods)
        out.append(f"**Task input: {task_input}** — success % [Wilson 95 % interval] (n)\n")
        out.append("| method | " + " | ".join(ts) + " |")
        out.append("|---|" + "---|" * len(ts))
        for m in ms:
            line = [m]
            for t in ts:
                c = cells.get((m, t))
                line.append("—" if c is None else f"{c.rate_ci()} ({c.n})")
            out.append("| " + " | ".join(line) + " |")
        out.append("")
    return "\n".join(out)


def detail_table(
    results: Sequence[Mapping[str, Any]], tasks: Sequence[str], methods: Sequence[str]
) -> str:
    """Every cell: success with interval, task predicate and interference counts, mean steps,
    mean wall time, and how often the planner's own baseline candidate was the one chosen."""
    cells = aggregate(results, ("task", "task_input", "method"))
    share: dict[tuple[Any, ...], list[float]] = defaultdict(list)
    for r in results:
        if r.get("baseline_chosen_share") is not None:
            share[(r["task"], r["task_input"], r["method"])].append(r["baseline_chosen_share"])
    out = [
        "| task | input | method | n | success % [95 % CI] | task predicate | interference "
        "| pipeline errors | mean steps | mean wall s | baseline candidate chosen |",
        "|---|---|---|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for t in _order({k[0] for k in cells}, tasks):
        for i in _order({k[1] for k in cells if k[0] == t}, ("language", "goal")):
            for m in _order({k[2] for k in cells if k[:2] == (t, i)}, methods):
                c = cells[(t, i, m)]
                sh = share.get((t, i, m))
                out.append(
                    f"| {t} | {i} | {m} | {c.n} | {c.rate_ci()} | {c.task_successes} "
                    f"| {c.interference} | {c.errors} | {c.mean_steps:.1f} | {c.mean_time_s:.1f} "
                    f"| {'—' if not sh else f'{100 * sum(sh) / len(sh):.0f} %'} |"
                )
    return "\n".join(out)


def _grouped_bars(
    results: Sequence[Mapping[str, Any]],
    tasks: Sequence[str],
    methods: Sequence[str],
    path: Path,
    value: Callable[[Cell], tuple[float, float, float]],
    ylabel: str,
    ylim: tuple[float, float] | None = None,
) -> None:
    """One bar per method in each task group; ``value(cell)`` → (height, err below, err above)."""
    cells = aggregate(results, ("method", "task"))
    ts = _order({r["task"] for r in results}, tasks)
    ms = _order({r["method"] for r in results}, methods)
    fig, ax = plt.subplots(figsize=(max(6, 1.6 * len(ts)), 4))
    width = 0.8 / max(1, len(ms))
    for i, m in enumerate(ms):
        pts = [(j + i * width, value(cells[(m, t)])) for j, t in enumerate(ts) if (m, t) in cells]
        if not pts:
            continue
        lo = [v[1] for _, v in pts]
        hi = [v[2] for _, v in pts]
        ax.bar(
            [x for x, _ in pts],
            [v[0] for _, v in pts],
            width,
            yerr=[lo, hi] if any(lo) or any(hi) else None,
            capsize=2,
            label=m,
        )
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(ts))], ts, rotation=20)
    ax.set_ylabel(ylabel)
    if ylim:
        ax.set_ylim(*ylim)
    ax.legend(fontsize=7, ncols=3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _rate_with_ci(c: Cell) -> tuple[float, float, float]:
    a, b = c.interval  # the bounds can miss 0 % / 100 % by a rounding error: clamp the bars
    return (100 * c.rate, max(0.0, 100 * (c.rate - a)), max(0.0, 100 * (b - c.rate)))


def plot_success(
    results: Sequence[Mapping[str, Any]], tasks: Sequence[str], methods: Sequence[str], path: Path
) -> None:
    _grouped_bars(
        results,
        tasks,
        methods,
        path,
        _rate_with_ci,
        "success rate % (95 % Wilson CI)",
        ylim=(0, 105),
    )


def plot_time(
    results: Sequence[Mapping[str, Any]], tasks: Sequence[str], methods: Sequence[str], path: Path
) -> None:
    _grouped_bars(
        results,
        tasks,
        methods,
        path,
        lambda c: (c.mean_time_s, 0.0, 0.0),
        "mean episode wall time (s)",
    )


def plot_latency(results: Sequence[Mapping[str, Any]], methods: Sequence[str], path: Path) -> None:
    """Mean per-step latency by component (from each episode's ``latency_ms`` means)."""
    sums: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    counts: dict[str, int] = defaultdict(int)
    for r in results:
        lat = r.get("latency_ms") or {}
        if not lat:
            continue
        counts[r["method"]] += 1
        for k, v in lat.items():
            sums[r["method"]][k] += float(v)
    ms = _order(counts, methods)
    parts = sorted({k for m in ms for k in sums[m]})
    fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(ms)), 4))
    bottom = [0.0] * len(ms)
    for part in parts:
        vals = [sums[m][part] / counts[m] for m in ms]
        ax.bar(ms, vals, bottom=bottom, label=part)
        bottom = [b + v for b, v in zip(bottom, vals, strict=True)]
    ax.set_ylabel("mean latency per planning step (ms)")
    ax.tick_params(axis="x", rotation=20)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def update_readme(readme: Path, section: str) -> bool:
    """Replace the text between the results markers; False when the markers are missing."""
    text = readme.read_text()
    if README_START not in text or README_END not in text:
        return False
    head, rest = text.split(README_START, 1)
    _, tail = rest.split(README_END, 1)
    readme.write_text(f"{head}{README_START}\n{section.rstrip()}\n{README_END}{tail}")
    return True
