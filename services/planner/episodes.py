"""Closed-loop episodes on the sim: observe → plan → act, committed only when the sim accepted.

A step either happens completely or not at all, as far as the episode is concerned: the planner
works on a copy of the episode's state; the sim state is snapshotted before the actions are sent
and restored if any of them fails; only then are history, planner state, trace and frames
committed to the state store (services.planner.state_store), in one write, under the episode's
lock. A failed step (dependency down or slow) can therefore simply be retried, on any replica.

After each committed step the env's portable state is kept with the episode. When the env's sim
replica is gone (connection refused, or 404 for the env), the next step restores that state on
another replica (services.planner.sim_pool); when a planner died after acting but before
committing, the next step finds the env's step counter ahead and puts the committed state back.
Either way the episode goes on exactly as without the fault.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import logging
import time
import uuid
from typing import Any

import numpy as np
import orjson

from services.common import codecs
from services.common.planner_api import EpisodeCreate, Timings
from services.planner.admission import admit
from services.planner.base import Clients, EpisodeContext, History, make_planner
from services.planner.deps import DependencyError, call
from services.planner.env_keeper import act, observe
from services.planner.episode_inputs import (
    boxes_by_role,
    check_task_input,
    episode_settings,
    step_seed,
    task_view,
)
from services.planner.episode_record import Episode, decode, encode_live, encode_meta
from services.planner.idempotency import fingerprint
from services.planner.leases import EpisodeConflict, step_lease
from services.planner.render import draw_boxes, encode_gif
from services.planner.settings import PlannerSettings
from services.planner.sim_pool import SimPool, replica_gone
from services.planner.state_store import EpisodeStateStore, MemoryStateStore

log = logging.getLogger(__name__)


def _json(entry: dict[str, Any]) -> bytes:
    return orjson.dumps(entry, option=orjson.OPT_SERIALIZE_NUMPY)


class EpisodeStore:
    """The episodes API over a state store (memory or Redis) and the sim replicas (a pool)."""

    def __init__(
        self,
        settings: PlannerSettings,
        states: EpisodeStateStore | None = None,
        sims: SimPool | None = None,
        restores: Any = None,
    ) -> None:
        self.settings = settings
        self.states: EpisodeStateStore = states or MemoryStateStore(settings)
        self.sims = sims  # set by the app's lifespan, with the clients
        self.restores = restores  # a Prometheus counter by reason, or None

    def _pool(self, clients: Clients) -> SimPool:
        """The app's pool; without one (given clients), ``clients.sim`` as the only replica."""
        return self.sims if self.sims is not None else SimPool({"sim": clients.sim})

    async def get(self, episode_id: str) -> Episode:
        held = await self.states.load(episode_id)
        if held is None:
            raise KeyError(f"no episode {episode_id!r}")
        return decode(episode_id, *held, self.settings.runs_dir)

    async def episodes(self) -> list[Episode]:
        """Every stored episode, oldest first."""
        out = []
        for eid in await self.states.ids():
            with contextlib.suppress(KeyError):  # deleted or expired meanwhile
                out.append(await self.get(eid))
        return out

    async def trace(self, episode_id: str) -> list[dict[str, Any]]:
        return [orjson.loads(e) for e in await self.states.trace(episode_id)]

    async def video(self, episode_id: str) -> bytes | None:
        frames = await self.states.frames(episode_id)
        return encode_gif([codecs.decode_png_bytes(f) for f in frames]) if frames else None

    async def create(
        self, req: EpisodeCreate, clients: Clients, key: str | None = None
    ) -> tuple[Episode, bool]:
        """A new episode, or — for an ``Idempotency-Key`` that already made one — that episode
        (the bool says it was made now); see services.planner.idempotency."""
        if key is None:
            return await self._create(req, clients), True
        body_print = fingerprint(req)
        held = await self.states.create_keys.claim(key, body_print)
        if held is not None:
            if held.fingerprint != body_print:
                raise ValueError("this Idempotency-Key was used with a different request body")
            if held.episode_id is None:
                raise EpisodeConflict("a create with this Idempotency-Key is running", busy=True)
            try:
                return await self.get(held.episode_id), False
            except KeyError:
                raise EpisodeConflict(
                    f"the episode this Idempotency-Key made, {held.episode_id}, is gone"
                ) from None
        try:
            ep = await self._create(req, clients)
        except BaseException:
            await self.states.create_keys.release(key)
            raise
        await self.states.create_keys.settle(key, body_print, ep.id)
        return ep, True

    async def _create(self, req: EpisodeCreate, clients: Clients) -> Episode:
        settings = episode_settings(self.settings, req.params)
        make_planner(req.method, settings)  # KeyError (unknown method) before a sim env exists
        check_task_input(req)
        pool = self._pool(clients)
        url, sim, created = await self._new_env(pool, req)
        limits = created.limits
        settings = settings.model_copy(
            update={"max_step_m": limits.max_step_m, "max_rot_rad": limits.max_rot_rad}
        )
        planner = make_planner(req.method, settings)
        record = created.task
        try:
            if req.task_input == "goal" and record.goal_image is None:
                record = await call("sim", sim.goal(created.env_id))
            view = task_view(record, req)
            await admit(settings, planner, view, dataclasses.replace(clients, sim=sim),
                        created.env_id)  # fmt: skip
            env_state = None
            if self.settings.restore_envs:
                env_state = await call("sim", sim.export_state(created.env_id))
        except DependencyError:
            await self.drop_env(sim, created.env_id)
            raise
        eid = uuid.uuid4().hex[:12]
        ep = Episode(
            id=eid,
            method=req.method,
            task=view,
            record=record.model_copy(update={"goal_image": None}),
            task_input=req.task_input,
            seed=req.seed,
            env_id=created.env_id,
            sim_url=url,
            max_steps=req.max_steps or min(self.settings.max_steps, created.step_limit),
            settings=settings,
            planner=planner,
            history=History.initial(created.observation.rgb_array()),
            out_dir=self.settings.runs_dir / "episodes" / eid,
            sim_step=created.observation.step,
            env_state=env_state,
        )
        try:
            await self.states.create(eid, {"meta": encode_meta(ep), **encode_live(ep)})
        except Exception:  # the store is down: the env would serve no episode
            await self.drop_env(sim, created.env_id)
            raise
        await self.states.evict(self.settings.max_episodes)
        return ep

    async def _new_env(self, pool: SimPool, req: EpisodeCreate) -> tuple[str, Any, Any]:
        """A fresh env on the next replica (the ones after it where it is gone)."""
        placed = pool.place()
        urls = [placed, *[u for u in pool.failover(placed) if u != placed]]
        for i, url in enumerate(urls):
            sim = pool.client(url)
            try:
                created = await call(
                    "sim", sim.create(req.task, seed=req.seed, owner=self.settings.instance)
                )
            except DependencyError as e:
                if e.status == 502:  # the sim rejected the task or seed: the caller's mistake
                    raise ValueError(e.detail) from e
                if replica_gone(e) and i + 1 < len(urls):
                    continue
                raise
            return url, sim, created
        raise AssertionError("unreachable")  # pragma: no cover

    async def drop_env(self, sim: Any, env_id: str) -> None:
        with contextlib.suppress(DependencyError):  # the sim evicts abandoned envs itself
            await call("sim", sim.delete(env_id))

    async def delete(self, episode_id: str, clients: Clients) -> None:
        ep = await self.get(episode_id)
        await self.states.delete(episode_id)
        await self.drop_env(self._pool(clients).client(ep.sim_url), ep.env_id)

    async def step(
        self, episode_id: str, clients: Clients, expect: int | None = None
    ) -> tuple[Episode, list[list[float]], dict[str, Any]]:
        """One step; ``expect`` (the number of steps the caller has seen) makes a retried step
        idempotent: the step it already committed is answered again, not taken twice."""
        if await self.states.load(episode_id) is None:  # 404 before a lock is taken
            raise KeyError(f"no episode {episode_id!r}")
        async with step_lease(self.states, episode_id, self.settings.lock_ttl_s) as token:
            ep = await self.get(episode_id)
            if expect is not None and expect == ep.n_steps - 1:
                entry = (await self.trace(episode_id))[-1]
                return ep, entry["actions"], entry
            if expect is not None and expect != ep.n_steps:
                raise EpisodeConflict(f"episode {ep.id} has taken {ep.n_steps} steps, not {expect}")
            if ep.done:
                raise EpisodeConflict(f"episode {ep.id} is over ({ep.status})")
            try:
                actions, entry = await self._step(ep, clients, token)
            except DependencyError as e:
                answer = await self._env_lost(ep, e, token)
                if answer is e:
                    raise
                raise answer from e
            return ep, actions, entry

    def restorable(self, ep: Episode) -> bool:
        return self.settings.restore_envs and ep.env_state is not None

    async def _env_lost(self, ep: Episode, e: DependencyError, token: str) -> DependencyError:
        """What a failed step answers. A lost env that can be restored is an outage (503: retry,
        the next step restores it); one that cannot ends the episode as failed."""
        if not (replica_gone(e) and getattr(e.__cause__, "status", None) == 404):
            return e
        if self.restorable(ep):
            return DependencyError("sim", 503, f"{e.detail}; the next step restores the env")
        ep.status, ep.reason = "failed", f"the sim environment was lost: {e.detail}"
        with contextlib.suppress(EpisodeConflict):
            await self.commit(ep, token)
            await self._write_outputs(ep, gif=True)
        return e

    async def commit(
        self, ep: Episode, token: str, trace: list[bytes] | None = None,
        frames: list[bytes] | None = None,
    ) -> None:  # fmt: skip
        ok = await self.states.commit(
            ep.id, ep.version, token, encode_live(ep), trace or [], frames or [], ep.done
        )
        if not ok:  # the lease ran out and another replica stepped, or the episode was deleted
            raise EpisodeConflict(f"episode {ep.id} changed during this step", busy=True)
        ep.version += 1

    async def _write_outputs(self, ep: Episode, gif: bool) -> None:
        ep.out_dir.mkdir(parents=True, exist_ok=True)
        summary = {"id": ep.id, "method": ep.method, "task": ep.record.task,
                   "task_input": ep.task_input, "seed": ep.seed, "status": ep.status,
                   "steps": ep.n_steps, "reason": ep.reason}  # fmt: skip
        entries = await self.states.trace(ep.id)
        body = _json(summary)[:-1] + b',"trace":[' + b",".join(entries) + b"]}"
        (ep.out_dir / "trace.json").write_bytes(body)
        if gif:
            video = await self.video(ep.id)
            if video:
                (ep.out_dir / "video.gif").write_bytes(video)

    async def close(self, clients: Clients) -> None:
        """On shutdown, where episodes die with the process: free the sim envs of running ones."""
        if self.states.shared:
            return  # another replica steps them on
        pool = self._pool(clients)
        for ep in await self.episodes():
            if not ep.done:
                await self.drop_env(pool.client(ep.sim_url), ep.env_id)

    def count_restore(self, why: str) -> None:
        if self.restores is not None:
            self.restores.labels(why).inc()

    async def _step(
        self, ep: Episode, clients: Clients, token: str
    ) -> tuple[list[list[float]], dict[str, Any]]:
        t0 = time.perf_counter()
        obs = await observe(self, ep, self._pool(clients), token)
        clients = dataclasses.replace(clients, sim=self._pool(clients).client(ep.sim_url))
        t_obs = time.perf_counter()
        index = ep.n_steps
        ctx = EpisodeContext.from_observation(
            obs, ep.task, clients, ep.settings, seed=step_seed(ep.seed, index),
            history=ep.history, env_id=ep.env_id, state=copy.deepcopy(ep.state),
        )  # fmt: skip
        decision = await ep.planner.step(ctx)
        if not decision.actions:
            raise ValueError(f"planner {ep.method} returned no action")
        t_plan = time.perf_counter()
        results = await act(clients.sim, ep, decision.actions, self.settings.restore_envs)
        t_act = time.perf_counter()
        executed = decision.actions[: len(results)]
        info = results[-1].info
        # commit
        frames = [draw_boxes(ctx.rgb, boxes_by_role(decision.overlays), f"t={index}")]
        ep.history = ep.history.advanced(ctx.rgb, np.asarray(executed, np.float32))
        ep.state = ctx.state
        ep.sim_step = results[-1].observation.step
        ep.success = info.success
        ep.task_success = info.task_success
        ep.interference_moved = info.interference_moved
        ep.metrics = dict(info.metrics)
        timings = Timings(
            observe_ms=(t_obs - t0) * 1000.0,
            plan_ms=(t_plan - t_obs) * 1000.0,
            act_ms=(t_act - t_plan) * 1000.0,
            total_ms=(t_act - t0) * 1000.0,
            planner={k: float(v) for k, v in decision.trace.get("timings_ms", {}).items()},
        )
        ep.last_timings = timings
        entry = {
            **decision.trace,
            "step": index,
            "actions": executed,
            "info": info.model_dump(mode="json"),
            "step_timings_ms": timings.model_dump(exclude={"planner"}),
        }
        ep.n_steps += 1
        if info.success:
            ep.status = "success"
        elif decision.done or results[-1].done or ep.n_steps >= ep.max_steps:
            ep.status = "failed"
        if ep.done:
            frames.append(draw_boxes(results[-1].observation.rgb_array(), [], "end"))
        pngs = [codecs.encode_png_bytes(f) for f in frames]
        await self.commit(ep, token, [_json(entry)], pngs)
        await self._write_outputs(ep, gif=ep.done)
        return executed, entry
