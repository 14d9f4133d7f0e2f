"""A decompression bomb (1 MiB of deflate declaring a 1 GiB array) posted to the sim's rollout
and the predictor's /predict is refused without unpacking: peak RSS grows by under 50 MB.

Each service runs in a fresh interpreter, so that its peak RSS (``ru_maxrss``) is its own."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from services.predictor import checkpoint
from tests.common.test_reliability import npz_bomb
from tests.predictor.conftest import randomised

LIMIT_MB = 50
GIB_OF_ACTIONS = (1 << 19, 73, 7)  # float32 [N, T, 7]: 1.07 GB unpacked

CHILD = r"""
import resource, sys
import numpy as np
from fastapi.testclient import TestClient
kind, bomb_path, weights = sys.argv[1:4]
if kind == "sim":
    from services.sim.app import create_app
    app, path = create_app(), None
else:
    from services.predictor.app import create_app
    from services.predictor.settings import PredictorSettings
    app, path = create_app(PredictorSettings(weights=weights, shards=1)), "/predict"
bomb = open(bomb_path, "rb").read()
with TestClient(app) as c:
    if kind == "sim":
        env = c.post("/envs", json={"task": "push_button", "width": 32, "height": 32}).json()
        path = f"/envs/{env['env_id']}/rollout"
    c.post(path, content=b"PK", headers={"content-type": "application/x-npz"})  # warm the route
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    r = c.post(path, content=bomb, headers={"content-type": "application/x-npz"})
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(r.status_code, (after - before) / 1024.0)
"""


@pytest.fixture(scope="module")
def bomb(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("bomb") / "bomb.npz"
    history = {
        "frames": np.zeros((2, 32, 32, 3), np.uint8),
        "past_actions": np.zeros((2, 7), np.float32),
    }  # what /predict wants beside the actions, so that only their size is wrong
    path.write_bytes(npz_bomb(GIB_OF_ACTIONS, extra=history))
    return path


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("weights") / "small.pt"
    checkpoint.save(path, randomised(), training={"steps": 0})
    return path


@pytest.mark.parametrize("kind", ["sim", "predictor"])
def test_bomb_is_refused_without_unpacking(kind: str, bomb: Path, weights: Path) -> None:
    assert bomb.stat().st_size < 2 << 20  # ~1 MiB on the wire
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    out = subprocess.run(
        [sys.executable, "-c", CHILD, kind, str(bomb), str(weights)],
        capture_output=True, text=True, env=env, timeout=300, check=True,
    )  # fmt: skip
    status, grown_mb = out.stdout.split()[-2:]
    print(f"\n{kind}: bomb of {bomb.stat().st_size} bytes → {status}, peak RSS +{grown_mb} MB")
    assert status == "413"
    assert float(grown_mb) < LIMIT_MB
