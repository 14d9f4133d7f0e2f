"""From a run folder to its reports: CSV, tables, plots, ablation findings, README section."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import orjson

from services.common.seeds import split_of
from services.eval.matrix import BASELINES, METHODS, RunDir
from services.eval.matrix import KNOWN_TASKS as TASKS
from services.eval.report import (
    Cell,
    aggregate,
    detail_table,
    markdown_tables,
    plot_latency,
    plot_success,
    plot_time,
    resolved,
    update_readme,
    write_csv,
)

_CELL = ("method", "task", "task_input")
MULTI_SUBGOAL = ("put_in_bowl", "wipe_spill", "long_horizon")
"""Tasks whose goal image alone misleads a pixel cost (paper §3.3: 'from position A to B')."""

# The paper's real-robot numbers for our nearest analogues, with the task input each was
# measured with: Table 4 (ablations, goal image: its VLMPC row is Table 2's goal column) and
# Tables 2 and 5 (language instruction: VLMPC and Traj-VLMPC).
PAPER = {
    ("put_in_bowl", "put banana"): {
        ("vlmpc", "goal"): (60.00, 203.9),
        ("vlmpc-rs", "goal"): (40.0, 389.5),
        ("vlmpc-pd", "goal"): (0.0, None),
        ("vlmpc-vs", "goal"): (46.67, 297.3),
        ("vlmpc", "language"): (46.67, 230.7),
        ("traj-vlmpc", "language"): (80.00, 105.9),
    },
    ("wipe_spill", "wipe water"): {
        ("vlmpc", "goal"): (36.67, 289.3),
        ("vlmpc-rs", "goal"): (13.33, 573.9),
        ("vlmpc-pd", "goal"): (0.0, None),
        ("vlmpc-vs", "goal"): (10.00, 543.9),
        ("vlmpc", "language"): (23.33, 331.9),
        ("traj-vlmpc", "language"): (66.67, 126.6),
    },
}
ABLATION_INPUT = "goal"
"""The paper's ablations (Table 4) use goal images; Traj-VLMPC vs VLMPC (Table 5) language."""

ABLATIONS = ("vlmpc-rs", "vlmpc-pd", "vlmpc-vs", "vlmpc-oracle")
COMPARISONS = [
    *((planner, base) for planner, base in BASELINES.items()),
    *(("vlmpc", a) for a in ABLATIONS),
    ("traj-vlmpc", "vlmpc"),
]
"""(planner, against): each planner against its own baseline, VLMPC against each ablation,
Traj-VLMPC against VLMPC — always on the same task, task input and seeds."""


def _verdict(a: Cell, b: Cell) -> str:
    if not resolved(a, b):
        return "not resolved"
    return "resolved, higher" if a.rate > b.rate else "resolved, lower"


CellKey = tuple[str, str, str]  # (method, task, task input)


def by_cell(rows: Sequence[Mapping[str, Any]]) -> dict[CellKey, dict[int, Mapping[str, Any]]]:
    """Episodes indexed by cell, then seed."""
    out: dict[CellKey, dict[int, Mapping[str, Any]]] = defaultdict(dict)
    for r in rows:
        out[(r["method"], r["task"], r["task_input"])][r["seed"]] = r
    return out


Rows = list[Mapping[str, Any]]


def paired(
    a: Mapping[int, Mapping[str, Any]], b: Mapping[int, Mapping[str, Any]]
) -> tuple[Rows, Rows]:
    """Two cells' episodes restricted to the seeds both have (like with like), seed by seed."""
    common = sorted(set(a) & set(b))
    return [a[seed] for seed in common], [b[seed] for seed in common]


def cell_of(rows: Rows) -> Cell:
    cell = Cell()
    for r in rows:
        cell.add(r)
    return cell


def _same_seeds(
    by: Mapping[CellKey, Mapping[int, Mapping[str, Any]]], a: CellKey, b: CellKey
) -> tuple[Cell, Cell] | None:
    """Cells of two (method, task, input) of one run (``by_cell``) on the seeds both have."""
    ra, rb = paired(by.get(a, {}), by.get(b, {}))
    return (cell_of(ra), cell_of(rb)) if ra else None


