"""Per-request planner parameters: VLMPC settings and Traj-VLMPC's ``traj_<field>`` overrides."""

from __future__ import annotations

import pytest

from services.planner.episode_inputs import episode_settings
from services.planner.settings import PlannerSettings
from services.planner.traj.planner import TrajVLMPC


def test_traj_params_reach_the_traj_planner_and_leave_the_base_untouched() -> None:
    base = PlannerSettings()
    s = episode_settings(base, {"num_samples": 16, "traj_n_trajectories": 32})
    assert s.num_samples == 16 and s.traj_params == {"n_trajectories": 32}
    assert TrajVLMPC(s).cfg.n_trajectories == 32
    assert TrajVLMPC(base).cfg.n_trajectories != 32 and base.traj_params == {}


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"traj_nope": 1}, "not accepted: traj_nope"),
        ({"traj_params": {}}, "not accepted: traj_params"),
        ({"traj_n_trajectories": 0}, "n_trajectories"),
        ({"runs_dir": "/"}, "not accepted: runs_dir"),
        ({"instance": "other:1"}, "not accepted: instance"),
    ],
)
def test_bad_params_are_refused(params: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        episode_settings(PlannerSettings(), params)
