"""Candidate shards: the N candidates of a request split over worker processes, one model each.

Torch's intra-op threads barely speed up this model's many small convolutions (docs/predictor.md,
"Candidate shards": 64×5 frames took about as long on two threads as on one), while two
processes on one thread each, every one rolling out its own part of the candidates, finish
sooner. Each candidate's rollout depends only on the shared history and its own actions
(per-sample routes), so the frames are one process's answer up to float rounding (a smaller
batch may run another convolution algorithm: a value may land one uint8 step apart; tested).

Workers are spawned (a fork would copy the parent's torch thread pool), load the same weights
and answer ``(frames, past, actions)`` with uint8 frames over a pipe.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

READY_TIMEOUT_S = 300.0  # loading torch, the weights and the kernel in a fresh process
STOP_TIMEOUT_S = 5.0


class ShardError(RuntimeError):
    """A worker is gone or failed a rollout; the pool restarts it before the next request."""


def _serve(conn: Connection, weights: Path, options: dict[str, Any]) -> None:
    """Worker loop: load one single-process engine, then answer requests until told to stop."""
    from services.predictor.engine import Engine  # imports torch in the worker only

    try:
        engine = Engine.load(weights, **options)
    except Exception as e:  # report why instead of dying silently
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    conn.send(("ready", None))
    with contextlib.suppress(EOFError, OSError):  # the service is gone: so is its worker
        while (msg := conn.recv()) is not None:
            try:
                conn.send(("ok", engine.predict(*msg)))
            except Exception as e:
                conn.send(("error", f"{type(e).__name__}: {e}"))


class ShardPool:
    def __init__(self, shards: int, weights: Path, options: dict[str, Any]) -> None:
        if shards < 2:
            raise ValueError(f"a shard pool needs at least 2 workers, got {shards}")
        self.shards, self.weights, self.options = shards, weights, options
        self._workers: list[tuple[Any, Connection]] = []
        self._start()

    def _start(self) -> None:
        ctx = mp.get_context("spawn")
        for _ in range(self.shards):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=(child, self.weights, self.options))
            proc.daemon = True
            proc.start()
            child.close()
            self._workers.append((proc, parent))
        for _, conn in self._workers:
            if not conn.poll(READY_TIMEOUT_S):
                self.close()
                raise ShardError(f"a predictor shard did not start in {READY_TIMEOUT_S:.0f} s")
            kind, detail = conn.recv()
            if kind != "ready":
                self.close()
                raise ShardError(f"a predictor shard could not load the model: {detail}")

    def predict(self, frames: np.ndarray, past: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The candidates in contiguous parts, one per worker (fewer for small N), concatenated
        back in order."""
        parts = [p for p in np.array_split(actions, self.shards) if len(p)]
        busy = self._workers[: len(parts)]
        try:
            for (_, conn), part in zip(busy, parts, strict=True):
                conn.send((frames, past, part))
            answers = [conn.recv() for _, conn in busy]
        except (EOFError, OSError) as e:
            self.restart()
            raise ShardError(f"a predictor shard stopped ({type(e).__name__}); restarted") from e
        if failed := [detail for kind, detail in answers if kind != "ok"]:
            raise ShardError(f"a predictor shard failed: {failed[0]}")
        return np.concatenate([frames_ for _, frames_ in answers])

    def restart(self) -> None:
        self.close()
        self._start()

    def close(self) -> None:
        for _, conn in self._workers:
            with contextlib.suppress(OSError, ValueError):  # already gone
                conn.send(None)
        for proc, conn in self._workers:
            proc.join(STOP_TIMEOUT_S)
            if proc.is_alive():
                proc.terminate()
                proc.join(STOP_TIMEOUT_S)
            conn.close()
        self._workers = []

    def alive(self) -> bool:
        return bool(self._workers) and all(proc.is_alive() for proc, _ in self._workers)
