"""The env store: the cap, idle eviction, deleted-while-waiting."""

from __future__ import annotations

import asyncio

import pytest

from services.sim.env import make_env
from services.sim.store import EnvNotFound, EnvStore, TooManyEnvs


async def test_cap_and_idle_eviction() -> None:
    store = EnvStore(2, make_env, idle_s=3600.0)
    a, _ = await store.create(task="push_button", seed=0, image_size=(16, 16))
    b, _ = await store.create(task="push_button", seed=1, image_size=(16, 16))
    with pytest.raises(TooManyEnvs):
        await store.create(task="push_button", seed=2, image_size=(16, 16))
    store.idle_s = 0.0  # now every env counts as abandoned
    await store.run(b, lambda env: env.act([0, 0, 0, 0, 0, 0, 0]))
    c, _ = await store.create(task="push_button", seed=2, image_size=(16, 16))
    assert c in store.entries and len(store) <= 2
    with pytest.raises(EnvNotFound):
        store.get(a)
    await store.close_all()
    assert len(store) == 0


async def test_request_waiting_on_a_deleted_env_gets_not_found() -> None:
    store = EnvStore(2, make_env)
    eid, entry = await store.create(task="push_button", seed=0, image_size=(16, 16))
    await entry.lock.acquire()  # a long request holds the env
    waiting = asyncio.create_task(store.run(eid, lambda env: env.step_count))
    await asyncio.sleep(0.01)
    entry.closed = True
    entry.lock.release()
    with pytest.raises(EnvNotFound):
        await waiting
    entry.env.close()
