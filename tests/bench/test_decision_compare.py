"""Paired comparison of two decision-benchmark runs (bench/decision_compare.py)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from bench.decision_compare import main


def _state(seed: int, sub_goal: str, rho: float | None, regret_m: float) -> dict[str, Any]:
    cell = {"total": {"spearman": rho, "regret_m": regret_m}}
    return {"task": "wipe_spill", "seed": seed, "sub_goal": sub_goal, "model": cell,
            "oracle": cell}  # fmt: skip


def _run(path: Path, states: list[dict[str, Any]]) -> Path:
    path.write_text(json.dumps({"states": states}))
    return path


def test_changes_are_paired_per_state_and_filtered_by_sub_goal(tmp_path: Path) -> None:
    base = _run(tmp_path / "a.json", [_state(500, "spill", 0.2, 0.030),
                                      _state(501, "towel", 0.5, 0.010),
                                      _state(502, "spill", None, 0.020)])  # fmt: skip
    other = _run(tmp_path / "b.json", [_state(500, "spill", 0.5, 0.010),
                                       _state(501, "towel", 0.4, 0.020),
                                       _state(502, "spill", 0.1, 0.020),
                                       _state(503, "spill", 0.9, 0.000)])  # fmt: skip
    no_cost = {**_state(504, "spill", None, 0.0), "model": {"pixel": {}}, "oracle": {"pixel": {}}}
    for path in (base, other):  # μ_t executed, nothing ranked: not a pair
        run = json.loads(path.read_text())
        path.write_text(json.dumps({"states": [*run["states"], no_cost]}))
    cell = main([str(base), str(other)])["wipe_spill"]["oracle"]
    assert cell["n"] == 3 and cell["n_spearman"] == 2  # 503 is not in both; 502 has no ρ in A
    assert cell["d_spearman"] == pytest.approx((0.3 - 0.1) / 2)
    assert cell["d_regret_m"] == pytest.approx((-0.020 + 0.010 + 0.0) / 3)
    assert (cell["better"], cell["worse"]) == (1, 1)
    spill = main([str(base), str(other), "--sub-goal", "spill"])["wipe_spill"]["model"]
    assert spill["n"] == 2 and spill["d_spearman"] == pytest.approx(0.3)


def test_runs_without_shared_states_are_refused(tmp_path: Path) -> None:
    a = _run(tmp_path / "a.json", [_state(500, "spill", 0.2, 0.03)])
    b = _run(tmp_path / "b.json", [_state(600, "spill", 0.2, 0.03)])
    with pytest.raises(SystemExit):
        main([str(a), str(b)])
    with pytest.raises(SystemExit):
        main([str(a), str(tmp_path / "missing.json")])


def test_a_planner_state_pairs_only_where_both_runs_reached_it(tmp_path: Path) -> None:
    def st(seed: int, source: str, state: str | None, mu_m: float, rho: float) -> dict[str, Any]:
        rec = {**_state(seed, "spill", rho, 0.01), "source": source, "step": 5}
        return {**rec, "progress_mean_candidate_m": mu_m, **({"state": state} if state else {})}

    base = _run(tmp_path / "a.json", [st(500, "expert", None, 0.02, 0.1),
                                      st(501, "planner", None, 0.03, 0.1),
                                      st(502, "planner", None, 0.03, 0.1),
                                      st(503, "planner", "d1", 0.03, 0.1),
                                      st(504, "planner", "d2", 0.03, 0.1)])  # fmt: skip
    other = _run(tmp_path / "b.json", [st(500, "expert", None, 0.05, 0.4),
                                       st(501, "planner", None, 0.03, 0.4),
                                       st(502, "planner", None, 0.04, 0.4),  # another lead-in
                                       st(503, "planner", "d1", 0.04, 0.4),
                                       st(504, "planner", "d3", 0.03, 0.4)])  # fmt: skip
    # 500: an expert state is the same; 501: μ_t the same, no digest; 503: the same digest
    assert main([str(base), str(other)])["wipe_spill"]["model"]["n"] == 3
    assert main([str(base), str(other), "--sources", "expert"])["wipe_spill"]["model"]["n"] == 1