def comparison_table(results: Sequence[Mapping[str, Any]]) -> str:
    """Each planner against its baseline and its ablations, with intervals and verdicts."""
    out = [
        "| task | input | method | against | n | method % [CI] | against % [CI] | Δ pts "
        "| Δ mean s | verdict |",
        "|---|---|---|---|---:|---|---|---:|---:|---|",
    ]
    tasks = [t for t in TASKS if any(r["task"] == t for r in results)]
    by = by_cell(results)
    for planner, other in COMPARISONS:
        for task_input in ("language", "goal"):
            for t in tasks:
                pair = _same_seeds(by, (planner, t, task_input), (other, t, task_input))
                if pair is None:
                    continue
                a, b = pair
                out.append(
                    f"| {t} | {task_input} | {planner} | {other} | {a.n} | {a.rate_ci()} "
                    f"| {b.rate_ci()} | {100 * (a.rate - b.rate):+.0f} "
                    f"| {a.mean_time_s - b.mean_time_s:+.1f} | {_verdict(a, b)} |"
                )
    return "\n".join(out) if len(out) > 2 else "(no pair of methods run on the same seeds yet)"


def against_run(
    results: Sequence[Mapping[str, Any]], earlier: Sequence[Mapping[str, Any]], name: str
) -> str:
    """Every cell of this run against the same task, input and method of an ``earlier`` run, on
    the seeds both have, and each method's pooled cells per input: what a change of code or
    defaults between two runs did (the settings records say what changed)."""
    mine, theirs = by_cell(results), by_cell(earlier)
    order = {t: i for i, t in enumerate(TASKS)} | {m: i for i, m in enumerate(METHODS)}
    out = [
        f"| task | input | method | n | `{name}` % [CI] | this run % [CI] | Δ pts "
        "| Δ mean steps | verdict |",
        "|---|---|---|---:|---|---|---:|---:|---|",
    ]
    pooled: dict[tuple[str, str], tuple[Rows, Rows]] = {}
    keys = sorted(set(mine) & set(theirs), key=lambda k: (k[2] != "language",
                  order.get(k[0], 99), order.get(k[1], 99), k))  # fmt: skip
    rows = []
    for method, task, task_input in keys:
        ra, rb = paired(theirs[method, task, task_input], mine[method, task, task_input])
        if ra:
            pa, pb = pooled.setdefault((task_input, method), ([], []))
            pa += ra
            pb += rb
            rows.append((task, task_input, method, cell_of(ra), cell_of(rb)))
    rows += [
        ("all of the above", i, m, cell_of(ra), cell_of(rb)) for (i, m), (ra, rb) in pooled.items()
    ]
    for task, task_input, method, a, b in rows:
        out.append(
            f"| {task} | {task_input} | {method} | {a.n} | {a.rate_ci()} | {b.rate_ci()} "
            f"| {100 * (b.rate - a.rate):+.0f} | {b.mean_steps - a.mean_steps:+.1f} "
            f"| {_verdict(b, a)} |"
        )
    return "\n".join(out) if len(out) > 2 else f"(no cell shares seeds with `{name}`)"


def ablation_findings(results: Sequence[Mapping[str, Any]]) -> list[str]:
    """The paper's ablation claims, checked with resolved differences only (Wilson intervals
    that do not overlap): each line says on how many tasks the claim is resolved either way."""
    tasks = [t for t in TASKS if any(r["task"] == t for r in results)]
    by = by_cell(results)
    lines: list[str] = []

    def claim(text: str, a: str, b: str, task_input: str, ts: Sequence[str], lower: bool) -> None:
        pairs = [
            (t, p)
            for t in ts
            if (p := _same_seeds(by, (a, t, task_input), (b, t, task_input))) is not None
        ]
        if not pairs:
            return
        holds = [t for t, (x, y) in pairs if resolved(x, y) and (x.rate < y.rate) == lower]
        against = [t for t, (x, y) in pairs if resolved(x, y) and (x.rate < y.rate) != lower]
        open_ = [t for t, (x, y) in pairs if not resolved(x, y)]
        detail = ", ".join(f"{t}: {x.rate_ci()} vs {y.rate_ci()} (n={x.n})" for t, (x, y) in pairs)
        verdict = (
            f"holds where resolved ({len(holds)} of {len(pairs)} tasks"
            + (f"; resolved against it on {', '.join(against)}" if against else "")
            + (f"; not resolved on {', '.join(open_)}" if open_ else "")
            + ")"
            if holds
            else (
                f"resolved against it on {', '.join(against)}"
                if against
                else f"not resolved on any of {len(pairs)} tasks"
            )
        )
        lines.append(f"- {text} ({task_input} input): {verdict} — {detail}")

    g = ABLATION_INPUT
    claim("VLMPC-RS succeeds less than VLMPC", "vlmpc-rs", "vlmpc", g, tasks, lower=True)
    claim(
        "VLMPC-PD fails on multi-sub-goal tasks (below VLMPC)",
        "vlmpc-pd", "vlmpc", g, MULTI_SUBGOAL, lower=True,
    )  # fmt: skip
    claim("VLMPC-VS succeeds less than VLMPC", "vlmpc-vs", "vlmpc", g, tasks, lower=True)
    for i in ("language", "goal"):
        claim("Looking ahead beats the sampling mean (vlmpc above vlmpc-prior)",
              "vlmpc", "vlmpc-prior", i, tasks, lower=False)  # fmt: skip
    claim(
        "The trajectory search beats the straight segment (traj-vlmpc above traj-straight)",
        "traj-vlmpc", "traj-straight", "language", tasks, lower=False,
    )  # fmt: skip
    claim(
        "Traj-VLMPC at least as successful as VLMPC (above it)",
        "traj-vlmpc", "vlmpc", "language", tasks, lower=False,
    )  # fmt: skip
    return lines or ["- (not enough methods on the same seeds to check the paper's claims)"]


