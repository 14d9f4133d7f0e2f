"""Decision quality of one planner step, and its summary per task (``bench/decision_bench.py``).

A *state* is one planner step: N candidates, their true progress (metres of work done, from
``services.sim.progress``) and, per frame source (``model``: DMVFN-Act, ``oracle``: the sim's
own rollouts), each cost term over the candidates. Lower cost must mean more progress, so the
rank correlation is taken between −cost and progress (+1: the cost ranks candidates perfectly).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

TERMS = ("total", "pixel", "vlm")
SOURCES = ("model", "oracle")


def ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 0..n-1, ties sharing their average rank (as Spearman's ρ needs)."""
    x = np.asarray(x, float)
    order = np.empty(len(x))
    order[np.argsort(x, kind="stable")] = np.arange(len(x))
    _, tie, count = np.unique(x, return_inverse=True, return_counts=True)
    return (np.bincount(tie, weights=order) / count)[tie]


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation; NaN where either is the same for all entries."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if np.ptp(a) <= 0 or np.ptp(b) <= 0:
        return math.nan
    return float(np.corrcoef(ranks(a), ranks(b))[0, 1])


def rank_agreement(cost: np.ndarray, progress: np.ndarray) -> float:
    """Spearman ρ between −cost and progress; NaN where either is the same for all candidates."""
    return spearman(-np.asarray(cost, float), progress)


def regret(progress: np.ndarray, index: int) -> float:
    """Best true progress among the candidates minus that of candidate ``index`` (metres, ≥ 0)."""
    p = np.asarray(progress, float)
    return float(p.max() - p[index])


def state_metrics(
    progress: np.ndarray, costs: dict[str, dict[str, np.ndarray | None]], chosen: dict[str, int]
) -> dict[str, Any]:
    """Per source and term: ρ and the regret of its argmin (``total``: the planner's own choice,
    ``chosen[source]``); the regret of the mean candidate (candidate 0 = μ_t)."""
    p = np.asarray(progress, float)
    out: dict[str, Any] = {
        "progress_best_m": float(p.max()),
        "progress_mean_candidate_m": float(p[0]),
        "progress_std_m": float(p.std()),
        "regret_mean_candidate_m": regret(p, 0),
    }
    for src, terms in costs.items():
        row: dict[str, Any] = {}
        for term, cost in terms.items():
            if cost is None:
                continue
            c = np.asarray(cost, float)
            pick = chosen[src] if term == "total" else int(np.argmin(c))
            row[term] = {
                "spearman": rank_agreement(c, p),
                "regret_m": regret(p, pick),
                "picked_mean": pick == 0,
                "span": float(np.ptp(c)),
            }
        out[src] = row
    return out


def _finite(values: list[float | None]) -> list[float]:
    """The values a mean is taken over: ρ is NaN where a ranking is undefined (None once the
    JSON is read back)."""
    return [x for x in values if x is not None and math.isfinite(x)]


def _mean(values: list[float]) -> float | None:
    v = _finite(values)
    return float(np.mean(v)) if v else None


def mean_ci95(values: list[float], resamples: int = 4000) -> list[float] | None:
    """Percentile-bootstrap 95 % interval of the mean over states (seeded: the same figures on
    every run). A handful of states per task leaves ρ and regret uncertain by tenths and
    centimetres; the interval says by how much, so a target is only called met or missed where
    the interval does not straddle it."""
    v = np.array(_finite(values), float)
    if len(v) < 2:
        return None
    rng = np.random.default_rng(0)
    means = v[rng.integers(0, len(v), size=(resamples, len(v)))].mean(axis=1)
    return [float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))]


def summarise(states: list[dict[str, Any]]) -> dict[str, Any]:
    """Means over the states of one task (ρ over the states where it is defined)."""
    out: dict[str, Any] = {
        "states": len(states),
        "regret_mean_candidate_m": _mean([s["regret_mean_candidate_m"] for s in states]),
        "progress_best_m": _mean([s["progress_best_m"] for s in states]),
        "progress_std_m": _mean([s["progress_std_m"] for s in states]),
        "no_cost_fraction": _mean([float(s["no_cost"]) for s in states]),
        "gripper_choice_fraction": _mean([float(s["gripper_choice"]) for s in states]),
        "vlm_model_vs_oracle_spearman": _mean([s["vlm_model_vs_oracle"] for s in states]),
    }
    for src in SOURCES:
        for term in TERMS:
            rows = [s[src][term] for s in states if term in s.get(src, {})]
            if not rows:
                continue
            rhos = [r["spearman"] for r in rows]
            out[f"{src}.{term}"] = {
                "spearman": _mean(rhos),
                "spearman_ci95": mean_ci95(rhos),
                "spearman_n": len(_finite(rhos)),
                "regret_m": _mean([r["regret_m"] for r in rows]),
                "picked_mean_fraction": _mean([float(r["picked_mean"]) for r in rows]),
                "span_median": float(np.median([r["span"] for r in rows])),
            }
        # the look-ahead's gain over executing μ_t, paired per state: μ_t's regret − the pick's
        gain = [s["regret_mean_candidate_m"] - s[src]["total"]["regret_m"]
                for s in states if "total" in s.get(src, {})]  # fmt: skip
        if gain:
            out[f"{src}.gain_over_mean"] = {
                "mean_m": _mean(gain),
                "ci95_m": mean_ci95(gain),
                "wins": sum(g > 1e-4 for g in gain),
                "losses": sum(g < -1e-4 for g in gain),
            }
    out["selections"] = summarise_selections(states)
    return out


