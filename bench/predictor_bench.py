"""Predictor throughput: ``python -m bench.predictor_bench`` (prints figures, asserts nothing).

N=64 candidates × T=5 steps at 64×64 on 2 threads: the served DMVFN-Act (trained weights) with
dense 9-block inference, with per-sample routing (reference rollout and the served fast one,
``services/predictor/fast_rollout.py``), and the reference DMVFN widths
(160…44, random init: speed does not depend on the weights in dense mode) in the same run.
The rows take turns, one repetition each, so that a drifting load affects them alike. Peak
memory is the process's peak resident set during a row's repetitions (Linux VmHWM, reset before
each). The CPU is shared: the load average is printed beside the figures, and
frames per CPU-second (process CPU time, OpenMP workers sleeping rather than spinning) is given
as the figure that contention distorts least.
"""

from __future__ import annotations

import os

# Sleeping (not spinning) OpenMP workers: on a shared CPU a spinning thread whose partner was
# descheduled burns its slice waiting (measured 12x slower here). Must precede `import torch`.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import contextlib
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from services.common import codecs
from services.predictor import checkpoint
from services.predictor.engine import Engine
from services.predictor.fast_rollout import FastRollout
from services.predictor.model import CONFIGS, DMVFNAct, parameter_count


def _reset_peak() -> None:
    with contextlib.suppress(OSError):
        Path("/proc/self/clear_refs").write_text("5")


def _peak_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class Measure:
    """One row of the table: a rollout of ``model`` in ``mode``, timed one repetition at a time
    so that the rows can take turns (the CPU's load drifts; every row sees the same)."""

    def __init__(
        self,
        model: DMVFNAct,
        mode: str,
        n: int,
        t: int,
        size: int,
        chunk: int,
        rollout: Callable[..., torch.Tensor] | None = None,
    ) -> None:
        """``rollout``: how the rollout is evaluated (default ``model.rollout``, the reference)."""
        self.model, self.mode, self.chunk = model, mode, chunk
        self.rollout = rollout or model.rollout
        g = torch.Generator().manual_seed(0)
        self.frames = torch.rand(2, 3, size, size, generator=g)
        self.past = torch.randn(2, 7, generator=g) * 0.02
        self.actions = torch.randn(n, t, 7, generator=g) * 0.02
        self.times: list[float] = []
        self.cpu: list[float] = []
        self.peak_mb = 0.0
        self._run()  # warm-up (allocator, kernels)

    def _run(self) -> None:
        self.rollout(self.frames, self.past, self.actions, self.mode, self.chunk)

    def rep(self) -> None:
        _reset_peak()
        t0, c0 = time.perf_counter(), time.process_time()
        self._run()
        self.times.append(time.perf_counter() - t0)
        self.cpu.append(time.process_time() - c0)
        self.peak_mb = max(self.peak_mb, _peak_mb())

    def result(self) -> dict[str, float]:
        model, (n, t, _) = self.model, self.actions.shape
        past, frames = self.past, self.frames
        cond = model.condition(past[:1].expand(n, -1), past[1:].expand(n, -1), self.actions[:, 0])
        img = frames[1:2].expand(n, -1, -1, -1)
        routes = model.routes(img, img, cond, self.mode)
        med = statistics.median(self.times)
        return {
            "median_s": med,
            "best_s": min(self.times),
            "fps": n * t / med,
            "blocks": 9.0 if routes is None else float(routes.float().sum(1).mean()),
            "peak_mb": self.peak_mb,
            "cpu_fps": n * t / statistics.median(self.cpu),
        }


def _wire_ms(n: int, t: int, size: int, reps: int) -> dict[str, float]:
    """The answer's codec cost: the predicted uint8 videos to ``.npz`` and back."""
    video = np.random.default_rng(0).integers(0, 256, (n, t, size, size, 3), dtype=np.uint8)
    spec = {"frames": (np.uint8, (n, t, size, size, 3))}
    enc, dec = [], []
    for _ in range(reps + 1):
        t0 = time.perf_counter()
        body = codecs.encode_tensors({"frames": video})
        t1 = time.perf_counter()
        codecs.decode_tensors(body, spec, max_bytes=None)
        enc.append(t1 - t0)
        dec.append(time.perf_counter() - t1)
    return {
        "encode": statistics.median(enc[1:]) * 1000,
        "decode": statistics.median(dec[1:]) * 1000,
        "bytes": float(len(body)),
    }


