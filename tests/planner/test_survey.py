"""The survey of O_0 (``PLANNER_SURVEY``): every sub-task's sub-goal located on the first step, and
a sub-goal hidden when its sub-task begins taken from it."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from services.common.codecs import decode_png, encode_png
from services.common.gateway_api import LocalizeRequest, LocalizeResult, SubTask
from services.common.planner_api import PlanRequest
from services.common.schemas import Box
from services.planner.vlmpc import recalled_points, surveyed_sub_goal
from tests.planner.conftest import LocalStack

SMALL = {"num_samples": 8, "horizon": 2}


def _place(sub_goal: Box | None, name: str = "plate") -> LocalizeResult:
    return LocalizeResult(
        end_effector=Box(x1=0, y1=0, x2=4, y2=4, label="gripper"), sub_goal=sub_goal,
        sub_goal_name=name, subtask_index=1, num_subtasks=2,
        subtask=SubTask(verb="place", target="peach", destination=name),
    )  # fmt: skip


def test_a_hidden_sub_goal_is_taken_from_the_survey_with_its_height_on_o0() -> None:
    plate = Box(x1=20, y1=30, x2=40, y2=44, label="plate")
    state = {"survey": {"plate": {"box": plate.model_dump(mode="json"), "z": 0.012}}}
    loc, z = surveyed_sub_goal(_place(None), state)
    assert loc.sub_goal == plate and z == 0.012
    seen = Box(x1=21, y1=30, x2=41, y2=44, label="plate")  # φC sees it: its own box stands
    loc, z = surveyed_sub_goal(_place(seen), state)
    assert loc.sub_goal == seen and z is None
    loc, z = surveyed_sub_goal(_place(None, name="bowl"), state)  # never surveyed
    assert loc.sub_goal is None and z is None
    loc, z = surveyed_sub_goal(_place(None), {})  # the survey off
    assert loc.sub_goal is None and z is None


async def test_the_first_step_surveys_every_sub_goal_and_later_steps_do_not(
    local_stack: LocalStack,
) -> None:
    pc, sim, gw = local_stack.planner, local_stack.sim, local_stack.gateway
    env = await sim.create("long_horizon", seed=45)
    task = (await sim.goal(env.env_id)).model_copy(update={"goal_image": None})  # language
    req = PlanRequest(
        observation=env.observation, task=task, method="vlmpc-oracle", seed=1,
        env_id=env.env_id, params={**SMALL, "survey": True},
    )  # fmt: skip
    first = await pc.plan(req)
    survey = first.state["survey"]
    # "place the peach on the plate, then wipe up the spill": pick, place, pick, wipe
    assert set(survey) == {"peach", "plate", "towel", "spill"}
    assert "gateway.survey_ms" in first.trace["timings_ms"]
    obs = env.observation
    asked = LocalizeRequest(
        image=obs.rgb, instruction=task.instruction, task=task.task, depth=obs.depth,
        intrinsics=obs.intrinsics, world_T_cam=obs.world_T_cam, subtask_index=1,
    )  # fmt: skip
    plate = (await gw.localize(asked)).result
    assert plate.sub_goal_name == "plate" and plate.sub_goal is not None
    assert Box.model_validate(survey["plate"]["box"]) == plate.sub_goal
    heights = np.array([v["z"] for v in survey.values()])
    assert np.all(np.isfinite(heights)) and np.all(np.abs(heights - heights.mean()) < 0.05)
    # the next step carries the survey in its state and asks nothing more
    again = await pc.plan(req.model_copy(update={"state": first.state}))
    assert again.state["survey"] == survey and "gateway.survey_ms" not in again.trace["timings_ms"]
    assert not again.trace["sub_goal_surveyed"]  # φC sees the peach itself
    off = await pc.plan(req.model_copy(update={"params": {**SMALL, "survey": False}}))
    assert "survey" not in off.state and "gateway.survey_ms" not in off.trace["timings_ms"]
    prior = await pc.plan(req.model_copy(update={"method": "vlmpc-prior"}))
    assert "survey" not in prior.state  # no candidates to cost: nothing to survey for


async def test_a_sub_goal_hidden_on_o_t_is_costed_at_its_surveyed_box_and_height(
    local_stack: LocalStack,
) -> None:
    pc, sim = local_stack.planner, local_stack.sim
    env = await sim.create("long_horizon", seed=45)
    task = (await sim.goal(env.env_id)).model_copy(update={"goal_image": None})
    req = PlanRequest(
        observation=env.observation, task=task, method="vlmpc-oracle", seed=1,
        env_id=env.env_id, params={**SMALL, "survey": True},
    )  # fmt: skip
    survey = (await pc.plan(req)).state["survey"]
    # O_t with the peach (the first sub-task's sub-goal) painted over by the table around it
    rgb = decode_png(env.observation.rgb).copy()
    b = survey["peach"]["box"]
    x1, y1, x2, y2 = (int(v) for v in (b["x1"] - 3, b["y1"] - 3, b["x2"] + 4, b["y2"] + 4))
    ring = np.concatenate(
        [rgb[y1 - 2 : y1, x1:x2].reshape(-1, 3), rgb[y2 : y2 + 2, x1:x2].reshape(-1, 3)]
    )
    rgb[y1:y2, x1:x2] = np.median(ring, axis=0).astype(np.uint8)
    hidden = req.model_copy(
        update={"observation": env.observation.model_copy(update={"rgb": encode_png(rgb)})}
    )
    off = await pc.plan(hidden.model_copy(update={"params": {**SMALL, "survey": False}}))
    assert off.trace["no_cost"] and not off.trace["sub_goal_surveyed"]  # nothing to rank by
    on = await pc.plan(hidden.model_copy(update={"state": {"survey": survey}}))
    assert on.trace["sub_goal_surveyed"] and not on.trace["no_cost"]
    assert on.costs is not None and len(set(on.costs["vlm"])) > 1
    # the height is O_0's: raised by 30 cm, the same box ranks the candidates differently
    raised = {**survey, "peach": {**survey["peach"], "z": survey["peach"]["z"] + 0.3}}
    high = await pc.plan(hidden.model_copy(update={"state": {"survey": raised}}))
    assert high.costs is not None and high.costs["vlm"] != on.costs["vlm"]


async def test_recall_sends_the_surveyed_sub_goals_as_world_points(local_stack: LocalStack) -> None:
    """``recall``: from the step after the survey, φs and φC are told where each sub-goal was
    seen on O_0 — its box centre lifted to its surface height, near the object itself."""
    from services.planner.base import make_planner
    from services.planner.settings import PlannerSettings
    from services.sim.core import make_env

    pc, sim = local_stack.planner, local_stack.sim
    env = await sim.create("long_horizon", seed=45)
    task = (await sim.goal(env.env_id)).model_copy(update={"goal_image": None})
    req = PlanRequest(
        observation=env.observation, task=task, method="vlmpc-oracle", seed=1,
        env_id=env.env_id, params={**SMALL, "survey": True, "recall": True},
    )  # fmt: skip
    state = (await pc.plan(req)).state
    points = recalled_points(state, env.observation.camera())
    truth = make_env("long_horizon", seed=45)
    try:
        where = truth.object_positions()
    finally:
        truth.close()
    assert set(points) == {"peach", "plate", "towel", "spill"}
    for name in ("peach", "plate", "towel"):
        assert np.hypot(*(np.array(points[name]) - where[name])[:2]) < 0.03, name
    planner = make_planner("vlmpc", PlannerSettings(recall=True))
    ctx = SimpleNamespace(observation=env.observation, task=task, state=state,
                          camera=env.observation.camera())  # fmt: skip
    assert planner._request_fields(ctx)["recalled"] == points
    off = make_planner("vlmpc", PlannerSettings())
    assert off._request_fields(ctx)["recalled"] == {}