def summarise_selections(states: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per frame source and selection rule: mean regret of what the rule executes and its gain
    over μ_t (paired per state, bootstrap interval), with the states it won / lost against μ_t."""
    out: dict[str, dict[str, Any]] = {}
    for src in SOURCES:
        rows = [s for s in states if src in s.get("selections", {})]
        specs = list(rows[0]["selections"][src]) if rows else []
        for spec in specs:
            regrets = [s["selections"][src][spec] for s in rows]
            gain = [s["regret_mean_candidate_m"] - r for s, r in zip(rows, regrets, strict=True)]
            out.setdefault(src, {})[spec] = {
                "regret_m": _mean(regrets),
                "gain_m": _mean(gain),
                "gain_ci95_m": mean_ci95(gain),
                "wins": sum(g > 1e-4 for g in gain),
                "losses": sum(g < -1e-4 for g in gain),
            }
    return out


def selection_table(summary: dict[str, dict[str, Any]]) -> str:
    """One row per task, frame source and selection rule: regret and gain over μ_t (mm)."""
    w = max([15, *(len(k) + 1 for k in summary)])
    head = (f"{'task':<{w}}{'frames':<7}{'selection':<14}{'regret mm':>10}"
            f"{'gain over μ mm [95 %]':>26}{'W/L':>8}")  # fmt: skip
    lines = [head, "-" * len(head)]
    for task, s in summary.items():
        for src, rules in s.get("selections", {}).items():
            for spec, r in rules.items():
                lines.append(
                    f"{task:<{w}}{src:<7}{spec:<14}{_fmt(r['regret_m'], 1000, 1):>10}"
                    f"{_fmt(r['gain_m'], 1000, 1):>8}{_interval(r['gain_ci95_m'], 1000, 1):>18}"
                    f"{r['wins']:>5}/{r['losses']:<2}"
                )
    return "\n".join(lines)


def _fmt(x: float | None, scale: float = 1.0, nd: int = 2) -> str:
    return "   -" if x is None else f"{x * scale:6.{nd}f}"


def _interval(ci: list[float] | None, scale: float = 1.0, nd: int = 2) -> str:
    return "-" if ci is None else f"[{ci[0] * scale:.{nd}f}, {ci[1] * scale:.{nd}f}]"


def _wl(g: dict[str, Any]) -> str:
    return f"{g['wins']}/{g['losses']}" if g else "-"


def table(summary: dict[str, dict[str, Any]]) -> str:
    """One row per task and frame source: ρ and regret (mm) of each term, the mean's regret."""
    w = max([15, *(len(k) + 1 for k in summary)])  # the longest task name still leaves a gap
    head = (
        f"{'task':<{w}}{'frames':<7}{'n':>3} |{'ρ total':>8}{'ρ pixel':>8}{'ρ vlm':>8} |"
        f"{'regret mm: chosen':>18}{'pixel':>7}{'vlm':>7}{'mean':>7} |{'picked μ':>9}"
        f"{'spread mm':>10} |{'ρ total 95 %':>15} |{'gain over μ mm [95 %]':>24}{'W/L':>7}"
    )
    lines = [head, "-" * len(head)]
    for task, s in summary.items():
        for src in SOURCES:
            t, p, v = (s.get(f"{src}.{k}") or {} for k in TERMS)
            rho = "  ".join(_fmt(x.get("spearman")) for x in (t, p, v))
            mm = [_fmt(x.get("regret_m"), 1000, 1) for x in (t, p, v)]
            mm.append(_fmt(s["regret_mean_candidate_m"], 1000, 1))
            g = s.get(f"{src}.gain_over_mean") or {}
            lines.append(
                f"{task:<{w}}{src:<7}{s['states']:>3} |  {rho} |            {' '.join(mm)} |"
                f"   {_fmt(t.get('picked_mean_fraction'))} {_fmt(s['progress_std_m'], 1000, 1)} |"
                f"{_interval(t.get('spearman_ci95')):>15} |{_fmt(g.get('mean_m'), 1000, 1):>8}"
                f"{_interval(g.get('ci95_m'), 1000, 1):>16}{_wl(g):>7}"
            )
    return "\n".join(lines)