def _shard_rows(a: argparse.Namespace) -> None:
    """The served engine in-process on ``--threads`` threads against ``--shards`` worker
    processes sharing those threads out (services/predictor/shards.py), in turns."""
    if a.shards < 2 or not a.weights.exists():
        return
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (2, a.size, a.size, 3), dtype=np.uint8)
    past = (rng.normal(0, 0.02, (2, 7))).astype(np.float32)
    actions = (rng.normal(0, 0.02, (a.n, a.t, 7))).astype(np.float32)
    engines = {
        f"engine in-process, {a.threads} threads": Engine.load(a.weights, threads=a.threads),
        f"engine, {a.shards} shards × {max(1, a.threads // a.shards)} thread": Engine.load(
            a.weights, threads=a.threads, shards=a.shards
        ),
    }
    times: dict[str, list[float]] = {k: [] for k in engines}
    try:
        for e in engines.values():
            e.predict(frames, past, actions)  # warm-up
        for _ in range(a.reps):
            for name, e in engines.items():
                t0 = time.perf_counter()
                e.predict(frames, past, actions)
                times[name].append(time.perf_counter() - t0)
    finally:
        for e in engines.values():
            e.close()
    med = {k: statistics.median(v) for k, v in times.items()}
    for name, m in med.items():
        print(f"{name:<64} median {m:.3f} s, best {min(times[name]):.3f} s")
    one, sharded = med.values()
    print(f"shards over in-process: {one / sharded:.2f}x; load average {os.getloadavg()[0]:.2f}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--weights", type=Path, default=checkpoint.DEFAULT_WEIGHTS)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--n", type=int, default=64)
    p.add_argument("--t", type=int, default=5)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--chunk", type=int, default=64)
    p.add_argument("--shards", type=int, default=2, help="the engine rows' worker processes")
    p.add_argument("--only-shards", action="store_true", help="only the engine rows")
    a = p.parse_args(argv)
    if a.only_shards:
        _shard_rows(a)
        return
    torch.set_num_threads(a.threads)
    if a.weights.exists():
        served, _ = checkpoint.load_model(a.weights)
        label = f"{served.config.name} ({a.weights.name})"
    else:
        served, label = DMVFNAct(CONFIGS["lean"]).eval(), "lean (random init: no weights file)"
    reference = DMVFNAct(CONFIGS["reference"]).eval()
    print(
        f"N={a.n} T={a.t} {a.size}x{a.size}, {a.threads} threads, chunk {a.chunk}, "
        f"{a.reps} reps, load average {os.getloadavg()[0]:.2f} (shared CPU)"
    )
    fast = FastRollout(served)
    kernel = "compiled kernel" if fast.kernel is not None else "no compiler: PyTorch form"
    rows: list[tuple[str, DMVFNAct, str, Callable[..., torch.Tensor] | None]] = [
        ("reference dense", reference, "dense", None),
        (f"{label} dense", served, "dense", None),
        (f"{label} routed", served, "routed", None),
        (f"{label} routed, fast rollout ({kernel})", served, "routed", fast.rollout),
    ]
    results = {}
    print(
        f"{'model':<64} {'params':>9} {'blocks':>6} {'median s':>9} {'best s':>7} "
        f"{'frames/s':>9} {'fr/cpu-s':>9} {'peak MB':>8}"
    )
    runs = {
        name: Measure(model, mode, a.n, a.t, a.size, a.chunk, ro) for name, model, mode, ro in rows
    }
    for _ in range(a.reps):  # round-robin: each row's repetitions spread over the whole run
        for run in runs.values():
            run.rep()
    for name, model, _, _ in rows:
        r = results[name] = runs[name].result()
        print(
            f"{name:<64} {parameter_count(model):>9} {r['blocks']:>6.2f} {r['median_s']:>9.3f} "
            f"{r['best_s']:>7.3f} {r['fps']:>9.1f} {r['cpu_fps']:>9.1f} {r['peak_mb']:>8.0f}"
        )
    ref = results["reference dense"]["fps"]
    for name in list(results)[1:]:
        print(f"speed-up of {name} over reference dense: {results[name]['fps'] / ref:.2f}x")
    wire_ms = _wire_ms(a.n, a.t, a.size, a.reps)
    print(
        f"wire, {a.n}x{a.t} frames as .npz (uint8, {wire_ms['bytes'] / 1e6:.1f} MB): encode "
        f"{wire_ms['encode']:.1f} ms, decode {wire_ms['decode']:.1f} ms (median)"
    )
    routed, served_fast = results[rows[2][0]], results[rows[3][0]]
    print(
        f"fast rollout over the reference routed rollout: {served_fast['fps'] / routed['fps']:.2f}x"
    )
    verdict = "meets" if served_fast["median_s"] <= 0.8 else "misses"
    print(
        f"served (fast, routed): {served_fast['median_s']:.3f} s for {a.n}x{a.t} frames "
        f"({verdict} the 0.8 s / 400 frames/s target); load average {os.getloadavg()[0]:.2f}"
    )
    _shard_rows(a)


if __name__ == "__main__":
    main()
