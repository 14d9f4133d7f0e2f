"""The evaluation matrix, resumable run folder and reports, on hand-made episode results."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.eval.__main__ import main
from services.eval.matrix import EpisodeKey, RunDir, build_matrix, parse_names, parse_seeds
from services.eval.report import README_END, README_START, Cell, resolved, wilson_interval
from services.eval.runner import summarise_steps
from services.eval.summary import ablation_findings, write_reports


def test_seed_and_name_parsing() -> None:
    assert parse_seeds("0-3,7,2") == [0, 1, 2, 3, 7]
    with pytest.raises(ValueError):
        parse_seeds("5-2")
    assert parse_names("vlmpc,traj-vlmpc", ("vlmpc", "traj-vlmpc", "x"), "method") == [
        "vlmpc",
        "traj-vlmpc",
    ]
    with pytest.raises(ValueError, match="unknown method: nope"):
        parse_names("nope", ("vlmpc",), "method")
    keys = build_matrix(["a", "b"], ["m"], ["language"], [0, 1, 2])
    assert len(keys) == 6 and keys[0] == EpisodeKey("a", "m", "language", 0)
    # named splits: the test seeds are the only ones a reported table uses
    assert parse_seeds("test:3") == [20_000, 20_001, 20_002]
    assert parse_seeds("dev:5-6") == [5, 6]
    with pytest.raises(ValueError, match="unknown seed split"):
        parse_seeds("val:3")
    # a method runs only on the task inputs it takes
    keys = build_matrix(["a"], ["vlmpc-pd", "traj-vlmpc", "vlmpc"], ["language", "goal"], [0])
    assert {(k.method, k.task_input) for k in keys} == {
        ("vlmpc-pd", "goal"), ("traj-vlmpc", "language"), ("traj-vlmpc", "goal"),
        ("vlmpc", "language"), ("vlmpc", "goal"),
    }  # fmt: skip


def test_wilson_interval_bounds() -> None:
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and 0.65 < lo < 0.75  # 10/10 is not a certainty
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and 0.25 < hi < 0.35
    lo, hi = wilson_interval(5, 10)
    assert lo < 0.5 < hi


def _result(
    task: str, method: str, seed: int, success: bool, t: float, task_input: str = "language"
) -> dict[str, object]:
    return {
        "task": task,
        "method": method,
        "task_input": task_input,
        "seed": seed,
        "success": success,
        "steps": 10,
        "wall_time_s": t,
        "vlm_calls": 3,
        "cache_hits": 1,
        "interference_moved": False,
        "latency_ms": {"gateway": 5.0, "predictor": 50.0},
    }


def test_run_dir_resume_and_reports(tmp_path: Path) -> None:
    run = RunDir(tmp_path, "r")
    k = EpisodeKey("put_in_bowl", "vlmpc", "language", 3)
    assert not run.done(k)
    rows = [
        _result("put_in_bowl", "vlmpc", 0, True, 10.0),
        _result("put_in_bowl", "vlmpc", 1, True, 12.0),
        _result("put_in_bowl", "vlmpc-rs", 0, False, 30.0),
        _result("put_in_bowl", "vlmpc-rs", 1, True, 20.0),
        _result("put_in_bowl", "vlmpc-pd", 0, False, 5.0),
        _result("put_in_bowl", "vlmpc-pd", 1, False, 5.0),
    ]
    rows[0]["prompts"] = ["local-rules.v7"]
    for i, r in enumerate(rows):
        run.save(EpisodeKey(str(r["task"]), str(r["method"]), "language", i), r)
    assert run.done(EpisodeKey("put_in_bowl", "vlmpc", "language", 0))
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n{README_START}\nold\n{README_END}\ntail\n")
    body = write_reports(run, readme=readme)
    assert "| vlmpc | 100 [34–100] (2) |" in body
    assert "| vlmpc-rs | 50 [9–91] (2) |" in body
    assert (
        "| put_in_bowl | language | vlmpc | vlmpc-rs | 2 | 100 [34–100] | 50 [9–91] | +50 " in body
    )
    assert "not resolved |" in body
    assert "local-rules.v7, not recorded: put_in_bowl (vlmpc)" in body
    assert "not recorded: put_in_bowl (vlmpc-pd vlmpc-rs)" in body
    text = readme.read_text()
    assert "\nold\n" not in text and "tail" in text and "r/success.png" in text
    for f in ("results.csv", "success.png", "time.png", "latency.png", "RESULTS.md"):
        assert (run.path / f).stat().st_size > 0
    assert len((run.path / "results.csv").read_text().splitlines()) == 7


def test_claims_are_checked_only_with_resolved_differences() -> None:
    def cell(method: str, task: str, ok: int, n: int, task_input: str = "goal") -> list[dict]:
        return [_result(task, method, s, s < ok, 10.0, task_input) for s in range(n)]

    rows = cell("vlmpc", "put_in_bowl", 18, 20) + cell("vlmpc-rs", "put_in_bowl", 2, 20)
    rows += cell("vlmpc", "push_button", 10, 20) + cell("vlmpc-rs", "push_button", 8, 20)
    rows += cell("vlmpc-pd", "put_in_bowl", 19, 20)
    text = "\n".join(ablation_findings(rows))
    # 90 % vs 10 % of 20 is resolved; 50 % vs 40 % is not
    assert (
        "VLMPC-RS succeeds less than VLMPC (goal input): holds where resolved (1 of 2 tasks;"
        in text
    )
    assert "not resolved on push_button" in text
    assert "below VLMPC) (goal input): not resolved on any of 1 tasks" in text
    a, b = Cell(), Cell()
    for r in cell("m", "t", 20, 20):
        a.add(r)
    for r in cell("m", "t", 14, 20):
        b.add(r)
    assert not resolved(a, b)  # 100 [84-100] vs 70 [48-85]: the intervals overlap at 84-85
    # only seeds both methods ran are compared
    more = [*rows, _result("put_in_bowl", "vlmpc", 99, False, 10.0, "goal")]
    assert "(n=20)" in "\n".join(ablation_findings(more))


def test_success_needs_the_interference_objects_left_alone_in_the_tables(tmp_path: Path) -> None:
    run = RunDir(tmp_path, "r")
    r = _result("push_off_table", "vlmpc", 0, False, 10.0)
    r.update(task_success=True, interference_moved=True)
    run.save(EpisodeKey("push_off_table", "vlmpc", "language", 0), r)
    write_reports(run)
    text = (run.path / "RESULTS.md").read_text()
    assert (
        "| push_off_table | language | vlmpc | 1 | 0 [0–79] | 1 | 1 | 0 | 10.0 | 10.0 | — |" in text
    )


def test_a_tasks_own_figures_are_averaged_per_cell(tmp_path: Path) -> None:
    run = RunDir(tmp_path, "r")
    for seed, reward in ((0, 50.0), (1, 100.0)):
        r = _result("move_blocks_to_areas", "traj-vlmpc", seed, reward == 100.0, 10.0)
        r["metrics"] = {"area_reward": reward}
        run.save(EpisodeKey("move_blocks_to_areas", "traj-vlmpc", "language", seed), r)
    run.save(
        EpisodeKey("push_button", "vlmpc", "language", 0),
        _result("push_button", "vlmpc", 0, True, 1.0),
    )
    write_reports(run)
    text = (run.path / "RESULTS.md").read_text()
    assert (
        "| move_blocks_to_areas | language | traj-vlmpc | area_reward | 2 | 75.0 | 50–100 |" in text
    )
    assert "| push_button | language | vlmpc | area_reward" not in text


def test_the_report_names_the_settings_cells_ran_with_and_where_they_differ(
    tmp_path: Path,
) -> None:
    run = RunDir(tmp_path, "r")
    for method, w_sub in (("vlmpc", 0.0), ("vlmpc-prior", 0.5)):
        r = _result("push_button", method, 0, True, 1.0)
        r["settings"] = {"num_samples": 64, "w_sub": w_sub, "selection": "argmin"}
        run.save(EpisodeKey("push_button", method, "language", 0), r)
    run.save(EpisodeKey("wipe_spill", "vlmpc", "language", 0),
             _result("wipe_spill", "vlmpc", 0, False, 1.0))  # fmt: skip
    write_reports(run)
    text = (run.path / "RESULTS.md").read_text()
    assert '2 episodes share num_samples=64, selection="argmin"' in text
    assert "w_sub=0.0: push_button vlmpc (language)" in text
    assert "w_sub=0.5: push_button vlmpc-prior (language)" in text
    assert "1 episode did not record them" in text


def test_a_run_is_compared_with_an_earlier_one_on_the_seeds_both_have(tmp_path: Path) -> None:
    before, after = RunDir(tmp_path, "before"), RunDir(tmp_path, "after")
    for seed in range(10):  # earlier: 0/10 on seeds 0-9; later: 10/10 on seeds 5-14
        key = EpisodeKey("move_to_area", "vlmpc", "language", seed)
        before.save(key, _result("move_to_area", "vlmpc", seed, False, 1.0))
    for seed in range(5, 15):
        key = EpisodeKey("move_to_area", "vlmpc", "language", seed)
        after.save(key, _result("move_to_area", "vlmpc", seed, True, 1.0))
    after.save(EpisodeKey("push_button", "vlmpc", "goal", 0),
               _result("push_button", "vlmpc", 0, True, 1.0, "goal"))  # fmt: skip
    write_reports(after, against=[before])
    text = (after.path / "RESULTS.md").read_text()
    assert "**Against the run `before`**" in text
    # only the five shared seeds count, and 0/5 against 5/5 is resolved
    row = "| move_to_area | language | vlmpc | 5 | 0 [0–43] | 100 [57–100] | +100 | +0.0 |"
    assert f"{row} resolved, higher |" in text
    assert "| all of the above | language | vlmpc | 5 |" in text
    assert "| push_button | goal |" not in text.split("**Against")[1].split("**The paper")[0]


def test_each_earlier_run_gets_its_own_section_with_the_cells_it_shares(tmp_path: Path) -> None:
    """`report --against a,b`: a cell is compared in every listed run that has it."""
    ws, lh, now = (RunDir(tmp_path, n) for n in ("ws-run", "lh-run", "now"))
    for seed in range(4):
        ws.save(EpisodeKey("wipe_spill", "vlmpc", "language", seed),
                _result("wipe_spill", "vlmpc", seed, seed < 2, 1.0))  # fmt: skip
        lh.save(EpisodeKey("long_horizon", "vlmpc", "language", seed),
                _result("long_horizon", "vlmpc", seed, False, 1.0))  # fmt: skip
        for task in ("wipe_spill", "long_horizon"):
            now.save(EpisodeKey(task, "vlmpc", "language", seed),
                     _result(task, "vlmpc", seed, True, 1.0))  # fmt: skip
    assert main(["report", "--runs-dir", str(tmp_path), "--name", "now",
                 "--against", "ws-run,lh-run"]) == 0  # fmt: skip
    text = (now.path / "RESULTS.md").read_text()
    ws_part = text.split("**Against the run `ws-run`**")[1].split("**Against the run `lh-run`**")[0]
    lh_part = text.split("**Against the run `lh-run`**")[1]
    assert "| wipe_spill | language | vlmpc | 4 | 50 [15–85] | 100 [51–100] | +50 |" in ws_part
    assert "| long_horizon |" not in ws_part
    assert "| long_horizon | language | vlmpc | 4 | 0 [0–49] | 100 [51–100] | +100 |" in lh_part
    assert "| wipe_spill |" not in lh_part.split("**The paper")[0]
    assert main(["report", "--runs-dir", str(tmp_path), "--name", "now",
                 "--against", "ws-run,nowhere"]) == 2  # fmt: skip


def test_step_summary_counts_calls_hits_and_the_rules_versions() -> None:
    meta = {"backend": "local", "cache": "hit", "prompt_id": "local-rules", "prompt_version": 7}
    steps = [
        {
            "trace": {"localize": meta, "direction": {**meta, "cache": "miss"}},
            "timings": {"observe_ms": 10.0, "planner": {"predictor_ms": 700.0}},
        },
        {
            "trace": {"switch": {**meta, "prompt_id": "switch", "prompt_version": 1}},
            "timings": {"observe_ms": 30.0, "planner": {"predictor_ms": 900.0}},
        },
    ]
    out = summarise_steps(steps)
    assert (out["vlm_calls"], out["cache_hits"]) == (3, 2)
    assert out["prompts"] == ["local-rules.v7", "switch.v1"]
    assert out["latency_ms"]["observe"] == 20.0 and out["latency_ms"]["predictor"] == 800.0
