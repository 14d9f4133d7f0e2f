"""The decision benchmark: its metrics, and a --quick run that yields finite figures."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from bench.decision_bench import main
from bench.decision_metrics import rank_agreement, ranks, regret, spearman, state_metrics, summarise
from services.common.seeds import split_of


def test_rank_agreement_is_positive_when_lower_cost_means_more_progress() -> None:
    progress = np.array([0.01, 0.03, 0.02, -0.01])
    assert rank_agreement(-progress * 7.0, progress) == pytest.approx(1.0)
    assert rank_agreement(progress, progress) == pytest.approx(-1.0)
    assert math.isnan(rank_agreement(np.zeros(4), progress))  # a flat cost ranks nothing


def test_ties_share_their_average_rank() -> None:
    assert ranks(np.array([3.0, 1.0, 3.0, 2.0])).tolist() == [2.5, 0.0, 2.5, 1.0]
    # ρ is Pearson's r of the ranks: monotone transforms do not change it
    a, b = np.array([0.1, 0.4, 0.2, 0.9, 0.5]), np.array([1.0, 3.0, 2.0, 5.0, 3.0])
    assert spearman(np.exp(a), b) == pytest.approx(spearman(a, b))
    assert spearman(a, b) == pytest.approx(np.corrcoef([0, 2, 1, 4, 3], [0, 2.5, 1, 4, 2.5])[0, 1])


def test_regrets_of_the_pick_the_mean_and_each_term() -> None:
    progress = np.array([0.02, 0.05, 0.01])
    assert regret(progress, 1) == 0.0 and regret(progress, 2) == pytest.approx(0.04)
    costs = {"model": {"total": np.array([0.0, 1.0, 0.5]), "pixel": np.array([2.0, 1.0, 3.0]),
                       "vlm": None}}  # fmt: skip
    row = state_metrics(progress, costs, {"model": 2})  # the planner chose 2, not total's argmin
    assert row["regret_mean_candidate_m"] == pytest.approx(0.03)
    assert row["model"]["total"]["regret_m"] == pytest.approx(0.04)
    assert row["model"]["pixel"]["regret_m"] == 0.0 and row["model"]["pixel"]["spearman"] == 1.0
    assert "vlm" not in row["model"]
    row.update(no_cost=False, gripper_choice=False, vlm_model_vs_oracle=None)
    s = summarise([row, row])
    assert s["states"] == 2 and s["model.pixel"]["regret_m"] == 0.0
    assert s["vlm_model_vs_oracle_spearman"] is None


def test_quick_run_produces_finite_figures_for_each_task(tmp_path: Path) -> None:
    out = tmp_path / "decision.json"
    tasks = ["push_button", "put_in_bowl", "wipe_spill"]  # one of each state source
    main(["--quick", "--quiet", "--tasks", ",".join(tasks), "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["config"]["N"] == 8 and result["config"]["T"] == 3
    states = result["states"]
    assert sorted(s["source"] for s in states) == ["expert", "noisy", "planner"]
    for s in states:
        assert split_of(s["seed"]) == "dev"
        p = np.array(s["progress_m"])
        assert p.shape == (8,) and np.isfinite(p).all() and np.ptp(p) > 0
        assert s["regret_mean_candidate_m"] == pytest.approx(p.max() - p[0], abs=1e-4)
        for src in ("model", "oracle"):
            chosen = s["chosen"][src]
            assert s[src]["total"]["regret_m"] == pytest.approx(p.max() - p[chosen], abs=1e-4)
    for task in tasks:
        summary = result["summary"][task]
        assert summary["states"] == 1
        for key in ("model.total", "model.pixel", "oracle.total", "oracle.pixel"):
            cell = summary[key]
            assert 0.0 <= cell["regret_m"] < 0.2
            assert -1.0 <= cell["spearman"] <= 1.0
