"""The decision benchmark: its metrics, and a --quick run that yields finite figures."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from bench.decision_bench import SELECTIONS, Bench, main, parse_param
from bench.decision_metrics import (
    mean_ci95,
    rank_agreement,
    ranks,
    regret,
    spearman,
    state_metrics,
    summarise,
    table,
)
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


def test_the_interval_covers_the_mean_and_narrows_with_more_states() -> None:
    rng = np.random.default_rng(3)
    few, many = rng.normal(0.3, 0.2, 6).tolist(), rng.normal(0.3, 0.2, 60).tolist()
    lo, hi = mean_ci95(few)
    assert lo < np.mean(few) < hi
    lo2, hi2 = mean_ci95(many)
    assert lo2 < np.mean(many) < hi2 and hi2 - lo2 < hi - lo
    assert mean_ci95(few) == [lo, hi]  # seeded: a re-run prints the same figures
    assert mean_ci95([0.4]) is None and mean_ci95([math.nan, 0.2]) is None


def test_gain_over_the_mean_is_paired_per_state() -> None:
    def state(progress: list[float], chosen: int) -> dict:
        costs = {"model": {"total": -np.array(progress)}}  # the cost ranks perfectly
        row = state_metrics(np.array(progress), costs, {"model": chosen})
        return row | {"no_cost": False, "gripper_choice": False, "vlm_model_vs_oracle": None}

    # picked the best (gain 0.03), picked μ_t itself (tie), picked worse than μ_t (−0.01)
    states = [
        state([0.01, 0.04, 0.02], 1),
        state([0.05, 0.01, 0.0], 0),
        state([0.02, 0.03, 0.01], 2),
    ]
    g = summarise(states)["model.gain_over_mean"]
    assert g["mean_m"] == pytest.approx((0.03 + 0.0 - 0.01) / 3)
    assert (g["wins"], g["losses"]) == (1, 1)
    assert g["ci95_m"][0] <= g["mean_m"] <= g["ci95_m"][1]
    assert "oracle.gain_over_mean" not in summarise(states)
    assert "1/1" in table({"t": summarise(states)})


def test_quick_run_produces_finite_figures_for_each_task(tmp_path: Path) -> None:
    out = tmp_path / "decision.json"
    tasks = ["push_button", "put_in_bowl", "wipe_spill"]  # one of each state source
    main(["--quick", "--quiet", "--tasks", ",".join(tasks), "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["config"]["N"] == 8 and result["config"]["T"] == 3
    states = result["states"]
    assert sorted(s["source"] for s in states) == ["expert", "noisy", "planner"]
    assert result["by_source"]["all"]["states"] == len(states)
    for s in states:
        assert split_of(s["seed"]) == "dev"
        p = np.array(s["progress_m"])
        assert p.shape == (8,) and np.isfinite(p).all() and np.ptp(p) > 0
        assert s["regret_mean_candidate_m"] == pytest.approx(p.max() - p[0], abs=1e-4)
        for src in ("model", "oracle"):
            chosen = s["chosen"][src]
            assert s[src]["total"]["regret_m"] == pytest.approx(p.max() - p[chosen], abs=1e-4)
            rules = s["selections"][src]  # every default rule, scored by execution
            assert set(rules) == set(SELECTIONS.split(","))
            assert rules["argmin"] == pytest.approx(s[src]["total"]["regret_m"], abs=1e-5)
            for spec in ("margin:0.1", "margin:0.4"):  # a candidate as is: n*'s or μ_t's regret
                assert rules[spec] == pytest.approx(p.max() - p[chosen], abs=1e-5) or rules[
                    spec
                ] == pytest.approx(p.max() - p[0], abs=1e-5)
            assert all(math.isfinite(r) and r > -0.2 for r in rules.values())
    for task in tasks:
        summary = result["summary"][task]
        assert summary["states"] == 1
        for key in ("model.total", "model.pixel", "oracle.total", "oracle.pixel"):
            cell = summary[key]
            assert 0.0 <= cell["regret_m"] < 0.2
            assert -1.0 <= cell["spearman"] <= 1.0
        sel = summary["selections"]["oracle"]["elite:4"]
        assert math.isfinite(sel["regret_m"]) and sel["wins"] + sel["losses"] <= 1
        gain = summary["model.gain_over_mean"]
        assert gain["wins"] + gain["losses"] <= 1 and math.isfinite(gain["mean_m"])


def test_a_resumed_run_keeps_the_states_already_scored(tmp_path: Path) -> None:
    out = tmp_path / "decision.json"
    args = ["--quick", "--quiet", "--tasks", "push_button", "--out", str(out)]
    first = main(args)
    assert not (tmp_path / "decision.json.partial.jsonl").exists()  # removed once complete
    kept = {**first["states"][0], "wall_s": -1.0}  # marked: a rerun would measure its own
    line = {"config": first["config"], "task": "push_button", "seed": kept["seed"], "row": kept}
    (tmp_path / "decision.json.partial.jsonl").write_text(json.dumps(line) + "\n")
    resumed = main([*args, "--resume"])
    assert resumed["states"][0]["wall_s"] == -1.0
    other = {**line, "config": {**first["config"], "N": 99}}  # another run's line is not reused
    (tmp_path / "decision.json.partial.jsonl").write_text(json.dumps(other) + "\n")
    assert main([*args, "--resume"])["states"][0]["wall_s"] >= 0


def test_states_can_come_from_chosen_sources_and_late_in_the_rollout(tmp_path: Path) -> None:
    """--sources and --from-fraction: an expert state from the rollout's last 40 % (a wipe,
    not the reach to the towel); both are part of the run's config, so resumes keep them apart."""
    out = tmp_path / "late.json"
    args = ["--quick", "--quiet", "--tasks", "wipe_spill", "--sources", "expert"]
    result = main([*args, "--from-fraction", "0.6", "--out", str(out)])
    (state,) = result["states"]
    assert state["source"] == "expert"
    assert state["step"] >= int(0.6 * Bench.expert_length("wipe_spill", state["seed"]))
    assert result["config"]["sources"] == ["expert"] and result["config"]["from_fraction"] == 0.6
    assert set(result["by_source"]) == {"expert", "all"}
    with pytest.raises(SystemExit):
        main([*args, "--from-fraction", "1.0"])
    with pytest.raises(SystemExit):
        main(["--quick", "--sources", "human"])


def test_a_param_value_is_decoded_as_json_where_it_is_json() -> None:
    assert parse_param('aim_height_verbs=["pick","wipe"]') == ("aim_height_verbs", ["pick", "wipe"])
    assert parse_param("w_sweep=1") == ("w_sweep", 1)
    assert parse_param("mess_fixed=true") == ("mess_fixed", True)
    assert parse_param("tracker_lost=moved") == ("tracker_lost", "moved")
    assert parse_param("vlm_cost_target=a=b") == ("vlm_cost_target", "a=b")
