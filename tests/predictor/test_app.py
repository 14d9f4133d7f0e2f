"""Contract of the predictor's REST API: /predict (binary and JSON), /model, errors, limits."""

from __future__ import annotations

import asyncio
import hashlib
import io
import zipfile
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from services.common import codecs
from services.common.predictor_api import PredictorClient, PredictorError
from services.predictor.app import create_app
from services.predictor.engine import Engine
from services.predictor.settings import PredictorSettings
from tests.contract import PROBLEM, check_ops_contract
from tests.predictor.conftest import candidate_actions

NPZ = {"content-type": codecs.NPZ_MEDIA_TYPE}


def _settings(weights: Path, **kw: object) -> PredictorSettings:
    kw.setdefault("shards", 1)  # in-process: tests/predictor/test_shards.py covers the workers
    return PredictorSettings(weights=weights, threads=1, max_frames=64, **kw)


@pytest.fixture
def client(weights: Path) -> TestClient:
    with TestClient(create_app(_settings(weights))) as c:
        yield c


def _body(frames: np.ndarray, past: np.ndarray, actions: np.ndarray) -> bytes:
    return codecs.encode_tensors({"frames": frames, "past_actions": past, "actions": actions})


def _problem(r: httpx.Response, status: int, needle: str) -> None:
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == PROBLEM
    body = r.json()
    assert body["status"] == status and needle in body["detail"], body


def test_ops_contract(weights: Path) -> None:
    check_ops_contract(create_app(_settings(weights)), "predictor")


def test_predict_binary_matches_the_engine(client: TestClient, weights: Path, history) -> None:
    frames, past = history
    actions = candidate_actions(4, 3)
    r = client.post("/predict", content=_body(frames, past, actions), headers=NPZ)
    assert r.status_code == 200 and r.headers["content-type"] == codecs.NPZ_MEDIA_TYPE
    out = codecs.decode_tensors(r.content, {"frames": (np.uint8, (4, 3, 32, 32, 3))})["frames"]
    direct = Engine.load(weights, threads=1).predict(frames, past, actions)
    assert np.array_equal(out, direct)
    assert float(r.headers["x-predict-ms"]) > 0
    # different candidates → different futures; identical candidates → identical futures
    assert np.abs(out[0].astype(int) - out[1].astype(int)).mean() > 0.5
    same = np.repeat(actions[:1], 2, 0)
    r2 = client.post("/predict", content=_body(frames, past, same), headers=NPZ)
    twin = codecs.decode_tensors(r2.content)["frames"].astype(int)
    # batch size changes float summation order: at most one grey level of rounding
    assert np.abs(twin[0] - twin[1]).max() <= 1 and np.abs(twin[0] - out[0]).max() <= 1
    metrics = client.get("/metrics").text
    assert "predictor_frames_total 18.0" in metrics


def test_predict_json_variant_matches_binary(client: TestClient, history) -> None:
    frames, past = history
    actions = candidate_actions(2, 2)
    binary = codecs.decode_tensors(
        client.post("/predict", content=_body(frames, past, actions), headers=NPZ).content
    )["frames"]
    body = {
        "frames": [codecs.encode_png(f) for f in frames],
        "past_actions": past.tolist(),
        "actions": actions.tolist(),
    }
    r = client.post("/predict", json=body)
    assert r.status_code == 200, r.text
    data = r.json()
    assert data["mode"] == "routed" and len(data["frames"]) == 2 and len(data["frames"][0]) == 2
    decoded = np.array([[codecs.decode_png(f) for f in video] for video in data["frames"]])
    # float32 JSON round trip of the actions can move a value by one ulp: allow 1 grey level
    assert np.abs(decoded.astype(int) - binary.astype(int)).max() <= 1


def test_model_endpoint(client: TestClient, weights: Path) -> None:
    r = client.get("/model")
    assert r.status_code == 200
    info = r.json()
    assert info["architecture"] == "DMVFN-Act" and info["config_name"] == "test-small"
    assert info["scales"] == [4, 4, 4, 2, 2, 2, 1, 1, 1] and info["image_size"] == [32, 32]
    assert info["checkpoint_sha256"] == hashlib.sha256(weights.read_bytes()).hexdigest()
    assert info["parameters"] > 10_000 and info["max_frames"] == 64
    assert info["training"]["note"] == "random init for tests"


