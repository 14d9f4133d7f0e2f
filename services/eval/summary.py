"""From a run folder to its reports: CSV, tables, plots, ablation findings, README section."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from services.eval.matrix import METHODS, TASKS, RunDir
from services.eval.report import (
    Cell,
    aggregate,
    markdown_tables,
    plot_latency,
    plot_success,
    plot_time,
    update_readme,
    write_csv,
)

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


def _cmp(a: Cell | None, b: Cell | None) -> tuple[float, float] | None:
    return None if a is None or b is None else (a.rate - b.rate, a.mean_time_s - b.mean_time_s)


def ablation_findings(results: Sequence[Mapping[str, Any]]) -> list[str]:
    """The paper's ablation claims, checked on this run: each line says holds / does not hold."""
    # like with like: each claim compares two methods on the same task input
    cells = aggregate(results, ("method", "task", "task_input"))
    tasks = sorted({r["task"] for r in results})
    lines: list[str] = []

    def cell(method: str, task: str, task_input: str) -> Cell | None:
        return cells.get((method, task, task_input))

    g, lang = ABLATION_INPUT, "language"

    def verdict(ok: bool) -> str:
        return "holds" if ok else "does not hold"

    rs = [(t, _cmp(cell("vlmpc-rs", t, g), cell("vlmpc", t, g))) for t in tasks]
    rs = [(t, d) for t, d in rs if d is not None]
    if rs:
        ok = all(d[0] <= 0 and d[1] >= 0 for _, d in rs)
        detail = ", ".join(f"{t}: Δrate {100 * d[0]:+.0f} pts, Δtime {d[1]:+.1f} s" for t, d in rs)
        lines.append(
            f"- VLMPC-RS succeeds less and needs more time than VLMPC ({g} input): "
            f"{verdict(ok)} ({detail})"
        )
    pd = [(t, cell("vlmpc-pd", t, g), cell("vlmpc", t, g)) for t in MULTI_SUBGOAL]
    pd = [(t, a, b) for t, a, b in pd if a is not None and b is not None]
    # where VLMPC itself never succeeds the comparison says nothing about the pixel cost
    moot = [t for t, _, b in pd if b.rate == 0]
    pd = [(t, a, b) for t, a, b in pd if b.rate > 0]
    if pd:
        ok = all(a.rate < b.rate for _, a, b in pd)
        detail = ", ".join(f"{t}: {100 * a.rate:.0f} % vs {100 * b.rate:.0f} %" for t, a, b in pd)
        if moot:
            detail += f"; not counted, VLMPC at 0 %: {', '.join(moot)}"
        lines.append(
            f"- VLMPC-PD fails on multi-sub-goal tasks (below VLMPC, {g} input): "
            f"{verdict(ok)} ({detail})"
        )
    tr = [(t, _cmp(cell("traj-vlmpc", t, lang), cell("vlmpc", t, lang))) for t in tasks]
    tr = [(t, d) for t, d in tr if d is not None]
    if tr:
        ok = all(d[0] >= 0 and d[1] <= 0 for _, d in tr)
        detail = ", ".join(f"{t}: Δrate {100 * d[0]:+.0f} pts, Δtime {d[1]:+.1f} s" for t, d in tr)
        lines.append(
            f"- Traj-VLMPC is faster and at least as successful as VLMPC (language input): "
            f"{verdict(ok)} ({detail})"
        )
    return lines or ["- (not enough methods in this run to check the ablation claims)"]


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
            ours = "—" if c is None else f"{100 * c.rate:.0f} ({c.n}) · {c.mean_time_s:.1f}"
            paper = f"{rate:.0f} · {'—' if t is None else f'{t:.0f}'}"
            out.append(f"| {task} ({analogue}) | {method} | {task_input} | {ours} | {paper} |")
    return "\n".join(out)


def write_reports(run: RunDir, readme: Path | None = None) -> str:
    results = run.results()
    if not results:
        return f"no finished episodes under {run.episodes}"
    write_csv(results, run.path / "results.csv")
    tables = markdown_tables(results, TASKS, METHODS)
    findings = "\n".join(ablation_findings(results))
    plot_success(results, TASKS, METHODS, run.path / "success.png")
    plot_time(results, TASKS, METHODS, run.path / "time.png")
    plot_latency(results, METHODS, run.path / "latency.png")
    n = len(results)
    seeds = sorted({r["seed"] for r in results})
    body = (
        f"{n} episodes, seeds {seeds[0]}–{seeds[-1]} ({len(seeds)} per cell at most), "
        f"from `{run.path}`.\n\n{tables}\n**Paper's ablation claims, checked here**\n\n"
        f"{findings}\n\nPrompt versions answering (per episode in its JSON): "
        f"{prompt_versions(results)}.\n\n**Next to the paper** (real robot, nearest analogue "
        f"task; the paper's times include real-robot motion and GPT-4V calls)\n\n"
        f"{paper_table(results)}\n\n"
        f"![success](success.png) ![time](time.png) ![latency](latency.png)\n"
    )
    (run.path / "RESULTS.md").write_text(f"# Evaluation `{run.path.name}`\n\n{body}")
    if readme is not None:
        rel = run.path.as_posix()
        section = body.replace("](success.png)", f"]({rel}/success.png)")
        section = section.replace("](time.png)", f"]({rel}/time.png)")
        section = section.replace("](latency.png)", f"]({rel}/latency.png)")
        if not update_readme(readme, section):
            return f"{readme} has no results markers; wrote {run.path / 'RESULTS.md'}"
    return body
