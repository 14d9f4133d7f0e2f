"""Decision quality of VLMPC: does its cost rank the N candidates by what they really achieve?

On dev-seed states of every task (from expert, noisy-expert and VLMPC's own rollouts), one
VLMPC step runs exactly as in an episode — the gateway's φs/φC answers (in-process gateway app,
``local`` backend), conditional sampling, DMVFN-Act prediction (the predictor's engine and
weights), tracking, pixel cost (Eq. 8), VLM cost (Eq. 12), switcher (Eq. 15) — and again with
the sim's own rollouts as frames (``vlmpc-oracle``; the same candidates). Each candidate is then
executed from a snapshot and scored by its true progress (``services.sim.progress``, metres of
work done in T steps). Prints a table per task and frame source; ``--out`` writes the JSON.

    python -m bench.decision_bench                      # 8 states per task, N=64, T=5
    python -m bench.decision_bench --quick              # 1 state per task, N=8, T=3
    python -m bench.decision_bench --tasks put_in_bowl --states-per-task 4 --input goal
"""

from __future__ import annotations

import argparse
import asyncio
import copy
import hashlib
import json
import math
import time
from contextlib import AsyncExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import torch

from bench.decision_metrics import selection_table, spearman, state_metrics, summarise, table
from services.common import codecs
from services.common.gateway_api import GatewayClient
from services.common.schemas import Observation, TaskSpec
from services.common.seeds import split_of, split_seeds
from services.planner.base import Clients, EpisodeContext, History, make_planner
from services.planner.deps import DependencyError
from services.planner.episode_inputs import step_seed
from services.planner.pixel_cost import pixel_cost
from services.planner.selection import parse_spec, select
from services.planner.settings import PlannerSettings
from services.planner.tracker import centres
from services.planner.vlmpc import resize_rgb
from services.predictor.engine import Engine
from services.predictor.settings import PredictorSettings
from services.sim.core import TASKS, SimEnv, make_env
from services.sim.expert import Expert
from services.sim.progress import distance_to_go_m
from services.vlm_gateway.app import create_app as create_gateway_app

SOURCES = ("expert", "noisy", "planner")  # where the benchmark's states come from
NOISE_M = 0.01  # noisy expert: per-axis translation noise, metres per step
NOISE_GRIP_FLIP_P = 0.1  # ... and the chance of the opposite gripper command
SEED_OFFSET = 500  # dev seeds from here on: away from the first few used while tuning rules
SELECTIONS = (  # the rules of services/planner/selection.py a run scores by default
    "argmin,margin:0.1,margin:0.2,margin:0.4,elite:4,elite:8,elite:16,"
    "softmin:0.05,softmin:0.1,softmin:0.2"
)


@dataclass
class Recorder:
    """Stands in for the predictor and sim clients in-process; keeps what one step asked for."""

    engine: Engine
    env: SimEnv | None = None
    calls: list[tuple[str, np.ndarray, np.ndarray]] = field(default_factory=list)

    async def predict(self, history: np.ndarray, past: np.ndarray, actions: np.ndarray) -> Any:
        frames = self.engine.predict(history, past, actions)
        self.calls.append(("model", np.array(actions), frames))
        return frames

    async def rollout(self, env_id: str, actions: np.ndarray, width: int, height: int) -> Any:
        assert self.env is not None
        frames = self.env.rollout(np.asarray(actions), size=(width, height))
        self.calls.append(("oracle", np.array(actions), frames))
        return frames


def state_digest(obs: Observation) -> str:
    """What identifies a state across runs: its image and depth. A planner state's lead-in
    follows the planner's settings, so two runs reach the same (task, seed, step) elsewhere."""
    return hashlib.sha1(f"{obs.rgb}|{obs.depth}".encode()).hexdigest()[:16]


@dataclass
class State:
    """An env put into a benchmark state, with the planner context it would have there."""

    env: SimEnv
    source: str
    step: int
    history: History
    planner_state: dict[str, Any]


def parse_param(kv: str) -> tuple[str, Any]:
    """``K=V`` → (K, V), V decoded as JSON where it is JSON (a list such as
    ``aim_height_verbs=["pick","wipe"]``), else the text as written (``tracker_lost=moved``)."""
    k, v = kv.split("=", 1)
    try:
        return k, json.loads(v)
    except json.JSONDecodeError:
        return k, v


