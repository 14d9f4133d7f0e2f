"""traj-vlmpc served by the real processes: sim, gateway and planner on loopback (no predictor:
Traj-VLMPC does not use one). ``python -m services.planner`` must load the plug-in by itself."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from services.common.planner_api import EpisodeCreate, PlannerClient
from services.launcher import Stack

PORTS = {"planner": 18410, "vlm_gateway": 18411, "sim": 18413}


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    runs: Path = tmp_path_factory.mktemp("traj_runs")
    env = {"PLANNER_RUNS_DIR": str(runs), "GATEWAY_BACKEND": "local"}
    with Stack(ports=PORTS, env=env, log_dir=runs / "logs", ready_timeout_s=180) as s:
        yield s


@pytest.mark.slow
async def test_put_in_bowl_episode_over_http(stack: Stack) -> None:
    async with PlannerClient(stack.urls()["planner"]) as pc:
        ep = await pc.create_episode(
            EpisodeCreate(task="put_in_bowl", method="traj-vlmpc", seed=5, max_steps=30)
        )
        while not (r := await pc.step(ep.id)).done:
            pass
        assert r.status == "success"
        steps = (await pc.trace(ep.id)).steps
        phases = [t.get("phase") for t in steps]
        # grasp, then place: the gripper closes before it opens, both sub-tasks ran in order
        assert phases.index("close") < phases.index("open")
        assert [t.get("subtask_index") for t in steps if "subtask_index" in t] == sorted(
            t["subtask_index"] for t in steps if "subtask_index" in t
        )
        assert len(await pc.video(ep.id)) > 1000
