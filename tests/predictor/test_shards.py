"""Candidate shards (``PREDICTOR_SHARDS``): worker processes that split the N candidates."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from services.common import codecs
from services.predictor.app import create_app
from services.predictor.engine import Engine, RequestError
from services.predictor.settings import PredictorSettings
from services.predictor.shards import ShardPool
from tests.predictor.conftest import candidate_actions


def test_a_lost_worker_is_a_503_and_the_pool_restarts(weights: Path, history) -> None:
    frames, past = history
    actions = candidate_actions(3, 2)
    want = Engine.load(weights, threads=1).predict(frames, past, actions)
    engine = Engine.load(weights, threads=2, shards=2)
    try:
        assert np.array_equal(engine.predict(frames, past, actions), want)
        single = candidate_actions(1, 2)  # one candidate: one worker answers alone
        assert engine.predict(frames, past, single).shape == (1, 2, 32, 32, 3)
        pool = engine._pool
        assert pool is not None and pool.alive()
        pool._workers[1][0].kill()
        pool._workers[1][0].join()
        with pytest.raises(RequestError) as e:
            engine.predict(frames, past, actions)
        assert e.value.status == 503 and "restarted" in e.value.detail
        assert pool.alive()
        assert np.array_equal(engine.predict(frames, past, actions), want)  # served again
    finally:
        engine.close()
    assert engine._pool is None


def test_bad_settings_and_a_model_a_worker_cannot_load(weights: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="at least 1"):
        Engine.load(weights, shards=0)
    with pytest.raises(ValueError, match="at least 2 workers"):
        ShardPool(1, weights, {})
    with pytest.raises(RuntimeError, match="could not load the model"):
        ShardPool(2, tmp_path / "missing.pt", {"threads": 1})


def test_the_service_reports_its_shards_and_stops_them(weights: Path, history) -> None:
    frames, past = history
    settings = PredictorSettings(weights=weights, threads=2, shards=2, max_frames=64)
    app = create_app(settings)
    with TestClient(app) as client:
        assert client.get("/model").json()["shards"] == 2
        body = codecs.encode_tensors(
            {"frames": frames, "past_actions": past, "actions": candidate_actions(4, 2)}
        )
        r = client.post("/predict", content=body, headers={"content-type": codecs.NPZ_MEDIA_TYPE})
        assert r.status_code == 200
        pool = app.state.engine._pool
        workers = [proc for proc, _ in pool._workers]
    assert app.state.engine is None and not any(p.is_alive() for p in workers)
