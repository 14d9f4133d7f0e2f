"""The stack mode's ``--rollouts`` entries: predictor env and per-episode planner settings."""

from __future__ import annotations

import pytest

from bench.planner_bench import episode_params, predictor_env


def test_rollout_entry_splits_into_predictor_env_and_episode_params() -> None:
    spec = "fast@2+vlm_cost_space=image+w_moved=0.5"
    assert predictor_env(spec) == {"PREDICTOR_ROLLOUT": "fast", "PREDICTOR_SHARDS": "2"}
    assert episode_params(spec) == {"vlm_cost_space": "image", "w_moved": "0.5"}


def test_plain_rollout_is_in_process_and_overrides_nothing() -> None:
    assert predictor_env("reference") == {"PREDICTOR_ROLLOUT": "reference", "PREDICTOR_SHARDS": "1"}
    assert episode_params("reference") == {}


def test_setting_without_value_is_refused() -> None:
    with pytest.raises(SystemExit, match="not KEY=VALUE"):
        episode_params("fast+vlm_cost_space")
