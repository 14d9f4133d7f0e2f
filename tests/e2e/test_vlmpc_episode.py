"""End to end: the four services as real processes on loopback; a VLMPC episode makes progress.

The planner drives the sim through the gateway's ``local`` backend and the trained predictor;
progress is measured with the sim's ground truth (evaluation only): the distance from the
end effector to the instructed button shrinks over a few ``/step`` calls.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from services.common.planner_api import EpisodeCreate, PlannerClient
from services.common.sim_api import SimClient
from services.launcher import Stack

PORTS = {"planner": 18000, "vlm_gateway": 18001, "predictor": 18002, "sim": 18003}
STEPS = 6


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    runs = tmp_path_factory.mktemp("runs")
    env = {"PLANNER_RUNS_DIR": str(runs), "GATEWAY_BACKEND": "local"}
    with Stack(ports=PORTS, env=env, log_dir=runs / "logs", ready_timeout_s=180) as s:
        yield s


def _target(instruction: str, classes: list[str]) -> str:
    named = [c for c in classes if c.replace("_", " ") in instruction.lower()]
    assert len(named) == 1, (instruction, classes)
    return named[0]


@pytest.mark.slow
async def test_vlmpc_episode_moves_the_gripper_to_the_button(stack: Stack) -> None:
    urls = stack.urls()
    async with PlannerClient(urls["planner"]) as planner, SimClient(urls["sim"]) as sim:
        ep = await planner.create_episode(
            EpisodeCreate(
                task="push_button",
                method="vlmpc",
                seed=2,
                max_steps=STEPS,
                params={"num_samples": 32, "horizon": 3},
            )
        )

        async def distance() -> float:
            gt = await sim.ground_truth(ep.env_id)
            target = gt.positions_m[_target(ep.instruction, sorted(gt.positions_m))]
            return float(np.linalg.norm(np.subtract(gt.ee_position_m, target)))

        d = [await distance()]
        for _ in range(STEPS):
            r = await planner.step(ep.id)
            d.append(await distance())
            assert r.timings.planner["predictor_ms"] > 0  # the model, not the oracle
            if r.done:
                break
        # measurable progress: at least 5 cm closer (each step moves at most 5 cm)
        assert d[-1] < d[0] - 0.05, d
        trace = await planner.trace(ep.id)
        assert len(trace.steps) == len(d) - 1
        assert all(s["vlm"]["localize"]["result"]["sub_goal"] for s in trace.steps)
        gif = await planner.video(ep.id)
        assert gif[:6] == b"GIF89a"
        status = await planner.status(ep.id)
        assert (Path(status.outputs) / "trace.json").is_file()
