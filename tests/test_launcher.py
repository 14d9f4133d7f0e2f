"""The local launcher brings up all four services and leaves no process behind."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from services.launcher import SERVICES, Stack


def _service_pids() -> set[int]:
    """Pids of any running ``python -m services.<name>`` process."""
    pids = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(c.decode(errors="replace") in {f"services.{n}" for n in SERVICES} for c in cmd):
            pids.add(int(entry.name))
    return pids


def _refused(url: str) -> bool:
    try:
        httpx.get(url, timeout=1.0)
    except httpx.ConnectError:
        return True
    return False


def test_stack_ready_then_nothing_left(tmp_path: Path) -> None:
    before = _service_pids()
    ports = {name: port + 9_000 for name, port in SERVICES.items()}
    with Stack(ports=ports, log_dir=tmp_path) as stack:
        children = {p.pid for p in stack.procs.values()}
        assert children <= _service_pids()
        for url in stack.urls().values():
            assert httpx.get(f"{url}/readyz", timeout=5).status_code == 200
    assert not (_service_pids() - before)
    assert all(_refused(f"{u}/healthz") for u in stack.urls().values())


def test_ctrl_c_stops_every_service(tmp_path: Path) -> None:
    before = _service_pids()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.launcher",
            "--base-port",
            "19000",
            "--log-dir",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "REDIS_URL": "redis://127.0.0.1:1/0"},
    )
    assert proc.stdout is not None
    lines = []
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        lines.append(line)
        if "all services ready" in line or not line:
            break
    out = "".join(lines)
    assert "all services ready" in out, out
    assert "cache: in-process" in out  # REDIS_URL pointed at a closed port
    assert len(_service_pids() - before) == 4
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=30) == 0
    assert "stopped all services" in proc.stdout.read()
    assert not (_service_pids() - before)


def test_a_port_already_listened_on_is_refused_before_anything_starts() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        stack = Stack(ports={"sim": port})
        with pytest.raises(RuntimeError, match=f"sim :{port}"):
            stack.start()
        assert stack.procs == {}


def test_sigterm_to_an_eval_run_stops_the_stack_it_launched(tmp_path: Path) -> None:
    before = _service_pids()
    cmd = [
        sys.executable, "-m", "services.eval", "run", "--name", "t", "--runs-dir", str(tmp_path),
        "--tasks", "long_horizon", "--methods", "vlmpc", "--seeds", "0",
        "--launch", "--base-port", "19100",
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "REDIS_URL": "redis://127.0.0.1:1/0"},
    )  # fmt: skip
    deadline = time.monotonic() + 180
    with httpx.Client(timeout=2.0) as client:
        while time.monotonic() < deadline:  # until the episode is under way
            try:
                if client.get("http://127.0.0.1:19100/episodes").json():
                    break
            except (httpx.HTTPError, ValueError):
                pass
            time.sleep(0.5)
    assert len(_service_pids() - before) == 4
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 130
    assert proc.stderr is not None and "services stopped" in proc.stderr.read()
    assert not (_service_pids() - before)