@pytest.mark.parametrize(
    ("frames_shape", "frames_dtype", "actions_shape", "needle"),
    [
        ((2, 16, 16, 3), np.uint8, (2, 3, 7), "expected 2×32×32×3"),
        ((3, 32, 32, 3), np.uint8, (2, 3, 7), "frames: expected shape 2×*×*×3"),
        ((2, 32, 32, 3), np.float32, (2, 3, 7), "frames: expected dtype uint8"),
        ((2, 32, 32, 3), np.uint8, (2, 3, 6), "actions: expected shape *×*×7"),
        ((2, 32, 32, 3), np.uint8, (3, 7), "actions: expected shape"),
        ((2, 32, 32, 3), np.uint8, (0, 3, 7), "at least 1"),
    ],
)
def test_bad_shapes_and_dtypes_are_422(
    client: TestClient, frames_shape, frames_dtype, actions_shape, needle
) -> None:
    frames = np.zeros(frames_shape, frames_dtype)
    actions = np.zeros(actions_shape, np.float32)
    r = client.post(
        "/predict", content=_body(frames, np.zeros((2, 7), np.float32), actions), headers=NPZ
    )
    _problem(r, 422, needle)


def test_nan_missing_and_truncated_bodies_are_422(client: TestClient, history) -> None:
    frames, past = history
    actions = candidate_actions(2, 2)
    bad = actions.copy()
    bad[1, 1, 0] = np.nan
    _problem(client.post("/predict", content=_body(frames, past, bad), headers=NPZ), 422, "NaN")
    body = codecs.encode_tensors({"frames": frames, "actions": actions})
    _problem(client.post("/predict", content=body, headers=NPZ), 422, "missing arrays")
    full = _body(frames, past, actions)
    _problem(client.post("/predict", content=full[: len(full) // 2], headers=NPZ), 422, ".npz")
    _problem(client.post("/predict", content=b"", headers=NPZ), 422, ".npz")
    # a zip whose member is not an array
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("frames.npy", b"not an array")
    _problem(client.post("/predict", content=buf.getvalue(), headers=NPZ), 422, "")
    past64 = past.astype(np.float64)
    r = client.post("/predict", content=_body(frames, past64, actions), headers=NPZ)
    _problem(r, 422, "past_actions: expected dtype float32")


def test_json_errors(client: TestClient, history) -> None:
    frames, past = history
    png = [codecs.encode_png(f) for f in frames]
    ok = {"frames": png, "past_actions": past.tolist(), "actions": [[[0.0] * 7]]}
    r = client.post("/predict", json={**ok, "actions": [[[0.0] * 6]]})
    _problem(r, 422, "actions")
    r = client.post("/predict", json={**ok, "actions": [[[0.0] * 7], [[0.0] * 7, [0.0] * 7]]})
    _problem(r, 422, "regular")
    r = client.post("/predict", json={**ok, "frames": [png[0]]})
    _problem(r, 422, "frames")
    r = client.post("/predict", json={**ok, "frames": [png[0], "bm90IGEgcG5n"]})
    _problem(r, 422, "PNG")
    r = client.post("/predict", content=b"{not json", headers={"content-type": "application/json"})
    _problem(r, 422, "invalid JSON")


def test_oversize_requests_are_413(client: TestClient, history) -> None:
    frames, past = history
    r = client.post("/predict", content=_body(frames, past, candidate_actions(13, 5)), headers=NPZ)
    _problem(r, 413, "exceeds the limit of 7992")
    assert (
        client.post(
            "/predict", content=_body(frames, past, candidate_actions(16, 4)), headers=NPZ
        ).status_code
        == 200
    )


def test_unsupported_media_type_is_415(client: TestClient) -> None:
    r = client.post("/predict", content=b"hello", headers={"content-type": "text/plain"})
    _problem(r, 415, "content-type")


def test_missing_weights_is_not_ready(tmp_path: Path, history) -> None:
    app = create_app(_settings(tmp_path / "nope.pt"))
    with TestClient(app) as c:
        r = c.get("/readyz")
        assert r.status_code == 503 and "nope.pt" in r.json()["checks"]["model_loaded"]
        frames, past = history
        r = c.post("/predict", content=_body(frames, past, candidate_actions(1, 1)), headers=NPZ)
        _problem(r, 503, "cannot load weights")
        assert r.headers["retry-after"] == "5"


async def test_client_concurrent_requests_are_serialised_and_correct(
    weights: Path, history
) -> None:
    app = create_app(_settings(weights))
    frames, past = history
    seqs = [candidate_actions(3, 2, seed=s) for s in range(4)]
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with PredictorClient("http://predictor", transport=transport) as pc:
            outs = await asyncio.gather(*(pc.predict(frames, past, a) for a in seqs))
            info = await pc.model()
            with pytest.raises(PredictorError) as e:
                await pc.predict(frames, past, candidate_actions(20, 4))
    engine = Engine.load(weights, threads=1)
    for a, out in zip(seqs, outs, strict=True):
        assert out.shape == (3, 2, 32, 32, 3) and np.array_equal(
            out, engine.predict(frames, past, a)
        )
    assert info.image_size == [32, 32]
    assert e.value.status == 413 and "exceeds" in e.value.problem["detail"]
