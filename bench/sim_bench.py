"""Sim speed: step latency (IK + physics + render) and oracle rollout throughput.

    python -m bench.sim_bench [--steps 100] [--size 128] [--rollout-size 64]

Prints p50/p95 of one ``env.step`` at 128×128 (IK, 24 physics substeps, TinyRenderer RGB+depth,
PNG/npy encoding of the Observation) and the same without the encoding, a bare
``getCameraImage`` at the same size in the same run (the floor), and rollout frames/s at 64×64.
"""

from __future__ import annotations

import argparse
import asyncio
import time

import numpy as np
import pybullet as pb

from services.sim.core import SimEnv, make_env


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs) * 1000.0, q))


def row(name: str, xs: list[float]) -> None:
    print(f"  {name:<40} p50 {pct(xs, 50):6.2f} ms  p95 {pct(xs, 95):6.2f} ms")


def ik_accuracy(env: SimEnv, rng: np.random.Generator, n: int = 100) -> None:
    """IK checked by forward kinematics (joints set to the solution), and tracking after a step."""
    c, uid, lim = env.world.client, env.robot.uid, env.limits
    sid = env.snapshot()
    down = np.diag([1.0, -1.0, -1.0])
    near, far, track = [], [], []
    for _ in range(n):
        env.restore(sid)
        d = rng.uniform(-1, 1, 3) * lim.max_step_m / np.sqrt(3)
        target = env.robot.state.target_pos + d
        for j, q in enumerate(env.robot.ik(target, down)):  # one call, as in a step
            c.resetJointState(uid, j, q)
        near.append(float(np.linalg.norm(env.robot.ee_position() - target)))
        env.restore(sid)
        env.act(np.array([*d, 0, 0, 0, 0]))  # the same through the motors and physics
        track.append(float(np.linalg.norm(env.ee_position() - target)))
        far_target = rng.uniform(lim.workspace_min_m, lim.workspace_max_m)
        if np.hypot(*far_target[:2]) > lim.max_reach_m:  # the sim clips such targets
            far_target[:2] *= lim.max_reach_m / np.hypot(*far_target[:2])
        env.robot.teleport(far_target, down, grip_closed=False)  # 4 IK passes
        far.append(float(np.linalg.norm(env.robot.ee_position() - far_target)))
    env.restore(sid)
    for name, xs in (
        ("IK by FK, target <= 5 cm away (1 call)", near),
        ("IK by FK, anywhere in the workspace (4 calls)", far),
        ("tracking after one step (motors + physics)", track),
    ):
        mm = np.asarray(xs) * 1000
        print(f"  {name:<48} median {np.median(mm):7.3f} mm  p95 {np.percentile(mm, 95):7.3f} mm")


async def rest_latency(size: int, steps: int) -> tuple[list[float], float]:
    """POST /envs/{id}/step through SimClient over in-process ASGI (no sockets), and a rollout."""
    import httpx

    from services.common.sim_api import SimClient
    from services.sim.app import create_app

    app = create_app()
    async with SimClient("http://sim", transport=httpx.ASGITransport(app)) as sim:
        env = await sim.create("put_in_bowl", seed=0, width=size, height=size)
        times = []
        for i in range(steps):
            a = [0.01 * np.sin(i / 5), 0.01 * np.cos(i / 5), 0.0, 0, 0, 0, 0]
            t0 = time.perf_counter()
            await sim.step(env.env_id, a)
            times.append(time.perf_counter() - t0)
        actions = np.zeros((10, 10, 7), np.float32)
        t0 = time.perf_counter()
        await sim.rollout(env.env_id, actions, 64, 64)
        fps = 100 / (time.perf_counter() - t0)
        await sim.delete(env.env_id)
    return times, fps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--task", default="put_in_bowl")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--rollout-size", type=int, default=64)
    ap.add_argument("--rollout", default="10x10", help="N x T")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    s = args.size
    env = make_env(args.task, 0, (s, s))

    def random_action() -> np.ndarray:
        a = rng.uniform(-0.03, 0.03, 7)
        a[3:6] *= 3
        a[6] = float(rng.random() > 0.5)
        return a

    full, bare_step, render, camera = [], [], [], []
    for i in range(args.steps):
        if i % 30 == 0:  # keep the arm inside the workspace, away from the limits
            env.robot.teleport(np.array([0.5, 0.0, 0.2]), np.diag([1.0, -1, -1]), False)
        t0 = time.perf_counter()
        env.step(random_action())
        t1 = time.perf_counter()
        env.act(random_action())
        t2 = time.perf_counter()
        env.world.render(s, s)
        t3 = time.perf_counter()
        env.world.client.getCameraImage(
            s,
            s,
            env.world._view,
            env.world.client.computeProjectionMatrixFOV(
                env.world.camera_config.fov_y_deg, 1, 0.05, 4
            ),
            shadow=0,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK,
        )
        t4 = time.perf_counter()
        full.append(t1 - t0)
        bare_step.append(t2 - t1)
        render.append(t3 - t2)
        camera.append(t4 - t3)
    print(f"task {args.task}, {args.steps} steps, image {s}x{s}")
    row("step (IK + physics + render + encode)", full)
    row("act  (IK + physics, no render)", bare_step)
    row("render (RGB + metric depth)", render)
    row("bare getCameraImage, same scene", camera)
    print(f"  step p50 / bare getCameraImage p50 = {pct(full, 50) / pct(camera, 50):.2f}")
    stock = make_env(args.task, 0, (s, s), low_poly_robot=False)
    stock_render = []
    for _ in range(max(10, args.steps // 5)):
        t0 = time.perf_counter()
        stock.world.render(s, s)
        stock_render.append(time.perf_counter() - t0)
    stock.close()
    row("render with the stock Panda meshes", stock_render)
    fresh = make_env(args.task, 1, (s, s))  # from the home pose, not wherever the loop left it
    ik_accuracy(fresh, rng)
    fresh.close()
    n, t = (int(v) for v in args.rollout.split("x"))
    actions = np.stack([np.stack([random_action() for _ in range(t)]) for _ in range(n)])
    r = args.rollout_size
    env.rollout(actions[:1, :2], (r, r))  # warm-up
    t0 = time.perf_counter()
    frames = env.rollout(actions, (r, r))
    dt = time.perf_counter() - t0
    bare = []
    for _ in range(20):
        t1 = time.perf_counter()
        env.world.render(r, r)
        bare.append(time.perf_counter() - t1)
    fps = frames.shape[0] * frames.shape[1] / dt
    print(
        f"rollout {n}x{t} at {r}x{r}: {dt:.2f} s, {fps:.1f} frames/s "
        f"(render alone {1000 / pct(bare, 50):.1f} frames/s)"
    )
    env.close()
    rest, rest_fps = asyncio.run(rest_latency(s, min(args.steps, 50)))
    row(f"REST step via SimClient ({s}x{s}, JSON+PNG)", rest)
    print(f"  REST rollout 10x10 at 64x64 (npz in/out): {rest_fps:.1f} frames/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
