"""``mean_height_verbs``: in a wipe the sampling mean's height step goes to φC's aim height
(the towel swept at 1.2 cm), not φs's sign of the way down to the spill's surface."""

from __future__ import annotations

from pathlib import Path

import httpx
import numpy as np
import torch

from services.common.planner_api import PlannerClient, PlanRequest
from services.common.schemas import TaskSpec
from services.planner import conditional_sampling as cs
from services.planner.app import create_app
from services.planner.settings import PlannerSettings
from services.sim.core import make_env
from services.sim.expert import make_expert
from tests.planner.conftest import LocalStack


def test_the_height_step_is_the_way_to_the_aim_clipped_to_w_m() -> None:
    mu = torch.tensor([0.02, -0.02, -0.02, 0.0, 0.0, 0.01, 1.0])
    near = cs.hold_height(mu, -0.011, 0.02)
    assert torch.allclose(near, torch.tensor([0.02, -0.02, -0.011, 0.0, 0.0, 0.01, 1.0]))
    assert np.isclose(float(cs.hold_height(mu, -0.3, 0.02)[2]), -0.02)  # far above: a step
    assert np.isclose(float(cs.hold_height(mu, 0.004, 0.02)[2]), 0.004)  # below it: back up
    assert np.isclose(float(mu[2]), -0.02)  # μ_t itself is left as it was


def _towel_lowered_to_the_spill(seed: int, z_m: float = 0.025) -> tuple[object, str]:
    """The expert picks the towel and carries it over the spill's near side; then the hand is
    lowered to ``z_m``, short of the sweep's height."""
    env = make_env("wipe_spill", seed=seed)
    expert = make_expert(env)
    try:
        for _ in range(400):
            env.act(expert.act())
            # the last three legs: down to the sweep's height, across and back
            if env.task.towel_grasped() and expert.leg >= len(expert.plan) - 3:
                for _ in range(5):
                    z = float(env.ee_position()[2])
                    env.act(np.array([0, 0, max(-0.04, z_m - z), 0, 0, 0, 1.0]))
                return env.observe(), env.task.instruction
        raise AssertionError("the expert did not carry the towel over")
    finally:
        env.close()


async def test_a_wipe_steps_to_the_aim_height_where_phi_s_heads_for_the_surface(
    local_stack: LocalStack, tmp_path: Path
) -> None:
    """vlmpc-prior executes μ_t: on the defaults (the setting on) the step ends at φC's aim
    height; with it off (Eq. 2 as written), φs's dz = −1 takes a full w_m step down (to the
    workspace floor)."""
    obs, instruction = _towel_lowered_to_the_spill(seed=2)
    task = TaskSpec(task="wipe_spill", instruction=instruction)
    req = PlanRequest(observation=obs, task=task, method="vlmpc-prior", seed=0)
    on = await local_stack.planner.plan(req)
    settings = PlannerSettings(runs_dir=tmp_path / "runs", mean_height_verbs=())
    app = create_app(settings, local_stack.clients)
    async with (
        app.router.lifespan_context(app),
        PlannerClient("http://planner", transport=httpx.ASGITransport(app)) as planner,
    ):
        off = await planner.plan(req)
    loc = on.trace["vlm"]["localize"]["result"]
    assert loc["subtask"]["verb"] == "wipe" and loc["aim_m"] is not None
    ee_z = float(obs.ee_pose.position_m[2])
    way = float(loc["aim_m"][2]) - ee_z
    assert -0.02 < way < -0.005, (ee_z, loc["aim_m"])  # nearer than a step, above the aim
    assert off.trace["vlm"]["direction"]["result"]["dz"] == -1
    assert np.isclose(off.actions[0][2], -0.02, atol=1e-6)  # a full step: past the aim
    assert np.isclose(on.actions[0][2], way, atol=1e-5)
    assert np.allclose(on.actions[0][:2], off.actions[0][:2])  # only the height changes
