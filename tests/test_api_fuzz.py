"""Schemathesis over every operation of every service, in process: no 5xx, no undocumented status
or content type, responses that match their schema, errors that are problem+json.

Each operation runs twice: as generated (positive and negative cases), and with bodies repaired
to carry real frames, depths, cameras and task names, so that cases get past validation into the
handlers. Schema-valid requests must be accepted only in the repaired run (PNG/npy contents and
the task registry are beyond what JSON Schema can say), and schema-violating ones refused only in
the generated one (a repaired body is no longer the generated case).
"""

from __future__ import annotations

import collections
import contextlib
from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import schemathesis
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import CHECKS

from services.common import codecs
from services.common.gateway_api import GatewayClient
from services.common.geometry import intrinsics_from_fov, look_at
from services.common.predictor_api import PredictorClient
from services.common.sim_api import SimClient
from services.planner.app import create_app as create_planner_app
from services.planner.base import Clients
from services.planner.settings import PlannerSettings
from services.predictor import checkpoint
from services.predictor.app import create_app as create_predictor_app
from services.predictor.settings import PredictorSettings
from services.sim.app import create_app as create_sim_app
from services.sim.settings import SimSettings
from services.vlm_gateway.app import create_app as create_gateway_app
from tests.predictor.conftest import randomised
from tests.vlm_gateway.conftest import png, scene_image

EXAMPLES = {"sim": 6, "gateway": 6, "predictor": 6, "planner": 4}
"""Cases per operation, generation mode and run: under 2 minutes for the four services."""
W = H = 32
Repair = Callable[[Any], None]


@schemathesis.serializer(codecs.NPZ_MEDIA_TYPE)
def _npz(ctx: Any, value: Any) -> bytes:
    return value if isinstance(value, bytes) else str(value).encode()


def _camera() -> tuple[list[list[float]], list[list[float]]]:
    K = intrinsics_from_fov(W, H, 60.0)
    T = look_at(np.array([0.9, 0.0, 0.8]), np.array([0.45, 0.0, 0.0]))
    return K.tolist(), T.tolist()


def _depth() -> str:
    return codecs.encode_npy_b64(np.full((H, W), 1.2, np.float32))


def _frame() -> str:
    return png(scene_image(W, H, {"cube": (4, 20, 9, 25), "bowl": (20, 15, 28, 23)}))


def _repair_gateway(body: dict[str, Any]) -> None:
    K, T = _camera()
    body.update(image=_frame(), depth=_depth(), intrinsics=K, world_T_cam=T)
    if body.get("goal_image") is not None:
        body["goal_image"] = _frame()
    body["instruction"] = "put the orange cube in the blue bowl"
    for key in ("backend", "task", "subtask_index", "oracle_boxes"):
        body.pop(key, None)
    if "prompt" in body:
        body["prompt"] = "cube . bowl"


def _repair_predictor(case: Any) -> None:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (2, W, H, 3), dtype=np.uint8)
    past = np.zeros((2, 7), np.float32)
    actions = np.zeros((2, 3, 7), np.float32)
    if case.media_type == "application/json":
        case.body = {
            "frames": [codecs.encode_png(f) for f in frames],
            "past_actions": past.tolist(),
            "actions": actions.tolist(),
        }
    else:
        case.body = codecs.encode_tensors(
            {"frames": frames, "past_actions": past, "actions": actions}
        )


def _body_dict(case: Any) -> dict[str, Any] | None:
    return case.body if isinstance(case.body, dict) else None


class Service:
    """An app, how to repair its cases, and the counts of what its fuzzing saw."""

    def __init__(self, name: str, app: FastAPI, repair: Callable[[Any, TestClient], None]) -> None:
        self.name, self.app, self.repair = name, app, repair
        self.statuses: collections.Counter[int] = collections.Counter()
        self.failures: list[str] = []


