"""Keeping an episode's sim env as committed, whatever happened to its replica or its planner.

The episode holds the env's portable state after its last committed step (``env_state``) and the
env's step counter then (``sim_step``). Before a step observes O_t:

* the env's replica is gone (connection refused) or no longer has it (404, a restarted sim): a
  fresh env of the same task and seed on the next replica of the pool loads the state;
* the env's counter is past ``sim_step``: a planner acted and died before committing; the state
  is loaded back, so those actions never happened.

The state loads bit-identically (tests/sim/test_portable.py), so the step decides as it would have.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

from services.common.schemas import Observation
from services.common.sim_api import StepResponse
from services.planner.deps import DependencyError, call
from services.planner.episode_record import Episode
from services.planner.sim_pool import SimPool, replica_gone

if TYPE_CHECKING:
    from services.planner.episodes import EpisodeStore

log = logging.getLogger(__name__)


async def observe(store: EpisodeStore, ep: Episode, pool: SimPool, token: str) -> Observation:
    """O_t of the env as committed (restored elsewhere, or put back, where it has to be)."""
    try:
        obs: Observation = await call("sim", pool.client(ep.sim_url).observation(ep.env_id))
    except DependencyError as e:
        if not (replica_gone(e) and store.restorable(ep)):
            raise
        return await relocate(store, ep, pool, token, e)
    if obs.step != ep.sim_step and store.restorable(ep):
        assert ep.env_state is not None
        obs = await call("sim", pool.client(ep.sim_url).load_state(ep.env_id, ep.env_state))
        store.count_restore("resync")
    return obs


async def relocate(
    store: EpisodeStore, ep: Episode, pool: SimPool, token: str, why: DependencyError
) -> Observation:
    """The env restored on the first replica of ``pool.failover`` that takes it; committed."""
    assert ep.env_state is not None
    for url in pool.failover(ep.sim_url):
        sim = pool.client(url)
        owner = store.settings.instance
        try:
            created = await call("sim", sim.create(ep.record.task or "", seed=ep.seed, owner=owner))
        except DependencyError as e:
            if e.status == 502:  # refused, not down: no other replica would take it either
                raise
            continue
        try:
            obs: Observation = await call("sim", sim.load_state(created.env_id, ep.env_state))
        except DependencyError:
            await store.drop_env(sim, created.env_id)
            raise
        log.info(
            "env of episode %s restored on %s", ep.id, url,
            extra={"lost": ep.sim_url, "env_id": created.env_id, "why": why.detail},
        )  # fmt: skip
        ep.sim_url, ep.env_id = url, created.env_id
        await store.commit(ep, token)
        store.count_restore("replica gone")
        return obs
    raise DependencyError("sim", 503, f"no sim replica could take over the env ({why.detail})")


async def act(
    sim: Any, ep: Episode, actions: list[list[float]], keep_state: bool
) -> list[StepResponse]:
    """The actions on the env, up to the one that ends it; all or none: a failure part-way puts
    the env back as it was before the first (so the step can simply be retried). With
    ``keep_state``, the env's portable state afterwards is kept on the episode."""
    snap = await call("sim", sim.snapshot(ep.env_id))
    results: list[StepResponse] = []
    try:
        for a in actions:
            results.append(await call("sim", sim.step(ep.env_id, a)))
            if results[-1].done:
                break
    except DependencyError:
        try:  # undo whatever part of the prefix the sim may have applied
            await call("sim", sim.restore(ep.env_id, snap))
        except DependencyError as e:
            raise DependencyError("sim", 503, f"{e.detail}; restoring the step failed") from e
        raise
    if keep_state:
        ep.env_state = await call("sim", sim.export_state(ep.env_id))
    return results