def prompt_versions(results: Sequence[Mapping[str, Any]]) -> str:
    """Which prompt / rules versions answered which cells (recorded since rules v7)."""
    cells: dict[tuple[str, str], set[str]] = {}
    for r in results:
        cells.setdefault((r["task"], r["method"]), set()).update(
            r.get("prompts") or ["not recorded"]
        )
    groups: dict[str, dict[str, list[str]]] = {}
    for (task, method), seen in sorted(cells.items()):
        groups.setdefault(", ".join(sorted(seen)), {}).setdefault(task, []).append(method)
    return "; ".join(
        f"{versions}: " + ", ".join(f"{t} ({' '.join(ms)})" for t, ms in tasks.items())
        for versions, tasks in groups.items()
    )


def settings_record(results: Sequence[Mapping[str, Any]]) -> str:
    """The planner settings the episodes recorded (since protocol-v3): those every recorded
    episode shares, named once, and for those that differ, which cells ran with which value."""
    recorded = [r for r in results if r.get("settings")]
    missing = len(results) - len(recorded)
    if not recorded:
        return f"not recorded ({missing} episodes)"
    keys = sorted({k for r in recorded for k in r["settings"]})
    encoded = [{k: orjson.dumps(r["settings"].get(k)).decode() for k in keys} for r in recorded]
    value = {k: {e[k] for e in encoded} for k in keys}
    shared = [f"{k}={next(iter(value[k]))}" for k in keys if len(value[k]) == 1]
    varying = [k for k in keys if len(value[k]) > 1]
    groups: dict[str, set[str]] = defaultdict(set)
    for r, e in zip(recorded, encoded, strict=True):
        sig = ", ".join(f"{k}={e[k]}" for k in varying)
        groups[sig].add(f"{r['task']} {r['method']} ({r['task_input']})")
    parts = [f"{len(recorded)} episodes share {', '.join(shared)}"]
    parts += [f"{sig}: {'; '.join(sorted(cells))}" for sig, cells in groups.items() if sig]
    if missing:
        parts.append(f"{missing} episode{'s' * (missing != 1)} did not record them")
    return ". ".join(parts)


def paper_table(results: Sequence[Mapping[str, Any]]) -> str:
    cells = aggregate(results, ("method", "task", "task_input"))
    out = [
        "| task (paper analogue) | method | input | ours: success % · time s "
        "| paper: success % · time s |",
        "|---|---|---|---|---|",
    ]
    for (task, analogue), rows in PAPER.items():
        for (method, task_input), (rate, t) in rows.items():
            c = cells.get((method, task, task_input))
            ours = "—" if c is None else f"{c.rate_ci()} ({c.n}) · {c.mean_time_s:.1f}"
            paper = f"{rate:.0f} · {'—' if t is None else f'{t:.0f}'}"
            out.append(f"| {task} ({analogue}) | {method} | {task_input} | {ours} | {paper} |")
    return "\n".join(out)


