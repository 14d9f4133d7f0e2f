"""SimClient against the real service process (``python -m services.sim`` under uvicorn)."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest

from services.common.sim_api import SimClient, SimError

PORT = 18311


@pytest.fixture(scope="module")
def sim_url() -> Iterator[str]:
    env = {**os.environ, "SIM_PORT": str(PORT), "SIM_HOST": "127.0.0.1", "SIM_MAX_ENVS": "4"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.sim"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    url = f"http://127.0.0.1:{PORT}"
    try:
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, "sim exited before it was ready"
            try:
                if httpx.get(f"{url}/readyz", timeout=1.0).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "sim not ready in 60 s"
            time.sleep(0.2)
        yield url
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)


async def test_client_drives_an_episode(sim_url: str) -> None:
    async with SimClient(sim_url) as sim:
        tasks = await sim.tasks()
        assert [t.name for t in tasks.tasks][:2] == ["push_button", "push_off_table"]
        created = await sim.create("push_button", seed=4, width=32, height=32)
        eid = created.env_id
        sid = await sim.snapshot(eid)
        out = await sim.step(eid, [0.0, 0.0, -0.03, 0, 0, 0, 1])
        assert out.info.step == 1 and out.observation.gripper_closed
        status = await sim.status(eid)
        assert status.step == 1 and status.snapshots == 1
        obs = await sim.restore(eid, sid)
        assert obs.step == 0 and obs.rgb == created.observation.rgb
        actions = np.zeros((4, 3, 7), np.float32)
        actions[:, :, 0] = np.linspace(-0.04, 0.04, 4)[:, None]
        frames = await sim.rollout(eid, actions, width=24, height=16)
        assert frames.shape == (4, 3, 16, 24, 3)
        assert len({f.tobytes() for f in frames[:, -1]}) == 4  # four different futures
        spec = await sim.goal(eid)
        assert spec.goal_image == created.task.goal_image
        gt = await sim.ground_truth(eid)
        assert {"red_button", "green_button", "blue_button", "gripper"} <= set(gt.boxes)
        await sim.delete(eid)
        with pytest.raises(SimError) as err:
            await sim.status(eid)
        assert err.value.status == 404 and err.value.problem["status"] == 404


async def test_envs_step_concurrently_and_the_cap_holds(sim_url: str) -> None:
    async with SimClient(sim_url) as sim:
        made = await asyncio.gather(
            *(sim.create("put_in_bowl", seed=s, width=16, height=16) for s in range(4))
        )
        with pytest.raises(SimError) as err:
            await sim.create("put_in_bowl")
        assert err.value.status == 429
        # two steps on one env at once are serialised by its lock: both apply, in some order
        eid = made[0].env_id
        outs = await asyncio.gather(*(sim.step(eid, [0.01, 0, 0, 0, 0, 0, 0]) for _ in range(3)))
        assert sorted(o.info.step for o in outs) == [1, 2, 3]
        steps = await asyncio.gather(*(sim.step(m.env_id, [0] * 7) for m in made[1:]))
        assert [s.info.step for s in steps] == [1, 1, 1]
        for m in made:
            await sim.delete(m.env_id)
