"""``python -m services.eval`` — the evaluation harness: the paper's tables in simulation.

  run     tasks × methods × task inputs × seeds against the running planner (or a stack it
          starts itself with --launch); resumable: finished episodes are not rerun.
  report  CSV, Markdown tables, plots and the README's results section from a run folder.
  cache-check  the same episodes twice in a row: wall time, gateway upstream calls, cache hits.

Examples::

    python -m services.eval run --name full --tasks all --methods all --seeds 0-9 --launch
    python -m services.eval report --name full --readme README.md
    # against docker compose (the planner published on :8000):
    PLANNER_URL=http://127.0.0.1:8000 python -m services.eval run --name compose --seeds 0-4
    # over two planner replicas sharing Redis (docs/deploy.md):
    python -m services.eval run --name pool --planner-url http://a:8000,http://b:8000
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
from pathlib import Path

from services.common.settings import ServiceURLs
from services.eval.matrix import (
    INPUTS,
    METHODS,
    TASKS,
    RunDir,
    build_matrix,
    parse_names,
    parse_seeds,
    parse_tasks,
)


def _matrix_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--name", required=True, help="run folder under --runs-dir")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"))
    p.add_argument(
        "--tasks",
        default="all",
        help=f"comma list, 'all' ({', '.join(TASKS)}), 'obstructed' (their +obstacles variants) "
        "or 'new' (open_drawer, open_slide, move_blocks_to_areas)",
    )
    p.add_argument("--methods", default="all", help=f"comma list or 'all' ({', '.join(METHODS)})")
    p.add_argument("--inputs", default="language", help="language, goal, or both: 'all'")
    p.add_argument(
        "--seeds", default="dev:10", help="test:20 (first 20 test seeds), dev:0-9, 0-9 or 0,3,7"
    )
    p.add_argument(
        "--parallel", type=int, default=None, help="episodes in flight at once (2 per planner)"
    )
    p.add_argument("--max-steps", type=int, default=None, help="override the task step limit")
    p.add_argument(
        "--planner-url",
        action="append",
        default=None,
        help="a planner, or several (a,b or repeated): requests go round-robin over them; "
        "default: $PLANNER_URL",
    )
    p.add_argument("--launch", action="store_true", help="start the four services locally")
    p.add_argument("--base-port", type=int, default=8000, help="with --launch: planner's port")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m services.eval",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", help="run episodes (resumable)")
    _matrix_args(run)
    run.add_argument("--gifs", type=int, default=1, help="GIFs kept per task × method")
    cc = sub.add_parser("cache-check", help="run the same episodes twice; print the cache effect")
    _matrix_args(cc)
    rep = sub.add_parser("report", help="tables, CSV, plots (and README section)")
    rep.add_argument("--name", required=True)
    rep.add_argument("--runs-dir", type=Path, default=Path("runs"))
    rep.add_argument("--readme", type=Path, default=None, help="update its results section")
    rep.add_argument(
        "--against",
        default="",
        help="earlier runs under --runs-dir (comma list): each cell against its own in each run "
        "that has it, one section per run",
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.cmd == "report":
        from services.eval.summary import write_reports

        earlier = []
        for name in filter(None, (n.strip() for n in args.against.split(","))):
            if not (args.runs_dir / name / "episodes").is_dir():
                print(f"error: no run {name!r} under {args.runs_dir}", file=sys.stderr)
                return 2
            earlier.append(RunDir(args.runs_dir, name))
        run = RunDir(args.runs_dir, args.name)
        print(write_reports(run, readme=args.readme, against=earlier))
        return 0

    from services.eval.runner import run_matrix

    try:
        keys = build_matrix(
            parse_tasks(args.tasks),
            parse_names(args.methods, METHODS, "method"),
            parse_names(args.inputs, INPUTS, "task input"),
            parse_seeds(args.seeds),
        )
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    run_dir = RunDir(args.runs_dir, args.name)
    urls = ServiceURLs()
    planner_url = ",".join(args.planner_url) if args.planner_url else urls.planner_url

    def go(planner: str, gateway: str) -> None:
        if args.cmd == "run":
            asyncio.run(
                run_matrix(keys, run_dir, planner, args.parallel, args.max_steps, args.gifs)
            )
            return
        from services.eval.cache_check import cache_check

        lines = asyncio.run(
            cache_check(keys, run_dir, planner, gateway, args.parallel, args.max_steps)
        )
        (run_dir.path / "CACHE.md").write_text("\n".join(lines) + "\n")
        print("\n".join(lines))

    if args.launch:
        from services.launcher import SERVICES, Stack

        # SIGTERM (kill, a CI timeout) unwinds like Ctrl-C, so the stack's processes go too
        signal.signal(signal.SIGTERM, _raise_interrupt)

        ports = {name: port - 8000 + args.base_port for name, port in SERVICES.items()}
        try:
            with Stack(ports=ports, log_dir=run_dir.path / "logs", ready_timeout_s=300) as stack:
                go(stack.urls()["planner"], stack.urls()["vlm_gateway"])
        except RuntimeError as e:  # a port in use, a service that would not start
            print(f"error: {e}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print("interrupted: services stopped; finished episodes are kept", file=sys.stderr)
            return 130
    else:
        go(planner_url, urls.gateway_url)
    return 0


def _raise_interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


if __name__ == "__main__":
    sys.exit(main())