def task_figures(results: Sequence[Mapping[str, Any]]) -> str:
    """Mean of each task's own per-episode figures (``metrics``: Language-Table's area reward
    on move_blocks_to_areas, 0-100; the paper's Table 1 gives VLMPC 89.3), per cell."""
    per: dict[tuple[str, str, str, str], list[float]] = defaultdict(list)
    for r in results:
        for name, v in (r.get("metrics") or {}).items():
            per[(r["task"], r["task_input"], r["method"], name)].append(float(v))
    if not per:
        return ""
    out = [
        "| task | input | method | figure | n | mean | min–max |",
        "|---|---|---|---|---:|---:|---|",
    ]
    for (t, i, m, name), vs in sorted(per.items()):
        out.append(
            f"| {t} | {i} | {m} | {name} | {len(vs)} | {sum(vs) / len(vs):.1f} "
            f"| {min(vs):.0f}–{max(vs):.0f} |"
        )
    return "\n".join(out)


def _against(results: Sequence[Mapping[str, Any]], against: Sequence[RunDir]) -> str:
    """One section per earlier run: each holds the cells this run shares with it."""
    out = []
    for run in against:
        name = run.path.name
        out.append(
            f"**Against the run `{name}`** (same task, input, method and seeds; the verdict is "
            f"this run's against `{name}`'s)\n\n{against_run(results, run.results(), name)}\n\n"
        )
    return "".join(out)


def write_reports(run: RunDir, readme: Path | None = None, against: Sequence[RunDir] = ()) -> str:
    results = run.results()
    if not results:
        return f"no finished episodes under {run.episodes}"
    write_csv(results, run.path / "results.csv")
    tables = markdown_tables(results, TASKS, METHODS)
    findings = "\n".join(ablation_findings(results))
    figures = task_figures(results)
    if figures:
        figures = f"**The tasks' own figures** (mean per episode at its end)\n\n{figures}\n\n"
    # one bar per method and task input: the plots never mix the two inputs
    by_input = [{**r, "method": f"{r['method']} ({r['task_input']})"} for r in results]
    labels = [f"{m} ({i})" for m in METHODS for i in ("language", "goal")]
    tasks_shown = [*TASKS, *sorted({r["task"] for r in results} - set(TASKS))]
    plot_success(by_input, tasks_shown, labels, run.path / "success.png")
    plot_time(by_input, tasks_shown, labels, run.path / "time.png")
    plot_latency(by_input, labels, run.path / "latency.png")
    n = len(results)
    seeds = sorted({r["seed"] for r in results})
    splits = sorted({split_of(s) or "none" for s in seeds})
    hours = sum(float(r.get("wall_time_s") or 0.0) for r in results) / 3600.0
    head = (
        f"{n} episodes on {', '.join(splits)} seeds {seeds[0]}–{seeds[-1]} "
        f"({len(seeds)} seeds, up to {max(c.n for c in aggregate(results, _CELL).values())} "
        f"per cell), from `{run.path}`; {hours:.1f} h of episode wall time. Success = the task "
        f"predicate held and no interference object was displaced > 2 cm or toppled.\n\n"
    )
    body = (
        f"{head}{tables}\n{figures}**Each planner against its own baseline and its ablations** "
        f"(same seeds; *resolved* only where the Wilson 95 % intervals do not overlap)\n\n"
        f"{comparison_table(results)}\n\n{_against(results, against)}"
        f"**The paper's claims, checked with resolved differences only**\n\n{findings}\n\n"
        f"Prompt versions answering (per episode in its JSON): {prompt_versions(results)}.\n\n"
        f"Planner settings (per episode in its JSON): {settings_record(results)}.\n\n"
        f"**Next to the paper** (real robot, nearest analogue task; the paper's times include "
        f"real-robot motion and GPT-4V calls)\n\n{paper_table(results)}\n\n"
        f"![success](success.png) ![time](time.png) ![latency](latency.png)\n"
    )
    detail = f"\n**Every cell**\n\n{detail_table(results, TASKS, METHODS)}\n"
    (run.path / "RESULTS.md").write_text(f"# Evaluation `{run.path.name}`\n\n{body}{detail}")
    if readme is not None:
        rel = run.path.as_posix()
        section = body.replace("](success.png)", f"]({rel}/success.png)")
        section = section.replace("](time.png)", f"]({rel}/time.png)")
        section = section.replace("](latency.png)", f"]({rel}/latency.png)")
        if not update_readme(readme, section):
            return f"{readme} has no results markers; wrote {run.path / 'RESULTS.md'}"
    return body