class Bench:
    def __init__(self, args: argparse.Namespace, clients: Clients, rec: Recorder) -> None:
        self.args, self.clients, self.rec = args, clients, rec
        params = dict(parse_param(kv) for kv in args.param)
        self.settings = PlannerSettings(num_samples=args.n, horizon=args.t, **params)
        self.model = make_planner("vlmpc", self.settings)
        self.oracle = make_planner("vlmpc-oracle", self.settings)
        self.tracked: dict[str, Any] = {}  # frame source → the last step's tracked boxes
        if args.dump:
            for src, planner in (("model", self.model), ("oracle", self.oracle)):
                planner._vlm_cost = self._spy(src, planner._vlm_cost)  # type: ignore[attr-defined]

    def _spy(self, src: str, fn: Any) -> Any:
        def wrapped(loc: Any, *args: Any) -> Any:
            cost, tracked = fn(loc, *args)
            labels = ["gripper", loc.sub_goal_name, *(b.label for b in loc.interference)]
            c = np.round(centres(tracked).numpy(), 2).tolist()
            self.tracked[src] = {"labels": labels, "centres": c}
            return cost, tracked

        return wrapped

    def task_view(self, env: SimEnv) -> TaskSpec:
        """What the planner is given: as in an episode (evaluation protocol v2) for ``language``
        and ``goal``; ``both`` gives the instruction and the goal image, so that φD's switch
        between the pixel and the VLM cost (Eq. 15) is exercised with language answers."""
        lang = TaskSpec(task=env.task_name, instruction=env.instruction)
        if self.args.input == "language":
            return lang
        goal = codecs.encode_png(env.goal_image())
        if self.args.input == "goal":
            return TaskSpec(goal_image=goal)
        return lang.model_copy(update={"goal_image": goal})

    def context(self, st: State, task: TaskSpec, obs: Observation | None = None) -> EpisodeContext:
        return EpisodeContext.from_observation(
            obs or st.env.observe(), task, self.clients, self.settings,
            seed=step_seed(st.env.seed, st.step), history=st.history, env_id="bench",
            state=copy.deepcopy(st.planner_state),
        )  # fmt: skip

    async def reach(self, task: str, seed: int, source: str, rng: np.random.Generator) -> State:
        """Run ``source`` from the seed's reset for a random number of steps (unsolved)."""
        expert_len = self.expert_length(task, seed)
        cap = min(expert_len, self.args.planner_steps) if source == "planner" else expert_len
        # --from-fraction: the later part of a rollout only (a wipe is the last third of one)
        k = int(rng.integers(int(self.args.from_fraction * cap), max(cap, 1)))
        env = make_env(task, seed)
        st = State(env, source, 0, History.initial(env.render()[0]), {})
        expert, view = Expert(env), self.task_view(env)
        for _ in range(k):
            if source == "planner":
                ctx = self.context(st, view)
                action = np.asarray((await self.model.step(ctx)).actions[0], np.float32)
                st.planner_state = ctx.state
            else:
                action = expert.act()
                if source == "noisy":
                    action[:3] += rng.normal(0.0, NOISE_M, 3).astype(np.float32)
                    if rng.random() < NOISE_GRIP_FLIP_P:
                        action[6] = 1.0 - action[6]
            rgb = env.render()[0]
            _, done, _ = env.act(action)
            st.history, st.step = st.history.advanced(rgb, action[None]), st.step + 1
            if done:  # solved (or out of steps) before k: the state before this step will do
                break
        if env.info()["task_success"]:
            env.close()
            return await self.reach(task, seed, source, rng)  # another k
        return st

    @staticmethod
    def expert_length(task: str, seed: int) -> int:
        env = make_env(task, seed, (32, 32))
        expert, n = Expert(env), 0
        while n < env.step_limit and not env.act(expert.act())[1]:
            n += 1
        env.close()
        return n

    def true_progress(self, env: SimEnv, seq: np.ndarray) -> np.ndarray:
        before = distance_to_go_m(env)
        sid, out = env.snapshot(), np.empty(len(seq))
        try:
            for i, actions in enumerate(seq):
                env.restore(sid)
                for a in actions:
                    env.act(a)
                out[i] = before - distance_to_go_m(env)
        finally:
            env.restore(sid)
            env.drop_snapshot(sid)
        return out

    async def evaluate(self, st: State) -> dict[str, Any]:
        view = self.task_view(st.env)
        goal = torch.from_numpy(resize_rgb(st.env.goal_image(), self.settings.image_size))
        self.rec.env, traces, frames, seqs = st.env, {}, {}, {}
        self.tracked.clear()
        obs = st.env.observe()  # both steps start from this state (a rollout restores it)
        for src, planner in (("model", self.model), ("oracle", self.oracle)):
            self.rec.calls.clear()
            traces[src] = (await planner.step(self.context(st, view, obs))).trace
            (kind, seqs[src], frames[src]), *_ = self.rec.calls
            assert kind == src
        # the same candidates for both frame sources: only the frames differ
        assert np.array_equal(seqs["model"], seqs["oracle"])
        seq = seqs["model"]
        progress = self.true_progress(st.env, seq)
        costs: dict[str, dict[str, Any]] = {}
        for src, tr in traces.items():
            vlm = tr["costs"]["vlm"]
            costs[src] = {
                "total": None if tr["no_cost"] else np.asarray(tr["costs"]["total"]),
                "pixel": pixel_cost(torch.from_numpy(frames[src]), goal).numpy(),
                "vlm": None if vlm is None else np.asarray(vlm),
            }
        chosen = {src: int(tr["chosen_index"]) for src, tr in traces.items()}
        row = state_metrics(progress, costs, chosen)
        row["selections"] = self.selections(st.env, seq, progress, costs)
        if self.args.dump:  # what an offline look at other costs and rules needs
            row["candidates"] = {
                "sequences": np.round(seq, 5).tolist(),
                "costs": {src: {k: None if v is None else np.round(v, 5).tolist()
                                for k, v in terms.items()} for src, terms in costs.items()},
                "tracked": dict(self.tracked),
                "localize": traces["model"]["vlm"].get("localize", {}).get("result"),
                "direction": traces["model"]["vlm"].get("direction", {}).get("result"),
                "gripper_closed": bool(obs.gripper_closed),
                "gripper_width_m": float(obs.gripper_width_m),
            }  # fmt: skip
        vm, vo = costs["model"]["vlm"], costs["oracle"]["vlm"]
        loc = traces["model"]["vlm"].get("localize", {}).get("result", {})
        return {
            **row,
            "task": st.env.task_name, "seed": st.env.seed, "source": st.source, "step": st.step,
            "state": state_digest(obs),
            "no_cost": bool(traces["model"]["no_cost"]),
            "gripper_choice": bool(np.ptp(seq[:, :, 6]) > 0),
            "vlm_model_vs_oracle": None if vm is None or vo is None else spearman(vm, vo),
            "w_D": traces["model"]["w_D"], "sub_goal": loc.get("sub_goal_name"),
            "chosen": chosen, "progress_m": np.round(progress, 5).tolist(),
        }  # fmt: skip

    def selections(
        self, env: SimEnv, seq: np.ndarray, progress: np.ndarray, costs: dict[str, Any]
    ) -> dict[str, dict[str, float]]:
        """Per frame source and selection rule (``--selections``): the regret of what the rule
        executes against the best candidate (a blend of candidates is run from the snapshot,
        so it may beat every candidate: negative regret)."""
        out: dict[str, dict[str, float]] = {}
        candidates = torch.from_numpy(seq)
        for src, terms in costs.items():
            if terms["total"] is None:
                continue
            total = torch.from_numpy(np.asarray(terms["total"], np.float32))
            picks = {spec: select(spec, candidates, total) for spec in self.args.selections}
            blends = [k for k, p in picks.items() if p.index is None]
            achieved = {
                k: float(progress[p.index]) for k, p in picks.items() if p.index is not None
            }
            if blends:  # executed from the snapshot: not one of the candidates already scored
                run = self.true_progress(env, np.stack([picks[k].sequence.numpy() for k in blends]))
                achieved.update(zip(blends, run.tolist(), strict=True))
            out[src] = {k: round(float(progress.max()) - achieved[k], 6) for k in picks}
        return out

    def done_states(self) -> dict[tuple[str, int], dict[str, Any]]:
        """States an interrupted run with this config already scored (``--resume``)."""
        path = partial_path(self.args.out)
        if path is None or not self.args.resume or not path.exists():
            return {}
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        return {(r["task"], r["seed"]): r["row"] for r in rows if r["config"] == self.config()}

    async def run(self) -> dict[str, Any]:
        a, rows, done = self.args, [], self.done_states()
        partial = partial_path(a.out)
        if partial is not None:
            partial.parent.mkdir(parents=True, exist_ok=True)
            if not done:
                partial.write_text("")
        for task in a.tasks:
            seeds = split_seeds("dev", a.states_per_task, a.seed_offset)
            for j, seed in enumerate(seeds):
                assert split_of(seed) == "dev"
                if (task, seed) in done:
                    rows.append(done[(task, seed)])
                    continue
                rng = np.random.default_rng(seed)
                # by the task's place in the registry, not in --tasks: a run on some tasks scores
                # the same states as one on all (paired comparisons of settings)
                k = list(TASKS).index(task) if task in TASKS else a.tasks.index(task)
                source = a.sources[(j + k) % len(a.sources)]
                t0 = time.perf_counter()
                st = await self.reach(task, seed, source, rng)
                try:
                    row = await self.evaluate(st)
                finally:
                    st.env.close()
                row["wall_s"] = round(time.perf_counter() - t0, 1)
                rows.append(row)
                if partial is not None:  # one line per scored state: an interrupted run resumes
                    line = {"config": self.config(), "task": task, "seed": seed, "row": row}
                    with partial.open("a") as f:
                        f.write(json.dumps(finite(line), allow_nan=False) + "\n")
                if not a.quiet:
                    m = row["model"].get("total", {})
                    print(f"{task} seed {seed} {source} step {st.step}: ρ(model total) "
                          f"{m.get('spearman', float('nan')):.2f}, regret chosen "
                          f"{m.get('regret_m', float('nan')) * 1000:.1f} mm, mean "
                          f"{row['regret_mean_candidate_m'] * 1000:.1f} mm ({row['wall_s']} s)",
                          flush=True)  # fmt: skip
        summary = {t: summarise([r for r in rows if r["task"] == t]) for t in a.tasks}
        by_source = {s: summarise([r for r in rows if r["source"] == s]) for s in a.sources}
        by_source = {k: v for k, v in by_source.items() if v["states"]}
        by_source["all"] = summarise(rows)  # every state pooled: the look-ahead's overall gain
        return {"config": self.config(), "summary": summary, "by_source": by_source,
                "states": rows}  # fmt: skip

    def config(self) -> dict[str, Any]:
        a = self.args
        return {"N": a.n, "T": a.t, "input": a.input, "states_per_task": a.states_per_task,
                "seed_offset": a.seed_offset, "planner_steps": a.planner_steps,
                "weights": self.rec.engine.weights.name, "sha256": self.rec.engine.sha256[:12],
                "progress_m": "services.sim.progress.distance_to_go_m, before - after",
                "params": a.param, "selections": a.selections, "dump": a.dump,
                **({"sources": a.sources} if a.sources != list(SOURCES) else {}),
                **({"from_fraction": a.from_fraction} if a.from_fraction else {})}  # fmt: skip


