"""Two decision-benchmark runs on the same states, paired: does a setting rank better?

    python -m bench.decision_compare BASE.json OTHER.json [--sub-goal spill]

Per task and frame source: the mean per-state change (OTHER − BASE) of the total cost's
Spearman ρ and of the chosen candidate's regret, with seeded bootstrap 95 % intervals
(bench/decision_metrics.py), and how many states the pick got better or worse on. States are
paired by (task, seed) where both runs reached the same state: the same source and step and,
where both record it, the same state digest (the image and depth). A planner state's lead-in
follows each run's own settings, so it is often another state; records without a digest
(before it was written) pair a planner state only where μ_t made the same true progress from
it in both. A state where either run had no cost to rank by (φC lost the gripper or the
sub-goal: μ_t executed) is left out; one where the ranks are undefined (a constant cost)
counts for regret only. Runs of different states (another --seed-offset, --sources or
--from-fraction) share no pairs; ``--sources expert,noisy`` keeps those sources only.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bench.decision_metrics import mean_ci95

FRAMES = ("model", "oracle")
TIE_M = 1e-6  # regrets this close are the same pick's


def load(path: Path) -> dict[tuple[str, int], dict[str, Any]]:
    return {(s["task"], int(s["seed"])): s for s in json.loads(path.read_text())["states"]}


def same_state(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Did both runs evaluate the same state (module docstring)?"""
    if any(a.get(k) != b.get(k) for k in ("source", "step")):
        return False
    if a.get("state") is not None and b.get("state") is not None:
        return bool(a["state"] == b["state"])
    if a.get("source") != "planner":  # expert and noisy lead-ins do not depend on the planner
        return True
    return bool(a.get("progress_mean_candidate_m") == b.get("progress_mean_candidate_m"))


def paired(
    base: dict[tuple[str, int], dict[str, Any]],
    other: dict[tuple[str, int], dict[str, Any]],
    sub_goal: str | None = None,
    sources: set[str] | None = None,
) -> dict[str, dict[str, dict[str, Any]]]:
    """task → frames → {n, n_spearman, d_spearman(_ci95), d_regret_m, d_regret_ci95, better,
    worse}: OTHER − BASE per state, means and intervals over the states."""
    keys = [k for k in sorted(base.keys() & other.keys())
            if same_state(base[k], other[k])
            and (sub_goal is None or other[k].get("sub_goal") == sub_goal)
            and (sources is None or other[k].get("source") in sources)
            and all("total" in run[k][fr] for run in (base, other) for fr in FRAMES)]  # fmt: skip
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for task in sorted({k[0] for k in keys}):
        ks = [k for k in keys if k[0] == task]
        out[task] = {}
        for fr in FRAMES:
            rho = [other[k][fr]["total"]["spearman"] - base[k][fr]["total"]["spearman"]
                   for k in ks if base[k][fr]["total"]["spearman"] is not None
                   and other[k][fr]["total"]["spearman"] is not None]  # fmt: skip
            reg = [other[k][fr]["total"]["regret_m"] - base[k][fr]["total"]["regret_m"] for k in ks]
            out[task][fr] = {
                "n": len(ks),
                "n_spearman": len(rho),
                "d_spearman": sum(rho) / len(rho) if rho else None,
                "d_spearman_ci95": mean_ci95(rho),
                "d_regret_m": sum(reg) / len(reg) if reg else None,
                "d_regret_ci95": mean_ci95(reg),
                "better": sum(d < -TIE_M for d in reg),
                "worse": sum(d > TIE_M for d in reg),
            }
    return out


def _ci(ci: list[float] | None, scale: float, nd: int) -> str:
    return "-" if ci is None else f"[{ci[0] * scale:+.{nd}f}, {ci[1] * scale:+.{nd}f}]"


def table(result: dict[str, dict[str, dict[str, Any]]]) -> str:
    head = (f"{'task':14s} {'frames':6s} {'n':>3s} | {'Δρ':>6s} {'95 %':>16s} | "
            f"{'Δregret mm':>10s} {'95 %':>16s} | better/worse")  # fmt: skip
    lines = [head, "-" * len(head)]
    for task, by_frames in result.items():
        for fr, c in by_frames.items():
            d_rho = "-" if c["d_spearman"] is None else f"{c['d_spearman']:+.2f}"
            d_reg = "-" if c["d_regret_m"] is None else f"{c['d_regret_m'] * 1000:+.1f}"
            rho_ci, reg_ci = _ci(c["d_spearman_ci95"], 1, 2), _ci(c["d_regret_ci95"], 1000, 1)
            lines.append(
                f"{task:14s} {fr:6s} {c['n']:3d} | {d_rho:>6s} {rho_ci:>16s} | "
                f"{d_reg:>10s} {reg_ci:>16s} | {c['better']}/{c['worse']}"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, dict[str, dict[str, Any]]]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("base", type=Path, help="the decision benchmark's JSON (--out) to compare to")
    ap.add_argument("other", type=Path, help="a run of the same states with other settings")
    ap.add_argument("--sub-goal", default=None, help="only states whose φC sub-goal is this")
    ap.add_argument("--sources", default=None, help="only these state sources (expert,noisy)")
    args = ap.parse_args(argv)
    sources = None if args.sources is None else {x.strip() for x in args.sources.split(",")}
    for p in (args.base, args.other):
        if not p.is_file():
            ap.error(f"no such file: {p}")
    result = paired(load(args.base), load(args.other), args.sub_goal, sources)
    if not result:
        ap.error("the two runs share no states (same tasks, seeds and state options?)")
    print(f"{args.other.name} against {args.base.name}, paired per state (other − base)")
    print(table(result))
    return result


if __name__ == "__main__":
    main()
