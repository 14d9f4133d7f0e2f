"""Held-out evaluation of DMVFN-Act: ``python -m services.predictor.evaluate``.

1. Per horizon step 1…T, PSNR and SSIM of the model against the true frames of held-out episodes
   (seeds never trained on), beside the copy-last-frame baseline.
2. Action sensitivity, what MPC needs: from held-out scenes, N candidate action sequences are
   predicted; the gripper fiducial (the vocabulary's magenta ``gripper`` colour) is segmented in
   O_t and in the last predicted frame, and its pixel displacement is correlated with the
   commanded 3-D end-effector displacement projected into the image with the scene's camera.
   The same is measured on the sim's own rollouts of those actions (the oracle upper bound).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from services.common.geometry import Camera
from services.predictor import checkpoint
from services.predictor.data import Episodes, gather_windows, load_episodes, to_chw
from services.predictor.model import DMVFNAct

GRIPPER_RGB = np.array([230, 40, 230], np.float32)  # vocabulary.json "gripper"
GRIPPER_TOL = 80.0  # RGB distance: predicted frames blend colours a little


def psnr(pred: Tensor, target: Tensor) -> Tensor:
    """Per image, frames in [0, 1] ``[..., 3, H, W]`` → dB."""
    mse = (pred - target).pow(2).mean((-3, -2, -1)).clamp_min(1e-10)
    return 10 * torch.log10(1.0 / mse)


def ssim(pred: Tensor, target: Tensor, window: int = 11, sigma: float = 1.5) -> Tensor:
    """Per image SSIM (Wang et al. 2004, Gaussian window), mean over channels and pixels."""
    shape = pred.shape
    x, y = pred.reshape(-1, 1, *shape[-2:]), target.reshape(-1, 1, *shape[-2:])
    g = torch.exp(-((torch.arange(window) - window // 2) ** 2) / (2 * sigma**2))
    g = (g / g.sum()).to(pred)
    k = (g[:, None] * g[None, :])[None, None]

    def blur(z: Tensor) -> Tensor:
        return F.conv2d(z, k)

    mx, my = blur(x), blur(y)
    vx, vy, cxy = blur(x * x) - mx**2, blur(y * y) - my**2, blur(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    s = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2))
    return s.reshape(*shape[:-3], -1).mean(-1)


def gripper_centroid(frames: np.ndarray, min_pixels: int = 3) -> np.ndarray:
    """uint8 ``[..., H, W, 3]`` → ``[..., 2]`` (u, v) centroid of fiducial pixels (NaN if none)."""
    mask = np.linalg.norm(frames.astype(np.float32) - GRIPPER_RGB, axis=-1) < GRIPPER_TOL
    h, w = mask.shape[-2:]
    count = mask.sum((-2, -1))
    u = (mask * np.arange(w)[None, :]).sum((-2, -1)) / np.maximum(count, 1)
    v = (mask * np.arange(h)[:, None]).sum((-2, -1)) / np.maximum(count, 1)
    out = np.stack([u, v], -1).astype(np.float64)
    out[count < min_pixels] = np.nan
    return out


def to_uint8(video: Tensor) -> np.ndarray:
    """``[..., 3, H, W]`` in [0, 1] → uint8 ``[..., H, W, 3]``."""
    return (video.movedim(-3, -1) * 255).round().clamp(0, 255).to(torch.uint8).numpy()


def horizon_metrics(
    model: DMVFNAct, ep: Episodes, horizon: int, stride: int, mode: str
) -> dict[str, list[float]]:
    """PSNR/SSIM per step of the model and of copy-last-frame over held-out windows."""
    starts = np.arange(0, ep.steps - horizon + 1, stride)
    e, j = np.meshgrid(np.arange(len(ep)), starts, indexing="ij")
    prev, cur, past, acts, targets = gather_windows(ep, e.ravel(), j.ravel(), horizon)
    sums: dict[str, np.ndarray] = {}
    for i in range(len(prev)):  # one history per rollout, as the planner sends them
        frames = to_chw(np.stack([prev[i], cur[i]]))
        video = model.rollout(
            frames, torch.from_numpy(past[i]), torch.from_numpy(acts[i : i + 1]), mode
        )[0]
        # the served output is uint8: score what a client receives
        video = to_chw(to_uint8(video))
        truth, copy = to_chw(targets[i]), frames[1:2].expand(horizon, -1, -1, -1)
        for name, value in (
            ("model_psnr", psnr(video, truth)),
            ("copy_last_psnr", psnr(copy, truth)),
            ("model_ssim", ssim(video, truth)),
            ("copy_last_ssim", ssim(copy, truth)),
        ):
            sums[name] = sums.get(name, 0) + value.numpy()
    out = {k: [round(float(x), 3) for x in v / len(prev)] for k, v in sums.items()}
    out["windows"] = [len(prev)]
    return out


def sensitivity_scenes(
    tasks: list[str], seeds: list[int], n: int, horizon: int, warmup: int, size: int
) -> list[dict[str, Any]]:
    """Held-out scenes: history after ``warmup`` exploratory steps, N random candidates, and
    the sim's own rollout of each candidate (oracle frames)."""
    from services.predictor.collect import Explorer
    from services.sim.core import make_env

    scenes = []
    for task in tasks:
        for seed in seeds:
            rng = np.random.default_rng([seed, 7])
            env = make_env(task, seed, image_size=(size, size))
            try:
                explorer, frames, acts = Explorer(rng), [env.render()[0]], []
                for _ in range(warmup):
                    a = explorer.act(env.ee_position())
                    env.act(a)
                    frames.append(env.render()[0])
                    acts.append(a)
                direction = rng.normal(0, 1, (n, 1, 3))
                direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
                speed = rng.uniform(0.0, 0.04, (n, 1, 1))
                cand = np.zeros((n, horizon, 7), np.float32)
                cand[..., :3] = direction * speed + rng.normal(0, 0.004, (n, horizon, 3))
                cand[..., 6] = acts[-1][6]
                scenes.append(
                    {
                        "history": np.stack(frames[-2:]),
                        "past": np.stack(acts[-2:]).astype(np.float32),
                        "actions": cand,
                        "ee": env.ee_position().copy(),
                        "camera": env.camera(),
                        "oracle": env.rollout(cand, (size, size)),
                    }
                )
            finally:
                env.close()
    return scenes


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    ok = np.isfinite(a).all(-1) & np.isfinite(b).all(-1)
    if ok.sum() < 3:
        return float("nan")
    return float(np.corrcoef(a[ok].ravel(), b[ok].ravel())[0, 1])


