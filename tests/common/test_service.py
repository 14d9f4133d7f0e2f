"""Problem+json behaviour of the shared app factory on a route with a real body."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter
from fastapi.testclient import TestClient

from services.common import codecs
from services.common.problems import ProblemError
from services.common.schemas import Action, Box, Observation
from services.common.service import create_service_app
from services.common.settings import ServiceSettings

router = APIRouter()


@router.post("/echo")
async def echo(action: Action) -> dict[str, list[float]]:
    return {"action": action.root}


@router.post("/obs")
async def obs(o: Observation) -> dict[str, list[int]]:
    return {"shape": list(o.rgb_array().shape)}


@router.get("/things/{name}")
async def thing(name: str) -> dict[str, str]:
    raise ProblemError(404, f"no thing named {name!r}")


def _client() -> TestClient:
    return TestClient(create_service_app("t", ServiceSettings(), routers=[router]))


def test_bad_action_is_422_problem_without_echoing_input() -> None:
    with _client() as c:
        for bad in ([0.0] * 6, [0, 0, 0, 0, 0, 0, 2.0], "x", {"a": 1}):
            r = c.post("/echo", json=bad)
            assert r.status_code == 422, bad
            assert r.headers["content-type"] == "application/problem+json"
            assert r.json()["status"] == 422 and r.json()["errors"]
        r = c.post(
            "/echo", content=b"[0,0,0,0,0,0,NaN]", headers={"content-type": "application/json"}
        )
        assert r.status_code == 422
        assert c.post("/echo", json=[0.01, 0, 0, 0, 0, 0, 1]).json() == {
            "action": [0.01, 0, 0, 0, 0, 0, 1]
        }


def test_malformed_json_is_422_problem() -> None:
    with _client() as c:
        r = c.post("/echo", content=b"{not json", headers={"content-type": "application/json"})
        assert r.status_code == 422 and r.headers["content-type"] == "application/problem+json"


def test_observation_with_non_image_is_422() -> None:
    rgb = codecs.encode_png(np.zeros((4, 6, 3), np.uint8))
    depth = codecs.encode_npy_b64(np.ones((4, 6), np.float32))
    good = {
        "rgb": rgb,
        "depth": depth,
        "intrinsics": np.eye(3).tolist(),
        "world_T_cam": np.eye(4).tolist(),
        "ee_pose": {"position_m": [0, 0, 0], "orientation_xyzw": [0, 0, 0, 1]},
        "gripper_width_m": 0.08,
        "gripper_closed": False,
        "step": 0,
    }
    with _client() as c:
        assert c.post("/obs", json=good).json() == {"shape": [4, 6, 3]}
        for key, value in (
            ("rgb", "aGVsbG8="),
            ("depth", rgb),
            ("depth", codecs.encode_npy_b64(np.ones((3, 6), np.float32))),
        ):
            r = c.post("/obs", json={**good, key: value})
            assert r.status_code == 422, (key, r.text)
            assert "hello" not in r.text and rgb not in r.text


def test_unknown_resource_is_404_problem() -> None:
    with _client() as c:
        r = c.get("/things/zzz")
        assert r.status_code == 404
        assert r.json()["detail"] == "no thing named 'zzz'"
        assert r.json()["instance"] == "/things/zzz"


def test_box_geometry() -> None:
    a, b = Box(x1=0, y1=0, x2=10, y2=10), Box(x1=5, y1=0, x2=15, y2=10)
    assert a.center == (5.0, 5.0)
    assert abs(a.iou(b) - 50 / 150) < 1e-9