def _repair_sim(case: Any, client: TestClient) -> None:
    if "env_id" in (case.path_parameters or {}):
        r = client.post("/envs", json={"task": "put_in_bowl", "seed": 1, "width": W, "height": H})
        if r.status_code == 201:
            case.path_parameters["env_id"] = r.json()["env_id"]
            _SIM_ENVS.append(r.json()["env_id"])
    body = _body_dict(case)
    if body is not None and "task" in body:
        body["task"] = "push_button"
    if body is not None and "action" in body:
        body["action"] = [0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    if case.path.endswith("/rollout"):
        case.body = codecs.encode_tensors({"actions": np.zeros((2, 2, 7), np.float32)})
    if case.path.endswith("/restore") and body is not None:
        body["snapshot_id"] = 0
    if case.path.endswith("/state") and case.method.upper() == "PUT":
        env_id = case.path_parameters["env_id"]  # its own state: the same task, seed and size
        case.body = client.get(f"/envs/{env_id}/state").content


def _sweep_sim(client: TestClient) -> None:
    """Keep within SIM_MAX_ENVS: cases create envs (and the repaired run one more each)."""
    for env_id in _SIM_ENVS:
        client.delete(f"/envs/{env_id}")
    _SIM_ENVS.clear()


_SIM_ENVS: list[str] = []


def _send(client: TestClient, case: Any) -> Any:
    """The case over the app's TestClient (its lifespan running), as schemathesis would send it."""
    kw = case.as_transport_kwargs(base_url="http://testserver")
    body = {"json": kw["json"]} if "json" in kw else {"content": kw.get("data")}
    return client.request(
        kw["method"], kw["url"], headers=kw.get("headers"), params=kw.get("params"), **body
    )


def _run(service: Service, client: TestClient, repaired: bool) -> None:
    schema = schemathesis.openapi.from_dict(service.app.openapi())
    # a repaired body is ours, not a generated one: only whether it is accepted is checked
    skip = "negative_data_rejection" if repaired else "positive_data_acceptance"
    checks = [c for c in CHECKS.get_all() if c.__name__ != skip]
    for result in schema.get_all_operations():
        op = result.ok()
        if op.path in ("/metrics",):
            continue
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            with contextlib.suppress(Unsatisfiable):  # nothing to negate (no parameters)
                _fuzz(
                    service, client, op, mode, checks, repaired and mode is GenerationMode.POSITIVE
                )


def _fuzz(
    service: Service, client: TestClient, op: Any, mode: GenerationMode, checks: list, repair: bool
) -> None:
    @given(case=op.as_strategy(generation_mode=mode))
    @settings(
        max_examples=EXAMPLES[service.name],
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    def fuzz(case: Any) -> None:
        if repair:
            service.repair(case, client)
        r = _send(client, case)
        service.statuses[r.status_code] += 1
        if service.name == "sim" and r.status_code == 201 and case.path == "/envs":
            _SIM_ENVS.append(r.json()["env_id"])
        try:
            case.validate_response(r, checks=checks)
        except BaseException as e:  # collected, reported by the test
            head = [x for x in str(e).strip().splitlines() if x.strip()][:12]
            service.failures.append(f"{op.label} [{r.status_code}] {' | '.join(head)}")
        if service.name == "sim":
            _sweep_sim(client)
        if service.name == "planner":
            _sweep_planner(client)

    fuzz()


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("fuzz") / "small.pt"
    checkpoint.save(path, randomised(), training={"steps": 0})
    return path


SMALL = {"num_samples": 4, "horizon": 2, "image_size": 32}  # the served test model is 32×32
_EPISODES: list[str] = []


def _planner_app(weights: Path, runs: Path) -> FastAPI:
    """The planner on in-process sim, gateway and predictor, their lifespans in its own."""
    sim, gw = create_sim_app(SimSettings(max_envs=16)), create_gateway_app(redis_url=None)
    pred = create_predictor_app(PredictorSettings(weights=weights, shards=1))
    clients = Clients(
        sim=SimClient("http://sim", transport=httpx.ASGITransport(sim)),
        gateway=GatewayClient("http://gateway", transport=httpx.ASGITransport(gw)),
        predictor=PredictorClient("http://predictor", transport=httpx.ASGITransport(pred)),
    )
    app = create_planner_app(PlannerSettings(runs_dir=runs), clients)
    own = app.router.lifespan_context

    @contextlib.asynccontextmanager
    async def lifespan(a: Any) -> AsyncIterator[None]:
        async with contextlib.AsyncExitStack() as stack:
            for dep in (sim, gw, pred):
                await stack.enter_async_context(dep.router.lifespan_context(dep))
            await stack.enter_async_context(own(a))
            env = await clients.sim.create("push_button", seed=4)
            goal = await clients.sim.goal(env.env_id)
            app.state.fuzz_plan = {
                "observation": env.observation.model_dump(mode="json"),
                "task": goal.model_dump(mode="json"),
                "method": "vlmpc",
                "params": SMALL,
            }
            yield

    app.router.lifespan_context = lifespan
    return app


def _repair_planner(case: Any, client: TestClient) -> None:
    if "episode_id" in (case.path_parameters or {}):
        body = {"task": "push_button", "method": "vlmpc-oracle", "seed": 1, "params": SMALL}
        r = client.post("/episodes", json=body)
        if r.status_code == 201:
            case.path_parameters["episode_id"] = r.json()["id"]
            _EPISODES.append(r.json()["id"])
            if case.path.endswith("video.gif"):
                client.post(f"/episodes/{r.json()['id']}/step")
    if case.path == "/episodes" and case.method.upper() == "POST":
        case.body = {"task": "push_button", "method": "vlmpc", "seed": 2, "params": SMALL}
    if case.path == "/plan":
        case.body = dict(client.app.state.fuzz_plan)  # type: ignore[attr-defined]


def _sweep_planner(client: TestClient) -> None:
    for r in client.get("/episodes").json():
        client.delete(f"/episodes/{r['id']}")
    _EPISODES.clear()


def _services(weights: Path) -> Iterator[Service]:
    yield Service("sim", create_sim_app(SimSettings(max_envs=4)), _repair_sim)
    yield Service(
        "gateway",
        create_gateway_app(redis_url=None),
        lambda case, _: _repair_gateway(case.body) if _body_dict(case) is not None else None,
    )
    yield Service(
        "predictor",
        create_predictor_app(PredictorSettings(weights=weights, max_frames=64, shards=1)),
        lambda case, _: _repair_predictor(case) if case.path == "/predict" else None,
    )


@pytest.mark.parametrize("name", ["sim", "gateway", "predictor", "planner"])
def test_schemathesis_finds_nothing(name: str, weights: Path, tmp_path: Path) -> None:
    if name == "planner":
        service = Service("planner", _planner_app(weights, tmp_path / "runs"), _repair_planner)
    else:
        service = next(s for s in _services(weights) if s.name == name)
    with TestClient(service.app) as client:
        for repaired in (False, True):
            _run(service, client, repaired)
    total = sum(service.statuses.values())
    accepted = sum(n for s, n in service.statuses.items() if s < 300)
    print(
        f"\n{name}: {total} cases, {accepted} accepted (2xx), "
        f"{len(service.failures)} failures; statuses {dict(sorted(service.statuses.items()))}"
    )
    assert not [s for s in service.statuses if s >= 500], service.statuses
    assert not service.failures, "\n".join(service.failures[:20])
    assert accepted > 0  # the repaired run reached the handlers


@pytest.mark.parametrize("name", ["sim", "gateway", "predictor", "planner"])
def test_options_and_405_allow_the_documented_methods(name: str, tmp_path: Path) -> None:
    apps = {
        "sim": create_sim_app,
        "gateway": lambda: create_gateway_app(redis_url=None),
        "predictor": lambda: create_predictor_app(PredictorSettings(weights=tmp_path / "x.pt")),
        "planner": lambda: create_planner_app(PlannerSettings(runs_dir=tmp_path)),
    }
    app = apps[name]()
    client = TestClient(app)  # no lifespan: routing alone answers OPTIONS and 405
    for template, item in app.openapi()["paths"].items():
        path = template.replace("{env_id}", "e1").replace("{episode_id}", "p1")
        want = ", ".join(sorted({m.upper() for m in item} | {"OPTIONS"}))
        r = client.options(path)
        assert r.status_code == 204 and r.headers["allow"] == want, (path, r.headers)
        if "patch" not in item:
            r = client.patch(path)
            assert r.status_code == 405 and r.headers["allow"] == want, path
