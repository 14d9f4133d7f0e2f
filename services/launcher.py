"""Local launcher: all four services as plain processes on 127.0.0.1, no containers.

``python -m services.launcher`` starts sim (:8003), vlm_gateway (:8001), predictor (:8002) and
planner (:8000), waits until every ``/readyz`` answers 200, and stops them all on Ctrl-C (each child
runs in its own process group, so nothing is left behind). Redis is used when ``REDIS_URL`` is set
and answers a PING; otherwise the gateway runs with its in-process cache — the launcher says which.

A :class:`Stack` may hold several replicas of a service: a process named ``planner-2`` is a
second planner (``<service>-<n>``). Every process gets the first replica's URL of each service
(``SIM_URL``, …) and the planners get every sim replica in ``SIM_URLS``; :meth:`Stack.kill` and
:meth:`Stack.restart` take one process down and up again (tests/cluster).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import httpx
import redis

SERVICES: dict[str, int] = {"sim": 8003, "vlm_gateway": 8001, "predictor": 8002, "planner": 8000}
PREFIX = {"sim": "SIM", "vlm_gateway": "GATEWAY", "predictor": "PREDICTOR", "planner": "PLANNER"}
URL_VAR = {
    "sim": "SIM_URL",
    "vlm_gateway": "GATEWAY_URL",
    "predictor": "PREDICTOR_URL",
    "planner": "PLANNER_URL",
}


def service_of(name: str) -> str:
    """``planner-2`` (a second replica) → ``planner``."""
    service = name.split("-")[0]
    if service not in SERVICES:
        raise KeyError(f"unknown service {service!r} in process name {name!r}")
    return service


def redis_reachable(url: str | None, timeout_s: float = 1.0) -> bool:
    if not url:
        return False
    try:
        client = redis.Redis.from_url(
            url, socket_connect_timeout=timeout_s, socket_timeout=timeout_s
        )
        ok = bool(client.ping())
        client.close()
        return ok
    except (redis.RedisError, OSError, ValueError):
        return False


@dataclass
class Stack:
    """The four services as child processes; use as a context manager."""

    ports: Mapping[str, int] = field(default_factory=lambda: dict(SERVICES))
    env: Mapping[str, str] = field(default_factory=dict)
    log_dir: Path | None = None
    ready_timeout_s: float = 120.0
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)
    cache: str = "in-process"
    _env: dict[str, str] = field(default_factory=dict, repr=False)

    def urls(self) -> dict[str, str]:
        return {name: f"http://127.0.0.1:{port}" for name, port in self.ports.items()}

    def replicas(self, service: str) -> list[str]:
        """The URLs of every process of ``service``, in order."""
        return [u for name, u in self.urls().items() if service_of(name) == service]

    def child_env(self) -> dict[str, str]:
        env = dict(os.environ)
        # torch's OpenMP workers spin while idle by default; on a shared CPU that starves the
        # other services (a predictor rollout was 12x slower under load)
        env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
        env.update(self.env)
        for service, var in URL_VAR.items():
            if urls := self.replicas(service):
                env[var] = urls[0]
        if len(self.replicas("sim")) > 1:
            env["SIM_URLS"] = ",".join(self.replicas("sim"))
        if redis_reachable(env.get("REDIS_URL")):
            self.cache = f"redis ({env['REDIS_URL']})"
        else:
            env.pop("REDIS_URL", None)
            self.cache = "in-process (REDIS_URL unset or unreachable)"
        return env

    def busy_ports(self) -> list[str]:
        """Services whose port something already listens on (an earlier stack left running)."""
        busy = []
        for name, port in self.ports.items():
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
                sock.settimeout(0.5)
                if sock.connect_ex(("127.0.0.1", port)) == 0:
                    busy.append(f"{name} :{port}")
        return busy

    def start(self) -> None:
        # otherwise /readyz would be answered by whatever holds the port, and the run would use
        # that stack (its code, its settings) without a word
        if busy := self.busy_ports():
            raise RuntimeError(f"ports already in use: {', '.join(busy)} (stop that stack first)")
        self._env = self.child_env()
        for name in self.ports:
            self._spawn(name)

    def _spawn(self, name: str) -> None:
        service = service_of(name)
        env = {**self._env, f"{PREFIX[service]}_PORT": str(self.ports[name]),
               f"{PREFIX[service]}_HOST": "127.0.0.1"}  # fmt: skip
        out: int | IO[bytes] = subprocess.DEVNULL
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 - owned by the child
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", f"services.{service}"],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )

    def kill(self, name: str) -> None:
        """SIGKILL one process (and its group): a crash, nothing tidied up."""
        proc = self.procs[name]
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10.0)

    def restart(self, name: str) -> float:
        """Start one (killed) process again; returns seconds to ready."""
        if self.procs[name].poll() is None:
            raise RuntimeError(f"{name} is still running")
        self._spawn(name)
        return self.wait_ready([name])[name]

    def wait_ready(self, names: Sequence[str] | None = None) -> dict[str, float]:
        """Poll every ``/readyz`` (of ``names``) until 200; returns seconds to ready per process."""
        t0 = time.monotonic()
        ready: dict[str, float] = {}
        wanted = {n: u for n, u in self.urls().items() if names is None or n in names}
        with httpx.Client(timeout=2.0) as client:
            while len(ready) < len(wanted):
                for name, url in wanted.items():
                    if name in ready:
                        continue
                    proc = self.procs[name]
                    if proc.poll() is not None:
                        raise RuntimeError(
                            f"{name} exited with code {proc.returncode} before ready"
                        )
                    with contextlib.suppress(httpx.HTTPError):
                        if client.get(f"{url}/readyz").status_code == 200:
                            ready[name] = time.monotonic() - t0
                if time.monotonic() - t0 > self.ready_timeout_s:
                    missing = sorted(set(wanted) - set(ready))
                    raise TimeoutError(f"not ready after {self.ready_timeout_s:.0f} s: {missing}")
                time.sleep(0.2)
        return ready

    def stop(self, grace_s: float = 8.0) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for proc in self.procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        for proc in self.procs.values():
            # the whole group goes, whatever the service forked
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=2.0)

    def __enter__(self) -> Stack:
        try:
            self.start()
            self.wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


@contextlib.contextmanager
def running_stack(**kwargs: object) -> Iterator[Stack]:
    with Stack(**kwargs) as stack:  # type: ignore[arg-type]
        yield stack


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--log-dir", type=Path, default=Path("runs/logs"), help="service logs")
    ap.add_argument("--ready-timeout", type=float, default=180.0, help="seconds to wait")
    ap.add_argument("--base-port", type=int, default=8000, help="planner's port; others follow")
    args = ap.parse_args(argv)

    ports = {name: port - 8000 + args.base_port for name, port in SERVICES.items()}
    stack = Stack(ports=ports, log_dir=args.log_dir, ready_timeout_s=args.ready_timeout)
    stop = {"now": False}

    def _on_signal(signum: int, _frame: object) -> None:
        stop["now"] = True

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    try:
        stack.start()
        print(f"cache: {stack.cache}", flush=True)
        for name, secs in stack.wait_ready().items():
            print(f"ready: {name:<12} {stack.urls()[name]}  ({secs:.1f} s)", flush=True)
        print(f"all services ready; logs in {args.log_dir}/; Ctrl-C stops them", flush=True)
        while not stop["now"]:
            for name, proc in stack.procs.items():
                if proc.poll() is not None:
                    print(f"{name} exited with code {proc.returncode}; stopping", flush=True)
                    stop["now"] = True
            time.sleep(0.3)
        return 0
    except (RuntimeError, TimeoutError) as e:
        print(f"launcher: {e}", file=sys.stderr, flush=True)
        return 1
    finally:
        stack.stop()
        print("stopped all services", flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