def action_sensitivity(model: DMVFNAct, scenes: list[dict[str, Any]], mode: str) -> dict[str, Any]:
    commanded, predicted, oracle = [], [], []
    for s in scenes:
        cam: Camera = s["camera"]
        disp = s["actions"][..., :3].sum(1).astype(np.float64)  # [N, 3] commanded, metres
        uv0, _ = cam.project(s["ee"][None])
        uv1, _ = cam.project(s["ee"][None] + disp)
        commanded.append(uv1 - uv0)
        video = model.rollout(
            to_chw(s["history"]), torch.from_numpy(s["past"]), torch.from_numpy(s["actions"]), mode
        )
        start = gripper_centroid(s["history"][1])
        predicted.append(gripper_centroid(to_uint8(video[:, -1])) - start)
        oracle.append(gripper_centroid(s["oracle"][:, -1]) - start)
    c, p, o = (np.concatenate(x) for x in (commanded, predicted, oracle))
    found = np.isfinite(p).all(-1)
    return {
        "corr_commanded_vs_predicted": round(_corr(c, p), 3),
        "corr_commanded_vs_predicted_u": round(_corr(c[:, :1], p[:, :1]), 3),
        "corr_commanded_vs_predicted_v": round(_corr(c[:, 1:], p[:, 1:]), 3),
        "corr_commanded_vs_oracle": round(_corr(c, o), 3),
        "corr_oracle_vs_predicted": round(_corr(o, p), 3),
        "mean_abs_commanded_px": round(float(np.abs(c).mean()), 2),
        "mean_abs_predicted_px": round(float(np.nanmean(np.abs(p))), 2),
        "candidates": len(c),
        "gripper_found_fraction": round(float(found.mean()), 3),
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--weights", type=Path, default=checkpoint.DEFAULT_WEIGHTS)
    p.add_argument("--heldout", type=Path, default=Path("data/heldout"))
    p.add_argument("--horizon", type=int, default=5)
    p.add_argument("--stride", type=int, default=6, help="window starts every this many steps")
    p.add_argument("--mode", default="routed", choices=["routed", "dense"])
    p.add_argument("--tasks", default="all")
    p.add_argument("--seeds", default="2000:2004", help="sensitivity scenes (held-out seeds)")
    p.add_argument("--candidates", type=int, default=32)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--write", action="store_true", help="save beside the weights for /model")
    a = p.parse_args(argv)
    from services.predictor.collect import parse_range
    from services.sim.core import TASKS

    torch.set_num_threads(a.threads)
    model, _ = checkpoint.load_model(a.weights)
    t0 = time.perf_counter()
    ep = load_episodes(a.heldout)
    result: dict[str, Any] = {
        "heldout": {
            "episodes": len(ep),
            "seeds": sorted({int(s) for s in ep.seed}),
            "tasks": sorted(set(ep.task.tolist())),
        },
        "mode": a.mode,
        "horizon": horizon_metrics(model, ep, a.horizon, a.stride, a.mode),
    }
    tasks = sorted(TASKS) if a.tasks == "all" else a.tasks.split(",")
    scenes = sensitivity_scenes(tasks, parse_range(a.seeds), a.candidates, a.horizon, 6, 64)
    result["action_sensitivity"] = action_sensitivity(model, scenes, a.mode)
    result["sensitivity_scenes"] = {"tasks": tasks, "seeds": parse_range(a.seeds)}
    result["eval_s"] = round(time.perf_counter() - t0, 1)
    h = result["horizon"]
    print("step  model PSNR  copy-last PSNR  model SSIM  copy-last SSIM")
    for t in range(a.horizon):
        print(
            f"{t + 1:>4}  {h['model_psnr'][t]:>10.2f}  {h['copy_last_psnr'][t]:>14.2f}  "
            f"{h['model_ssim'][t]:>10.4f}  {h['copy_last_ssim'][t]:>14.4f}"
        )
    print(json.dumps(result["action_sensitivity"], indent=1))
    if a.write:
        out = a.weights.with_suffix(".metrics.json")
        out.write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
