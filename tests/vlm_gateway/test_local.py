"""The local backend: instruction parser, colour segmentation on sim renders, rules, endpoints."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from services.common.codecs import decode_png, encode_npy_b64, encode_png
from services.common.gateway_api import LocalizeResponse, SubTask
from services.sim.core import TASKS, make_env
from services.sim.tasks import BENCHMARK_TASKS
from services.vlm_gateway import rules
from services.vlm_gateway.scene import Vocabulary, parse_instruction
from services.vlm_gateway.segment import ColourSegmenter
from tests.vlm_gateway.conftest import gateway, png, request, scene_image

VOCAB = Vocabulary.load()


def _st(*items: tuple[str, str, str | None]) -> list[tuple[str, str, str | None]]:
    return list(items)


@pytest.mark.parametrize(
    ("text", "task", "want"),
    [
        ("put the orange cube in the blue bowl", "put_in_bowl",
         _st(("pick", "cube", None), ("place", "cube", "bowl"))),
        ("push the red button", "push_button", _st(("push", "red_button", None))),
        ("push the flat block off the table without moving the upright block", "push_off_table",
         _st(("push", "flat_block", "off_table"))),
        ("move the green block to the top left corner of the board", "move_to_area",
         _st(("reach", "block", None), ("push", "block", "board:top_left"))),
        ("wipe the spill with the towel, avoid the bottle", "wipe_spill",
         _st(("pick", "towel", None), ("wipe", "towel", "spill"))),
        ("put the peach on the plate and then clean the spill", "long_horizon",
         _st(("pick", "peach", None), ("place", "peach", "plate"), ("pick", "towel", None),
             ("wipe", "towel", "spill"))),
        ("grasp the cube and put it in the bowl", "put_in_bowl",
         _st(("pick", "cube", None), ("place", "cube", "bowl"))),
    ],
)  # fmt: skip
def test_parser_decomposes_instructions(text: str, task: str, want: list[tuple]) -> None:
    got_task, subtasks = parse_instruction(text, VOCAB)
    assert got_task == task
    assert [(s.verb, s.target, s.destination) for s in subtasks] == want


def test_parser_reads_avoid_clauses() -> None:
    _, subtasks = parse_instruction("wipe the spill with the towel, avoid the bottle", VOCAB)
    assert all(s.avoid == ["bottle"] for s in subtasks)
    _, subtasks = parse_instruction(
        "push the flat block off the table without moving the upright block", VOCAB
    )
    assert subtasks[0].avoid == ["upright_block"]


def test_parser_understands_every_sim_instruction_template() -> None:
    for name, task in TASKS.items():
        if name in BENCHMARK_TASKS:
            continue  # a clause per object: their instructions are checked on their own
        obstacles = getattr(task, "obstacles", ())
        for template in task.templates:
            text = template.replace("{c}", "green").format(area="top right corner")
            if obstacles:  # the obstructed variants name what stands in the way
                text += " without touching the " + " or the ".join(obstacles)
            got, subtasks = parse_instruction(text, VOCAB)
            assert got == name, text
            assert subtasks, text
            assert all(set(obstacles) <= set(s.avoid) for s in subtasks), text


def test_segmentation_matches_sim_ground_truth() -> None:
    seg = ColourSegmenter(VOCAB)
    for name in TASKS:
        env = make_env(name, seed=7, image_size=(96, 96))
        try:
            rgb, _ = env.render()
            truth = env.ground_truth_boxes()
        finally:
            env.close()
        found = seg.detect(rgb, VOCAB.scene(name))
        for cls, box in truth.items():
            assert cls in found, (name, cls)
            x1, y1, x2, y2 = found[cls].box
            iou = box.iou(type(box)(x1=x1, y1=y1, x2=x2, y2=y2))
            assert iou > 0.85, (name, cls, iou)


def test_segmentation_of_shaded_flat_colours() -> None:
    img = scene_image(parts={"cube": (10, 10, 19, 25), "gripper": (40, 5, 60, 15)})
    found = ColourSegmenter(VOCAB).detect(img, ("gripper", "cube", "bowl"))
    assert set(found) == {"gripper", "cube"}
    assert found["cube"].box == (10, 10, 19, 25)
    assert found["gripper"].box == (40, 5, 60, 15)


def _state(**centres: tuple[float, float, float]) -> rules.SceneState:
    from services.common.schemas import Box

    boxes = {k: Box(x1=20 * i, y1=0, x2=20 * i + 5, y2=5, label=k) for i, k in enumerate(centres)}
    return rules.SceneState(boxes=boxes, centres={k: np.array(v) for k, v in centres.items()})


def test_next_sub_goal_advances_when_the_object_is_held() -> None:
    plan = [
        SubTask(verb="pick", target="cube"),
        SubTask(verb="place", target="cube", destination="bowl"),
    ]
    p = rules.RuleParams()
    far = _state(gripper=(0.5, 0, 0.3), cube=(0.6, 0.1, 0.02), bowl=(0.4, -0.1, 0.03))
    assert rules.current_subtask(plan, 0, far, p) == 0
    held = _state(gripper=(0.5, 0, 0.3), cube=(0.5, 0.0, 0.27), bowl=(0.4, -0.1, 0.03))
    assert rules.current_subtask(plan, 0, held, p) == 1
    held.hints["gripper_closed"] = False  # at the cube with open fingers: not held yet
    assert rules.current_subtask(plan, 0, held, p) == 0
    far.hints["grasped"] = True  # the caller's hint wins over the geometry
    assert rules.current_subtask(plan, 0, far, p) == 1
    assert rules.sub_goal_of(plan[1]) == "bowl"


def test_a_placed_object_means_the_pick_is_behind_us() -> None:
    from services.common.schemas import Box

    plan = [
        SubTask(verb="pick", target="cube"),
        SubTask(verb="place", target="cube", destination="bowl"),
    ]
    boxes = {
        "gripper": Box(x1=0, y1=0, x2=10, y2=10),
        "cube": Box(x1=52, y1=52, x2=58, y2=58),
        "bowl": Box(x1=40, y1=40, x2=70, y2=70),
    }
    s = rules.SceneState(boxes=boxes)  # 2-D only: no depth sent
    assert rules.current_subtask(plan, 0, s, rules.RuleParams()) == 1


def test_an_object_let_go_in_its_destination_is_placed_while_the_fingers_are_beside_it() -> None:
    from services.common.schemas import Box

    plan = [
        SubTask(verb="pick", target="peach"),
        SubTask(verb="place", target="peach", destination="plate"),
        SubTask(verb="pick", target="towel"),
    ]
    boxes = {
        "gripper": Box(x1=48, y1=40, x2=56, y2=50),
        "peach": Box(x1=50, y1=50, x2=58, y2=58),
        "plate": Box(x1=40, y1=44, x2=70, y2=66),
        "towel": Box(x1=5, y1=5, x2=15, y2=15),
    }
    centres = {"gripper": (0.42, 0.2, 0.026), "peach": (0.43, 0.2, 0.03), "plate": (0.43, 0.2, 0.0)}
    s = rules.SceneState(boxes=boxes, centres={k: np.array(v) for k, v in centres.items()})
    p = rules.RuleParams()
    s.hints.update(gripper_closed=True, grasped=True)  # still holding it over the plate
    assert rules.current_subtask(plan, 0, s, p) == 1
    s.hints.update(gripper_closed=False, grasped=False)  # opened: it is placed, not to pick again
    assert rules.current_subtask(plan, 0, s, p) == 2


def test_long_horizon_progress_with_the_grasped_hint() -> None:
    _, plan = parse_instruction("put the peach on the plate and then clean the spill", VOCAB)
    p = rules.RuleParams()
    s = _state(gripper=(0.5, 0, 0.2), peach=(0.5, 0.0, 0.18), plate=(0.6, -0.2, 0.0),
               towel=(0.4, 0.2, 0.0), spill=(0.6, 0.2, 0.0))  # fmt: skip
    s.hints["grasped"] = True  # carrying the peach: place it next, not wipe
    assert rules.current_subtask(plan, 0, s, p) == 1
    s.boxes["peach"] = s.boxes["plate"].model_copy()  # the peach now lies on the plate
    s.centres["peach"] = np.array([0.6, -0.2, 0.02])
    s.hints["grasped"] = False
    assert rules.current_subtask(plan, 0, s, p) == 2  # go and take the towel
    s.hints["grasped"] = True
    assert rules.current_subtask(plan, 0, s, p) == 3  # towel in hand: wipe the spill


def test_switch_weights() -> None:
    button = [SubTask(verb="push", target="red_button")]
    pick_place = [
        SubTask(verb="pick", target="cube"),
        SubTask(verb="place", target="cube", destination="bowl"),
    ]
    push_off = [
        SubTask(verb="push", target="flat_block", destination="off_table", avoid=["upright_block"])
    ]
    assert rules.switch_weight(button, 0, has_goal=True)[0] == 0.5
    assert rules.switch_weight(button, 0, has_goal=False)[0] == 0.0
    assert rules.switch_weight([], 0, has_goal=True)[0] == 1.0
    assert rules.switch_weight(pick_place, 0, has_goal=True)[0] == 0.0
    assert rules.switch_weight(pick_place, 1, has_goal=True)[0] == 0.5
    assert rules.switch_weight(push_off, 0, has_goal=True)[0] == 0.5
    # a wipe, the last sub-task too, is scored by the VLM cost alone (v18)
    wipe = [
        SubTask(verb="pick", target="towel"),
        SubTask(verb="wipe", target="towel", destination="spill"),
    ]
    assert rules.switch_weight(wipe, 0, has_goal=True)[0] == 0.0
    w, why = rules.switch_weight(wipe, 1, has_goal=True)
    assert w == 0.0 and "wipe" in why
    assert rules.switch_weight(wipe[1:], 0, has_goal=True)[0] == 0.0


def test_direction_points_from_the_end_effector_to_the_sub_goal_in_3d() -> None:
    p = rules.RuleParams()
    press = SubTask(verb="push", target="red_button")
    # far from the button: travel at hover height, fingers closed
    s = _state(gripper=(0.5, 0.0, 0.30), red_button=(0.6, -0.1, 0.03))
    d = rules.direction(press, "red_button", s, p, None)
    assert (d.dx, d.dy, d.dz, d.g) == (1, -1, -1, 1)
    s = _state(gripper=(0.5, 0.0, 0.10), red_button=(0.6, -0.1, 0.03))
    assert rules.direction(press, "red_button", s, p, None).dz == 0  # at hover height
    # over the cap, even with the fingertips already at the cap's centre: keep pushing down
    s = _state(gripper=(0.6, -0.1, 0.035), red_button=(0.6, -0.1, 0.03))
    d = rules.direction(press, "red_button", s, p, None)
    assert (d.dx, d.dy, d.dz, d.g) == (0, 0, -1, 1)


def test_pick_descends_over_the_target_and_closes_at_its_height() -> None:
    p = rules.RuleParams()
    pick = SubTask(verb="pick", target="cube")
    s = _state(gripper=(0.5, 0.0, 0.10), cube=(0.6, -0.1, 0.02))
    d = rules.direction(pick, "cube", s, p, None)
    assert (d.dx, d.dy, d.dz, d.g) == (1, -1, 0, 0)  # 8 cm hover: level, open
    s = _state(gripper=(0.6, -0.1, 0.10), cube=(0.6, -0.1, 0.02))
    d = rules.direction(pick, "cube", s, p, None)
    assert (d.dx, d.dy, d.dz, d.g) == (0, 0, -1, 0)
    s = _state(gripper=(0.6, -0.1, 0.045), cube=(0.6, -0.1, 0.02))
    assert rules.direction(pick, "cube", s, p, None).g == 0  # 2.5 cm above: not yet
    s = _state(gripper=(0.61, -0.1, 0.03), cube=(0.6, -0.1, 0.02))
    assert rules.direction(pick, "cube", s, p, None).g == 1


def test_a_pick_target_hidden_under_the_gripper_is_grasped_from_above() -> None:
    p = rules.RuleParams()
    plan = [SubTask(verb="pick", target="cube")]
    s = _state(gripper=(0.6, -0.1, 0.09))
    assert rules.fill_occluded(plan, s) == ["cube"] and s.hidden == {"cube"}
    d = rules.direction(plan[0], "cube", s, p, None)
    assert (d.dx, d.dy, d.dz, d.g) == (0, 0, -1, 0)  # down with open fingers
    s = _state(gripper=(0.6, -0.1, 0.028))
    rules.fill_occluded(plan, s)
    d = rules.direction(plan[0], "cube", s, p, None)
    assert (d.dx, d.dy, d.dz, d.g) == (0, 0, 0, 1)  # at grasp height: close


def test_a_pick_target_recalled_far_from_the_gripper_is_gone_to_not_grasped_under_it() -> None:
    """Just after a place the arm can hide the towel still to pick: the caller's recalled point
    (where it saw the towel before) is where the pick goes, not down onto the plate."""
    p = rules.RuleParams()
    plan = [SubTask(verb="pick", target="towel")]
    s = _state(gripper=(0.64, -0.09, 0.09))
    far = {"towel": [0.51, -0.19, 0.006]}
    assert rules.fill_occluded(plan, s, None, p, far) == [] and not s.hidden
    assert np.allclose(s.centres["towel"], far["towel"])
    d = rules.direction(plan[0], "towel", s, p, None)
    assert (d.dx, d.dy, d.g) == (-1, -1, 0)  # over to it, fingers open
    s = _state(gripper=(0.53, -0.17, 0.09))  # recalled within reach of the fingers: under them
    assert rules.fill_occluded(plan, s, None, p, far) == ["towel"]
    d = rules.direction(plan[0], "towel", s, p, None)
    assert (d.dx, d.dy, d.dz, d.g) == (0, 0, -1, 0)
    s = _state(gripper=(0.64, -0.09, 0.09), towel=(0.60, -0.05, 0.006))  # seen: the image wins
    rules.fill_occluded(plan, s, None, p, far)
    assert np.allclose(s.centres["towel"], [0.60, -0.05, 0.006])


async def test_a_recalled_pick_target_through_the_api() -> None:
    """On a sim scene with the cube painted out: without ``recalled`` φs goes straight down
    (the cube is taken to be under the gripper), with the cube's point recalled it heads over
    to it; a recalled point that is not 3 numbers is a 422. The remote prompts say it too."""
    from services.vlm_gateway.handlers import _recalled_sentence

    env = make_env("put_in_bowl", seed=3, image_size=(128, 128))
    try:
        obs, cube = env.observe(), env.object_positions()["cube"]
        box = env.ground_truth_boxes()["cube"]
    finally:
        env.close()
    img = decode_png(obs.rgb)
    x1, y1, x2, y2 = (int(v) for v in (box.x1 - 2, box.y1 - 2, box.x2 + 3, box.y2 + 3))
    img[y1:y2, x1:x2] = img[y2 + 2, x1]  # the table just below it
    rgb = png(img)
    extra = {
        "depth": obs.depth, "intrinsics": obs.intrinsics, "world_T_cam": obs.world_T_cam,
        "task": "put_in_bowl", "achieved": [{"grasped": False, "gripper_closed": False}],
    }  # fmt: skip
    offset = np.array(cube) - np.array(obs.ee_pose.position_m)
    assert np.hypot(*offset[:2]) > rules.RuleParams().recall_far_m
    async with gateway() as (_, client):
        blind = (await client.post("/v1/direction", json=request(rgb, **extra))).json()["result"]
        body = request(rgb, recalled={"cube": cube}, **extra)
        r = await client.post("/v1/direction", json=body)
        bad = await client.post("/v1/direction", json=request(rgb, recalled={"cube": [1.0]}))
    assert (blind["dx"], blind["dy"], blind["dz"]) == (0, 0, -1), blind["reasoning"]
    assert r.status_code == 200, r.text
    d = r.json()["result"]
    for axis, key in ((0, "dx"), (1, "dy")):
        if abs(offset[axis]) > 0.03:
            assert d[key] == int(np.sign(offset[axis])), (key, offset, d)
    assert bad.status_code == 422 and bad.headers["content-type"].startswith(
        "application/problem+json"
    )
    assert _recalled_sentence({}) == ""
    assert "cube at (0.510, -0.190, 0.006)" in _recalled_sentence({"cube": [0.51, -0.19, 0.006]})


def _sim_scene(task: str, seed: int) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """A sim scene's observation, its objects' positions, and the depth fields of a request."""
    env = make_env(task, seed=seed, image_size=(128, 128))
    try:
        obs, positions = env.observe(), env.object_positions()
    finally:
        env.close()
    extra = {
        "depth": obs.depth,
        "intrinsics": obs.intrinsics,
        "world_T_cam": obs.world_T_cam,
        "task": task,
    }
    return obs, positions, extra


async def test_localize_and_direction_on_a_sim_scene_with_depth() -> None:
    obs, positions, extra = _sim_scene("put_in_bowl", 3)
    async with gateway() as (_, client):
        r = await client.post("/v1/localize", json=request(obs.rgb, **extra))
        assert r.status_code == 200, r.text
        loc = LocalizeResponse.model_validate(r.json())
        assert loc.result.sub_goal_name == "cube" and loc.result.subtask_index == 0
        assert loc.result.end_effector is not None and loc.result.missing == []
        r = await client.post(
            "/v1/localize", json=request(obs.rgb, achieved=[{"grasped": True}], **extra)
        )
        assert (
            r.json()["result"]["sub_goal_name"] == "bowl"
            and r.json()["result"]["subtask_index"] == 1
        )
        r = await client.post("/v1/direction", json=request(obs.rgb, **extra))
        d = r.json()["result"]
    offset = np.array(positions["cube"]) - np.array(obs.ee_pose.position_m)
    for axis, key in ((0, "dx"), (1, "dy")):
        if abs(offset[axis]) > 0.03:
            assert d[key] == int(np.sign(offset[axis])), (key, offset, d)


async def test_interference_lists_the_other_objects() -> None:
    env = make_env("push_off_table", seed=1, image_size=(96, 96))
    try:
        rgb, _ = env.render()
    finally:
        env.close()
    async with gateway() as (_, client):
        r = await client.post(
            "/v1/localize", json=request(encode_png(rgb), "push the flat block off the table")
        )
    res = r.json()["result"]
    assert res["sub_goal_name"] == "flat_block"
    assert [b["label"] for b in res["interference"]] == ["upright_block"]


async def test_a_push_off_the_table_answers_the_block_and_its_way_off() -> None:
    """φC with depth for a push off the table: ``moved`` is the block, ``destination_m`` a point
    past a side edge of the table, abreast of the block."""
    obs, positions, extra = _sim_scene("push_off_table", 1)
    block = np.array(positions["flat_block"])
    async with gateway() as (_, client):
        body = request(obs.rgb, "push the flat block off the table", **extra)
        r = await client.post("/v1/localize", json=body)
    assert r.status_code == 200, r.text
    res = LocalizeResponse.model_validate(r.json()).result
    p = rules.RuleParams()
    assert res.moved is not None and res.moved.label == "flat_block"
    assert res.destination_m is not None
    x, y, _ = res.destination_m
    assert abs(y) == pytest.approx(p.table_y_m[1] + p.off_table_m) and abs(x - block[0]) < 0.03


async def test_switch_with_a_goal_image_and_no_instruction(image_b64: str) -> None:
    # G: the cube drawn inside the bowl; the plan is pick cube, place cube -> bowl
    inside = {"bowl": (80, 60, 109, 89), "cube": (88, 68, 100, 80), "gripper": (50, 20, 61, 39)}
    goal = png(scene_image(parts=inside))
    async with gateway() as (_, client):
        r = await client.post("/v1/switch", json={"image": image_b64, "goal_image": goal})
        assert r.status_code == 200
        assert r.json()["result"]["w_D"] == 0.0  # picking first: the goal image would skip it
        r = await client.post("/v1/switch", json={"image": goal, "goal_image": goal})
        assert r.status_code == 200  # the cube already in the bowl: the plan holds, done
        r = await client.post("/v1/switch", json={"image": image_b64, "goal_image": image_b64})
        assert r.status_code == 422 and "no difference" in r.json()["detail"]
        r = await client.post("/v1/switch", json={"image": image_b64})
        assert r.status_code == 422


async def test_oracle_backend_uses_the_given_boxes(image_b64: str) -> None:
    boxes = {
        "gripper": {"x1": 1, "y1": 2, "x2": 3, "y2": 4},
        "cube": {"x1": 10, "y1": 10, "x2": 20, "y2": 20},
        "bowl": {"x1": 30, "y1": 30, "x2": 50, "y2": 50},
    }
    async with gateway() as (_, client):
        r = await client.post(
            "/v1/localize", json=request(image_b64, backend="oracle", oracle_boxes=boxes)
        )
        assert r.status_code == 200 and r.json()["backend"] == "oracle"
        assert r.json()["result"]["sub_goal"]["x2"] == 20
        r = await client.post("/v1/localize", json=request(image_b64, backend="oracle"))
        assert r.status_code == 422 and "oracle_boxes" in r.json()["detail"]


async def test_every_endpoint_answers_with_the_metadata(image_b64: str) -> None:
    depth = encode_npy_b64(np.ones((128, 128), np.float32))
    async with gateway() as (_, client):
        for endpoint, extra in [
            ("direction", {}),
            ("localize", {"depth": depth}),
            ("switch", {"goal_image": image_b64}),
            ("decompose", {}),
            ("detect", {"prompt": "orange cube . blue bowl . gripper"}),
        ]:
            r = await client.post(f"/v1/{endpoint}", json=request(image_b64, **extra))
            assert r.status_code == 200, (endpoint, r.text)
            body = r.json()
            assert body["backend"] == "local" and body["cache"] == "miss"
            assert {"raw", "model", "prompt_id", "prompt_version", "latency_ms"} <= set(body)
        r = await client.post(
            "/v1/detect", json=request(image_b64, prompt="orange cube . blue bowl")
        )
        assert [b["label"] for b in r.json()["result"]["boxes"]] == ["orange cube", "blue bowl"]
        assert r.json()["cache"] == "miss"  # another prompt, another key
        again = request(image_b64, prompt="orange cube . blue bowl . gripper")
        r = await client.post("/v1/detect", json=again)
        assert r.json()["cache"] == "hit"


def test_a_flat_target_is_grasped_with_the_fingertips_seen_above_it() -> None:
    p = rules.RuleParams()
    pick = SubTask(verb="pick", target="towel")
    # a towel's centre lies at the table: fingertips 3.5 cm above it are as low as they get
    s = _state(gripper=(0.6, -0.1, 0.038), towel=(0.6, -0.1, 0.003))
    assert rules.direction(pick, "towel", s, p, None).g == 1
    s = _state(gripper=(0.6, -0.1, 0.038), cube=(0.6, -0.1, 0.003 + p.flat_m))
    assert rules.direction(SubTask(verb="pick", target="cube"), "cube", s, p, None).g == 0


def test_a_flat_target_seen_by_its_top_is_grasped_at_half_its_height() -> None:
    p = rules.RuleParams()
    pick = SubTask(verb="pick", target="towel")
    # the towel's seen centre is its top surface (1.8 cm): fingertips 1.1 cm above it, within
    # the dead band, would close on its upper edge; they go on down to half its height first
    s = _state(gripper=(0.6, -0.1, 0.029), towel=(0.6, -0.1, 0.018))
    s.flat_tops["towel"] = 0.02
    d = rules.direction(pick, "towel", s, p, None)
    assert (d.dz, d.g) == (-1, 0)
    s.centres["gripper"] = np.array([0.6, -0.1, 0.012])
    d = rules.direction(pick, "towel", s, p, None)
    assert (d.dz, d.g) == (0, 1)
    # without a top (no depth for it) the seen centre is the aim, as before
    s = _state(gripper=(0.6, -0.1, 0.029), towel=(0.6, -0.1, 0.018))
    assert rules.direction(pick, "towel", s, p, None).g == 1


def test_a_push_off_the_table_gets_behind_the_object_then_pushes_to_the_nearer_edge() -> None:
    p = rules.RuleParams()
    push = SubTask(verb="push", target="flat_block", destination="off_table")
    # block near the +y edge, gripper high on the robot's side: go above the start point first
    s = _state(gripper=(0.5, 0.0, 0.25), flat_block=(0.5, 0.2, 0.01))
    d = rules.direction(push, "flat_block", s, p, None)
    assert (d.dx, d.dy, d.dz) == (0, 1, -1) and "offset" in d.reasoning
    s = _state(gripper=(0.5, 0.12, 0.02), flat_block=(0.5, 0.2, 0.01))  # 8 cm behind it
    d = rules.direction(push, "flat_block", s, p, None)
    assert (d.dx, d.dy, d.dz, d.g) == (0, 0, -1, 1)  # down below its centre, fingers closed
    s = _state(gripper=(0.5, 0.12, 0.005), flat_block=(0.5, 0.2, 0.01))
    d = rules.direction(push, "flat_block", s, p, None)
    assert (d.dx, d.dy, d.g) == (0, 1, 1)  # low enough: push
    # the same block near the -y edge is pushed the other way
    s = _state(gripper=(0.5, -0.12, 0.005), flat_block=(0.5, -0.2, 0.01))
    assert rules.direction(push, "flat_block", s, p, None).dy == -1
    # an object to avoid in the +y corridor sends the push over the other edge
    avoid = push.model_copy(update={"avoid": ["upright_block"]})
    s = _state(
        gripper=(0.5, 0.0, 0.25), flat_block=(0.5, 0.1, 0.01), upright_block=(0.52, 0.3, 0.04)
    )
    assert rules.direction(avoid, "flat_block", s, p, None).dy == 1  # go round to the +y side
    s = _state(
        gripper=(0.5, 0.18, 0.005), flat_block=(0.5, 0.1, 0.01), upright_block=(0.52, 0.3, 0.04)
    )
    assert rules.direction(avoid, "flat_block", s, p, None).dy == -1  # and push toward -y


def _board_state(gripper: tuple[float, float, float]) -> rules.SceneState:
    """A block on the board, its bottom-right area 19 cm further along +x."""
    s = _state(gripper=gripper, block=(0.47, 0.085, 0.02), board=(0.55, 0.0, 0.0))
    s.centres["board:bottom_right"] = np.array([0.66, 0.11, 0.0])
    return s


def test_a_push_to_an_area_closes_the_fingers_and_starts_from_the_near_side() -> None:
    p = rules.RuleParams()
    reach = SubTask(verb="reach", target="block")
    push = SubTask(verb="push", target="block", destination="board:bottom_right")
    plan = [reach, push]
    # low, 5 cm behind the block on the line to its area: the reach is done, the push starts
    behind = _board_state(gripper=(0.42, 0.08, 0.03))
    assert rules.current_subtask(plan, 0, behind, p) == 1
    d = rules.direction(push, push.destination, behind, p, None)
    assert (d.dx, d.g) == (1, 1)  # along the line with closed fingers: open ones straddle it
    assert rules.direction(reach, "block", behind, p, None, nxt=push).g == 1
    # as close, but past the block's centre (it slid out from before the fingers): reach again
    past = _board_state(gripper=(0.51, 0.08, 0.03))
    assert rules.current_subtask(plan, 0, past, p) == 0
    d = rules.direction(reach, "block", past, p, None, nxt=push)
    assert (d.dx, d.dz) == (-1, 1)  # back over it, to come down behind it
    # a reach with no push after it leaves the fingers open
    assert rules.direction(reach, "block", past, p, None).g == 0


def test_a_block_that_slid_from_before_the_fingers_is_pushed_from_behind_again() -> None:
    p = rules.RuleParams()
    push = SubTask(verb="push", target="block", destination="board:bottom_right")
    # low and behind it, but 5 cm to its side: the fingers would push past it
    aside = _board_state(gripper=(0.42, 0.03, 0.03))
    d = rules.direction(push, push.destination, aside, p, None)
    assert (d.dx, d.dy, d.g) == (0, 1, 1)  # sideways to the point behind it, not along the line
    lined_up = _board_state(gripper=(0.43, 0.08, 0.03))
    d = rules.direction(push, push.destination, lined_up, p, None)
    assert (d.dx, d.dy) == (1, 0)  # before the fingers: push


def test_a_block_at_the_edge_of_its_area_is_pushed_on_into_it() -> None:
    p = rules.RuleParams()
    push = SubTask(verb="push", target="block", destination="board:bottom_right")
    s = _board_state(gripper=(0.3, 0.0, 0.2))
    board = s.boxes["board"]
    area = rules.region_box(push.destination, s.boxes)
    assert area is not None and board is not None
    w = area.x2 - area.x1
    for u, done in ((area.x1 + 0.1 * w, False), ((area.x1 + area.x2) / 2, True)):
        cv = (area.y1 + area.y2) / 2
        s.boxes["block"] = s.boxes["block"].model_copy(
            update={"x1": u - 0.5, "x2": u + 0.5, "y1": cv - 0.5, "y2": cv + 0.5}
        )
        assert rules.subtask_done(push, s, p) is done, u


def test_a_pushed_block_hidden_behind_the_gripper_lies_down_the_line_of_sight() -> None:
    p = rules.RuleParams()
    plan = [
        SubTask(verb="reach", target="block"),
        SubTask(verb="push", target="block", destination="board:top_left"),
    ]
    s = _state(gripper=(0.62, -0.09, 0.07), board=(0.55, 0.0, 0.0))
    camera = np.array([1.2, 0.0, 0.6])  # in front of the robot and above, looking back at it
    assert rules.fill_occluded(plan, s, camera, p) == ["block"]
    c = s.centres["block"]
    assert c[2] == pytest.approx(p.hidden_pushed_z_m)
    ray = (s.centres["gripper"] - camera) / np.linalg.norm(s.centres["gripper"] - camera)
    assert np.allclose(np.cross(c - camera, ray), 0.0, atol=1e-9)  # on the gripper's ray
    assert c[0] < 0.62  # beyond the gripper from the camera, not under it


def test_an_area_centre_stays_on_its_surface_under_an_arm_seen_at_its_pixel() -> None:
    from types import SimpleNamespace

    from services.common.geometry import Camera, intrinsics_from_fov, look_at
    from services.vlm_gateway.handlers import _region_centres

    cam = Camera(intrinsics_from_fov(64, 64, 60.0), look_at(np.array([1.2, 0, 0.6]), np.zeros(3)))
    depth = np.full((64, 64), 1.3, np.float32)
    s = _state(gripper=(0.3, 0.0, 0.2), board=(0.55, 0.0, 0.003))
    s.boxes["board"] = s.boxes["board"].model_copy(update={"x1": 10, "y1": 20, "x2": 50, "y2": 60})
    push = SubTask(verb="push", target="block", destination="board:top_left")
    box = rules.region_box(push.destination, s.boxes)
    assert box is not None
    u, v = (round(c) for c in box.center)
    depth[v, u] = 0.5  # an arm above the area, at that pixel
    _region_centres(s, [push], SimpleNamespace(depth=depth, camera=cam))  # type: ignore[arg-type]
    point = s.centres[push.destination]
    assert point[2] == pytest.approx(0.003)
    (pu, pv), _ = cam.project(point)
    assert (pu, pv) == pytest.approx(box.center)


def test_the_callers_fingertip_height_replaces_the_seen_one() -> None:
    s = _state(gripper=(0.6, -0.1, 0.077), cube=(0.6, -0.1, 0.02))
    s.hints["ee_z_m"] = 0.008  # on the table, fingers hidden behind the cube
    rules.apply_proprioception(s)
    assert s.centres["gripper"][2] == 0.008
    assert rules.direction(
        SubTask(verb="pick", target="cube"), "cube", s, rules.RuleParams(), None
    ).g


def test_a_gripper_closed_on_nothing_opens_to_grasp_again() -> None:
    p = rules.RuleParams()
    pick = SubTask(verb="pick", target="cube")
    s = _state(gripper=(0.6, -0.1, 0.025), cube=(0.6, -0.1, 0.02))
    s.hints.update(gripper_closed=True, grasped=False)
    assert rules.direction(pick, "cube", s, p, None).g == 0
    s = _state(gripper=(0.6, -0.1, 0.025))  # the target hidden: lift to see it again
    s.hints.update(gripper_closed=True, grasped=False)
    rules.fill_occluded([pick], s)
    d = rules.direction(pick, "cube", s, p, None)
    assert (d.dz, d.g) == (1, 0)


def test_a_spill_hidden_under_the_towel_is_wiped_on_along_the_line_of_sight() -> None:
    p = rules.RuleParams()
    plan = [
        SubTask(verb="pick", target="towel"),
        SubTask(verb="wipe", target="towel", destination="spill"),
    ]
    s = _state(gripper=(0.55, 0.0, 0.01), towel=(0.55, 0.0, 0.01))
    s.hints["grasped"] = True
    camera_xy = np.array([1.2, 0.0])  # in front of the robot, looking back at it (-x)
    assert "spill" in rules.fill_occluded(plan, s, camera_xy, p)
    assert np.allclose(s.centres["spill"][:2], [0.55 - p.hidden_surface_m, 0.0])
    d = rules.direction(plan[1], "spill", s, p, None)
    assert (d.dx, d.dy, d.g) == (-1, 0, 1)


def test_a_wipe_goes_to_the_nearest_part_of_what_is_left() -> None:
    p = rules.RuleParams()
    wipe = SubTask(verb="wipe", target="towel", destination="spill")
    # the middle of the spill is wiped: two strips are left, 4.5 cm either side of the towel;
    # their common centre is where the towel already is
    ys = np.r_[np.linspace(0.03, 0.06, 10), np.linspace(-0.06, -0.03, 10)]
    pts = np.array([(0.55 + dx, y, 0.001) for y in ys for dx in np.linspace(-0.04, 0.04, 9)])
    s = _state(gripper=(0.55, 0.004, 0.012), towel=(0.55, 0.004, 0.01), spill=(0.55, 0.0, 0.001))
    assert rules.direction(wipe, "spill", s, p, None).dy == 0  # the centre alone: stuck
    s.points["spill"] = pts
    d = rules.direction(wipe, "spill", s, p, None)
    assert (d.dx, d.dy, d.dz, d.g) == (0, 1, 0, 1)  # on to the nearer strip, towel held low


def test_a_wipes_3d_aim_holds_the_towel_at_its_sweep_height() -> None:
    """φs heads for the spill's surface within its dead band; φC's aim_m says where in that
    band: the fingers' ends clear of the table. Other verbs aim at φs's offset as before."""
    p = rules.RuleParams()
    wipe = SubTask(verb="wipe", target="towel", destination="spill")
    s = _state(gripper=(0.55, 0.1, 0.006), towel=(0.55, 0.1, 0.01), spill=(0.55, 0.0, 0.001))
    s.hints["grasped"] = True
    d = rules.direction(wipe, "spill", s, p, None)
    assert (d.dy, d.dz) == (-1, 0)  # 5 mm under the aim: inside the dead band
    at = rules.aim_m(wipe, "spill", s, p)
    assert at is not None
    assert at[:2] == pytest.approx([0.55, 0.0], abs=1e-6)
    assert at[2] == pytest.approx(p.table_z_m + p.wipe_z_m)
    pick = SubTask(verb="pick", target="cube")
    s = _state(gripper=(0.5, 0.0, 0.2), cube=(0.5, 0.0, 0.02))
    assert rules.aim_m(pick, "cube", s, p)[2] == pytest.approx(0.02)


def test_an_object_hidden_under_fingers_opened_over_its_destination_was_placed() -> None:
    p = rules.RuleParams()
    plan = [
        SubTask(verb="pick", target="peach"),
        SubTask(verb="place", target="peach", destination="plate"),
        SubTask(verb="pick", target="towel"),
    ]
    s = _state(gripper=(0.5, 0.1, 0.06), plate=(0.5, 0.1, 0.01), towel=(0.6, -0.2, 0.01))
    s.boxes["plate"] = s.boxes["gripper"].model_copy(update={"label": "plate"})  # under it
    rules.fill_occluded(plan, s)
    s.hints.update(gripper_closed=True, grasped=True)  # still carrying it: not placed
    assert rules.current_subtask(plan, 0, s, p) == 1
    s.hints.update(gripper_closed=False, grasped=False)  # let go over the plate
    assert rules.current_subtask(plan, 0, s, p) == 2  # not "pick the peach" again


def test_a_felt_gripper_with_no_offset_to_go_by_gets_no_direction_not_an_error() -> None:
    # out of view, placed by proprioception, pulling a handle whose body is not seen: no joint
    # axis, so no 3-D offset, and no gripper box for the image offset either
    p = rules.RuleParams()
    pull = SubTask(verb="pull", target="drawer_handle")
    s = _state(drawer_handle=(0.6, 0.0, 0.1))
    s.hints.update(ee_x_m=0.61, ee_y_m=-0.38, ee_z_m=0.09)
    rules.apply_proprioception(s)
    assert rules.GRIPPER in s.centres and rules.GRIPPER not in s.boxes
    d = rules.direction(pull, "drawer_handle", s, p, None)
    assert (d.dx, d.dy, d.dz) == (0, 0, 0) and d.reasoning == "gripper not visible"


def test_a_gripper_out_of_view_is_steered_by_its_proprioceptive_position() -> None:
    p = rules.RuleParams()
    pick = SubTask(verb="pick", target="towel")
    s = _state(towel=(0.6, -0.25, 0.017))  # the gripper past the image's edge
    assert rules.direction(pick, "towel", s, p, None).reasoning == "gripper not visible"
    s.hints.update(ee_x_m=0.61, ee_y_m=-0.38, ee_z_m=0.09)
    rules.apply_proprioception(s)
    d = rules.direction(pick, "towel", s, p, None)
    assert (d.dx, d.dy) == (0, 1) and "offset" in d.reasoning
    seen = _state(gripper=(0.6, -0.2, 0.1), towel=(0.6, -0.25, 0.017))
    seen.hints.update(ee_z_m=0.05)
    rules.apply_proprioception(seen)  # a height alone replaces only the seen height
    assert seen.centres["gripper"].tolist() == [0.6, -0.2, 0.05]


def test_a_pick_beside_the_table_side_comes_down_over_the_object_not_beside_it() -> None:
    # toward the table's side the seen hand centre drifts sideways (here 4 cm short of the
    # fingertips): by what is seen the fingers are over the peach, by proprioception they
    # are 4 cm past it, where a finger would land on it
    p = rules.RuleParams()
    pick = SubTask(verb="pick", target="peach")
    s = _state(gripper=(0.47, 0.24, 0.06), peach=(0.487, 0.244, 0.035))
    s.tops["peach"] = 0.05
    assert rules.direction(pick, "peach", s, p, None).dy == 0
    s.hints.update(ee_x_m=0.476, ee_y_m=0.282, ee_z_m=0.06)
    rules.apply_proprioception(s)
    assert s.centres["gripper"].tolist() == [0.476, 0.282, 0.06]
    d = rules.direction(pick, "peach", s, p, None)
    assert d.dy == -1 and d.dz == 1  # back over it, at travel height, before coming down


def test_a_sphere_is_grasped_at_its_equator() -> None:
    p = rules.RuleParams()
    pick = SubTask(verb="pick", target="peach")
    # a 5 cm peach on the table: its visible upper half puts the centre 1.4 cm too high
    s = _state(gripper=(0.5, 0.1, 0.05), peach=(0.5, 0.1, 0.039))
    assert rules.direction(pick, "peach", s, p, None).g == 1  # as a box: closes at its top
    s.tops["peach"] = 0.05
    d = rules.direction(pick, "peach", s, p, None)
    assert (d.dz, d.g) == (-1, 0)  # as a sphere: on down to the equator
    s.centres["gripper"][2] = 0.028
    assert rules.direction(pick, "peach", s, p, None).g == 1
    s.tops["peach"] = 0.2  # held up in the air: its centre is where it is seen
    assert rules.grasp_z("peach", s.centres["peach"], s, p) == s.centres["peach"][2]


def test_the_aim_point_is_where_the_direction_heads_on_the_image() -> None:
    """φC's aim: the gripper's box centre moved by the image shift of φs's 3-D offset (behind
    the block at hover height first, then along the push), not the block's own centre."""
    from services.common.geometry import Camera

    p = rules.RuleParams()
    # looking straight down from 1 m above (0.5, 0): u grows with world x, v with world -y
    world_T_cam = np.array([[1, 0, 0, 0.5], [0, -1, 0, 0.0], [0, 0, -1, 1.0], [0, 0, 0, 1.0]])
    cam = Camera(K=np.array([[100.0, 0, 64], [0, 100.0, 64], [0, 0, 1]]), world_T_cam=world_T_cam)
    push = SubTask(verb="push", target="flat_block", destination="off_table")
    s = _state(gripper=(0.5, 0.0, 0.25), flat_block=(0.5, 0.2, 0.01))
    cu, cv = s.boxes["gripper"].center
    aim = rules.aim(rules.aim_m(push, "flat_block", s, p), s, cam)
    assert aim is not None
    behind = np.array([0.5, 0.2 - p.push_off_approach_m, 0.01 - p.deadband_m + p.hover_m])
    (u0, v0), (u1, v1) = cam.project(np.stack([np.array([0.5, 0.0, 0.25]), behind]))[0]
    assert np.allclose(aim, [cu + u1 - u0, cv + v1 - v0], atol=0.01)
    _, block_v = cam.project(np.array([0.5, 0.2, 0.01]))[0]
    assert abs(aim[1] - (cv + block_v - v0)) > 3.0  # short of the block's centre, behind it
    s = _state(gripper=(0.5, 0.12, 0.005), flat_block=(0.5, 0.2, 0.01))  # low behind it: push
    aim = rules.aim(rules.aim_m(push, "flat_block", s, p), s, cam)
    assert aim is not None and aim[1] < s.boxes["gripper"].center[1] - 3.0  # toward +y
    assert abs(aim[0] - s.boxes["gripper"].center[0]) < 0.5
    assert rules.aim(rules.aim_m(push, "flat_block", s, p), s, None) is None  # no camera: none


