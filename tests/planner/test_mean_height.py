"""``mean_height_verbs``: in a wipe the sampling mean goes to φC's aim height (the towel swept
at 1.2 cm) and holds it over the horizon, not φs's sign of the way down to the spill's
surface at every step."""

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


def test_the_mean_sequence_goes_to_the_aim_height_and_holds_it() -> None:
    mu = torch.tensor([0.02, -0.02, -0.02, 0.0, 0.0, 0.01, 1.0])
    near = cs.hold_height_path(mu, -0.011, 0.02, horizon=5)
    assert near.shape == (5, 7)
    assert torch.allclose(near[:, 2], torch.tensor([-0.011, 0.0, 0.0, 0.0, 0.0]))
    assert torch.allclose(near[:, [0, 1, 3, 4, 5, 6]], mu[[0, 1, 3, 4, 5, 6]].expand(5, 6))
    far = cs.hold_height_path(mu, -0.05, 0.02, horizon=5)[:, 2]  # steps of w_m, then the rest
    assert torch.allclose(far, torch.tensor([-0.02, -0.02, -0.01, 0.0, 0.0]))
    below = cs.hold_height_path(mu, 0.004, 0.02, horizon=5)[:, 2]  # below it: back up, once
    assert np.isclose(float(below[0]), 0.004) and float(below[1:].abs().max()) == 0.0
    assert np.isclose(float(mu[2]), -0.02)  # μ_t itself is left as it was


def test_candidates_spread_around_the_held_height_not_a_climb() -> None:
    """Candidate 0 is the mean sequence; the others' summed height steps centre on the way to
    the aim (7 mm up), where one [7] mean for all T would centre them on 5 × 7 mm."""
    mu = torch.tensor([0.0, -0.02, 0.0, 0.0, 0.0, 0.0, 1.0])
    cfg = cs.SamplingConfig(
        num_samples=512, horizon=5, sigma=(0.005,) * 6, max_step_m=0.05, max_rot_rad=0.25
    )
    seq = cs.sample_sequences(cs.hold_height_path(mu, 0.007, 0.02, 5), cfg, torch.Generator())
    climb = seq[:, :, 2].sum(dim=1)
    assert np.isclose(float(climb[0]), 0.007, atol=1e-7)
    assert abs(float(climb.mean()) - 0.007) < 0.003  # σ of the sum ≈ 1.6 cm / √512 ≈ 0.7 mm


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
    # the executed sequence is the mean's: at the aim after its first step, held there
    assert np.isclose(sum(a[2] for a in on.trace["sequence"]), way, atol=1e-5)
    assert np.allclose([a[2] for a in off.trace["sequence"]], -0.02, atol=1e-6)
