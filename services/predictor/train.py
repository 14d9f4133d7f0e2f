"""Train DMVFN-Act on collected episodes: ``python -m services.predictor.train``.

Laplacian-pyramid L1 over the 9 block outputs (weights 0.8^(8−i)), AdamW (weight decay 1e-3),
linear warm-up then cosine decay, a tqdm progress bar, fixed seeds, and a resumable checkpoint
(model, optimiser, scheduler, step) written every ``--save-every`` steps and on Ctrl-C/SIGTERM.
Each batch is unrolled ``--rollout`` steps on the model's own predictions (Eq. 7), so it learns to
keep predicting from frames it made itself, as it must in the planner.

Resume (or add steps) with ``--resume``; ``--export`` writes the slim weights file that ships.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import time
from pathlib import Path
from types import FrameType
from typing import Any

import torch
from tqdm import tqdm

from services.predictor import checkpoint
from services.predictor.data import Window, WindowSampler, load_episodes
from services.predictor.loss import dmvfn_loss
from services.predictor.model import CONFIGS, DMVFNAct, ModelConfig, parameter_count


def lr_factor(step: int, progress: float, warmup: int, floor: float) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine from 1 down to ``floor`` (of the peak)
    as ``progress`` goes 0 → 1."""
    if step < warmup:
        return (step + 1) / warmup
    return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


def progress(step: int, steps: int, wall_s: float, minutes: float | None) -> float:
    """Schedule position: by steps, or by the wall-time budget when that runs out first
    (the CPU is shared, so the step rate is not known in advance)."""
    by_time = 0.0 if minutes is None else wall_s / (minutes * 60)
    return max(step / steps, by_time)


def train_step(model: DMVFNAct, w: Window) -> tuple[torch.Tensor, float]:
    """Loss of one batch unrolled over its K steps; returns (loss, last-step L1 of the output)."""
    img0, img1 = w.prev, w.cur
    a_prev, a_cur = w.past[:, 0], w.past[:, 1]
    loss = w.cur.new_zeros(())
    k_steps = w.actions.shape[1]
    l1 = 0.0
    for k in range(k_steps):
        a_next = w.actions[:, k]
        outs = model.forward_train(img0, img1, model.condition(a_prev, a_cur, a_next))
        loss = loss + dmvfn_loss(outs, w.targets[:, k]) / k_steps
        l1 = float((outs[-1].detach() - w.targets[:, k]).abs().mean())
        img0, img1, a_prev, a_cur = img1, outs[-1], a_cur, a_next
    return loss, l1


def build(args: argparse.Namespace) -> tuple[DMVFNAct, dict[str, Any]]:
    if args.resume and args.checkpoint.exists():
        state = checkpoint.load_state(args.checkpoint)
        model = DMVFNAct(ModelConfig.from_dict(state["config"]))
        model.load_state_dict(state["model"])
        return model, state
    return DMVFNAct(CONFIGS[args.config]), {}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", type=Path, default=Path("data/episodes"))
    p.add_argument("--checkpoint", type=Path, default=Path("data/train/dmvfn_act.ckpt"))
    p.add_argument("--export", type=Path, default=None, help="slim weights file to write at end")
    p.add_argument("--config", default="lean", choices=sorted(CONFIGS))
    p.add_argument("--steps", type=int, default=6000, help="total optimiser steps (schedule)")
    p.add_argument("--minutes", type=float, default=None, help="training wall-time budget")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--rollout", type=int, default=2, help="K steps unrolled per batch")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--min-lr-frac", type=float, default=1e-3)
    p.add_argument("--warmup", type=int, default=100)
    p.add_argument("--weight-decay", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--save-every", type=int, default=200)
    p.add_argument("--log-every", type=int, default=50, help="rows of the .log.jsonl file")
    p.add_argument("--resume", action="store_true")
    args = p.parse_args(argv)

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    episodes = load_episodes(args.data)
    model, state = build(args)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    step = int(state.get("step", 0))
    wall_s = float(state.get("wall_s", 0.0))
    if state:
        opt.load_state_dict(state["optimizer"])
        torch.manual_seed(args.seed + step)
    sampler = WindowSampler(episodes, args.rollout, seed=args.seed * 100_003 + step)
    log_path = args.checkpoint.with_suffix(".log.jsonl")
    args.checkpoint.parent.mkdir(parents=True, exist_ok=True)
    info = {
        "episodes": len(episodes),
        "frames": int(episodes.frames.shape[0] * episodes.frames.shape[1]),
        "tasks": sorted(set(episodes.task.tolist())),
        "seeds": [int(episodes.seed.min()), int(episodes.seed.max())],
        "params": parameter_count(model),
        "batch": args.batch,
        "rollout": args.rollout,
        "lr": args.lr,
    }
    print(json.dumps(info), flush=True)

    stop = {"now": False}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    def save() -> None:
        checkpoint.save(
            args.checkpoint, model, step=step, wall_s=wall_s, data=info, optimizer=opt.state_dict()
        )

    ema = None
    bar = tqdm(total=args.steps, initial=step, desc="train", unit="step", mininterval=5)
    while not stop["now"]:
        pos = progress(step, args.steps, wall_s, args.minutes)
        if pos >= 1.0:
            break
        lr = args.lr * lr_factor(step, pos, args.warmup, args.min_lr_frac)
        for group in opt.param_groups:
            group["lr"] = lr
        t0 = time.perf_counter()
        loss, l1 = train_step(model, sampler.sample(args.batch))
        opt.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        wall_s += time.perf_counter() - t0
        value = float(loss.detach())
        ema = value if ema is None else 0.98 * ema + 0.02 * value
        bar.update(1)
        bar.set_postfix(loss=f"{ema:.4f}", l1=f"{l1:.4f}", lr=f"{lr:.1e}")
        if step % args.log_every == 0:
            with open(log_path, "a") as f:
                row = {"step": step, "loss_ema": ema, "l1": l1, "lr": lr, "wall_s": wall_s}
                f.write(json.dumps(row))
                f.write("\n")
        if step % args.save_every == 0:
            save()
    bar.close()
    save()
    print(f"saved step {step} ({wall_s / 60:.1f} min of training) to {args.checkpoint}")
    if args.export is not None:
        training = {**info, "steps": step, "wall_s": round(wall_s, 1), "loss_ema": ema}
        checkpoint.save(args.export, model.eval(), training=training)
        print(f"exported {args.export} ({args.export.stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