async def bench(args: argparse.Namespace) -> dict[str, Any]:
    engine = Engine.load(args.weights or PredictorSettings().weights, threads=args.threads)
    rec = Recorder(engine)
    gw_app = create_gateway_app(redis_url=None)
    async with AsyncExitStack() as stack:
        await stack.enter_async_context(gw_app.router.lifespan_context(gw_app))
        gw = await stack.enter_async_context(
            GatewayClient("http://gateway", transport=httpx.ASGITransport(gw_app))
        )
        return await Bench(args, Clients(sim=rec, gateway=gw, predictor=rec), rec).run()


def partial_path(out: Path | None) -> Path | None:
    return None if out is None else out.with_name(out.name + ".partial.jsonl")


def finite(x: Any) -> Any:
    """The result with NaN (an undefined ρ) as null: strict JSON."""
    if isinstance(x, dict):
        return {k: finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [finite(v) for v in x]
    return None if isinstance(x, float) and not math.isfinite(x) else x


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--tasks", default=",".join(TASKS), help="comma-separated task families")
    ap.add_argument("--states-per-task", type=int, default=8)
    ap.add_argument("-n", type=int, default=64, help="N candidate sequences")
    ap.add_argument("-t", type=int, default=5, help="T horizon")
    ap.add_argument("--input", choices=["language", "goal", "both"], default="language")
    ap.add_argument("--planner-steps", type=int, default=12, help="longest VLMPC lead-in")
    ap.add_argument("--seed-offset", type=int, default=SEED_OFFSET, help="first dev seed")
    ap.add_argument("--weights", type=Path, default=None, help="default: the predictor's")
    ap.add_argument("--threads", type=int, default=2, help="predictor torch threads")
    ap.add_argument("--out", type=Path, default=None, help="write the JSON here")
    ap.add_argument("--quick", action="store_true", help="1 state per task, N=8, T=3")
    ap.add_argument(
        "--param", action="append", default=[], metavar="K=V",
        help="a planner setting for both planners (e.g. vlm_cost_target=aim; a JSON value is "
        "decoded: aim_height_verbs=[\"pick\"]); repeatable",
    )  # fmt: skip
    ap.add_argument(
        "--selections", default=SELECTIONS,
        help="comma-separated selection rules (services/planner/selection.py) to score",
    )  # fmt: skip
    ap.add_argument(
        "--dump",
        action="store_true",
        help="--out keeps every candidate's "
        "sequence, costs and tracked centres (for offline analysis)",
    )
    ap.add_argument(
        "--resume",
        action="store_true",
        help="keep the states an interrupted "
        "run with the same settings wrote to <out>.partial.jsonl",
    )
    ap.add_argument(
        "--sources", default=",".join(SOURCES),
        help=f"comma-separated state sources, taken in turn ({', '.join(SOURCES)})",
    )  # fmt: skip
    ap.add_argument(
        "--from-fraction", type=float, default=0.0, metavar="F",
        help="states from the rollouts' later part only: a random step in [F·length, length)",
    )  # fmt: skip
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    args.tasks = args.tasks.split(",")
    args.selections = args.selections.split(",") if args.selections else []
    args.sources = args.sources.split(",")
    if unknown := sorted(set(args.sources) - set(SOURCES)):
        ap.error(f"unknown sources: {', '.join(unknown)}")
    if not 0.0 <= args.from_fraction < 1.0:
        ap.error("--from-fraction must be in [0, 1)")
    for spec in args.selections:
        try:
            parse_spec(spec)
        except ValueError as e:
            ap.error(str(e))
    if unknown := sorted(set(args.tasks) - set(TASKS)):
        ap.error(f"unknown tasks: {', '.join(unknown)}")
    if args.quick:
        args.states_per_task, args.n, args.t, args.planner_steps = 1, 8, 3, 3
    return args


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    try:
        result = asyncio.run(bench(args))
    except DependencyError as e:  # e.g. goal input the gateway cannot plan from (a 4xx)
        raise SystemExit(f"decision bench: a planner step failed: {e}") from e
    c = result["config"]
    print(f"\ndecision benchmark: N={c['N']} T={c['T']}, {c['input']} input, "
          f"{c['states_per_task']} dev-seed states per task, weights {c['weights']}")  # fmt: skip
    print(
        "ρ: Spearman(−cost, true progress), mean over states; regret: best candidate's true "
        "progress minus the pick's (mm); mean = candidate 0 (μ_t)"
    )
    print(table(result["summary"]))
    print("\nby state source, all tasks (all: every state pooled):")
    print(table(result["by_source"]))
    if args.selections:
        print("\nselection rules (what is executed; regret against the best candidate):")
        print(selection_table({**result["summary"], "all": result["by_source"]["all"]}))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(finite(result), indent=1, allow_nan=False))
        partial = partial_path(args.out)
        if partial is not None:
            partial.unlink(missing_ok=True)
        print(f"written {args.out}")
    return result


if __name__ == "__main__":
    main()