def test_the_3d_aim_is_where_the_offset_puts_the_fingertips() -> None:
    """aim_m: the fingertips plus φs's 3-D offset — behind the block at hover height first,
    then one push step along, low; no camera needed, no fingertips no aim."""
    p = rules.RuleParams()
    push = SubTask(verb="push", target="flat_block", destination="off_table")
    s = _state(gripper=(0.5, 0.0, 0.25), flat_block=(0.5, 0.2, 0.01))
    behind = [0.5, 0.2 - p.push_off_approach_m, 0.01 - p.deadband_m + p.hover_m]
    assert rules.aim_m(push, "flat_block", s, p) == pytest.approx(behind, abs=1e-4)
    s = _state(gripper=(0.5, 0.12, 0.005), flat_block=(0.5, 0.2, 0.01))  # low behind it: push
    pushed = [0.5, 0.12 + p.push_step_m, 0.01 - p.deadband_m]
    assert rules.aim_m(push, "flat_block", s, p) == pytest.approx(pushed, abs=1e-4)
    del s.centres["gripper"]
    assert rules.aim_m(push, "flat_block", s, p) is None


def test_a_push_off_the_table_goes_past_the_nearer_free_edge() -> None:
    """destination_m: the block's way off the table ends off_table_m past the edge it is pushed
    over — the nearer side, the other one where an object to avoid stands in the corridor; no
    destination point for a push to an object of the scene or without the block's 3-D centre."""
    p = rules.RuleParams()
    push = SubTask(verb="push", target="flat_block", destination="off_table")
    s = _state(gripper=(0.5, 0.0, 0.25), flat_block=(0.5, 0.2, 0.01), vase=(0.52, 0.3, 0.05))
    past = p.table_y_m[1] + p.off_table_m
    assert rules.destination_m(push, s, p) == pytest.approx([0.5, past, 0.01])
    s.centres["flat_block"] = np.array([0.45, -0.1, 0.01])
    assert rules.destination_m(push, s, p) == pytest.approx([0.45, -past, 0.01])
    guarded = push.model_copy(update={"avoid": ["vase"]})
    s.centres["flat_block"] = np.array([0.5, 0.2, 0.01])
    assert rules.destination_m(guarded, s, p) == pytest.approx([0.5, -past, 0.01])
    to_area = SubTask(verb="push", target="flat_block", destination="vase")
    assert rules.destination_m(to_area, s, p) is None
    del s.centres["flat_block"]
    assert rules.destination_m(push, s, p) is None
