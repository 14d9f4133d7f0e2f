"""Loopback fakes of other people's servers, speaking their real wire protocols.

* :class:`FakeOpenAI`: ``POST /v1/chat/completions`` (OpenAI chat completions; also what vLLM
  serves Qwen-VL with). Each call pops the next scripted :class:`Reply` (status, body, headers,
  delay); with an empty script it answers ``default(request)``.
* :class:`FakeDinoX`: ``POST /v2/task/dinox/detection`` (header ``Token``) → ``task_uuid``;
  ``GET /v2/task_status/{uuid}`` → waiting/running… then success with ``objects`` or failed.

Both run under uvicorn in a thread on a port of 18100–18199 and record what they were sent.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import uvicorn
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, PlainTextResponse, Response


@dataclass
class Reply:
    status: int = 200
    body: Any = None
    """dict → JSON; str → sent as-is (malformed bodies)."""
    headers: dict[str, str] = field(default_factory=dict)
    delay_s: float = 0.0


def completion(content: str, model: str = "gpt-4o") -> dict[str, Any]:
    """A chat-completions body as the OpenAI API returns it."""
    return {
        "id": f"chatcmpl-{uuid.uuid4().hex[:12]}",
        "object": "chat.completion",
        "created": int(time.time()),
        "model": model,
        "choices": [
            {
                "index": 0,
                "message": {"role": "assistant", "content": content},
                "finish_reason": "stop",
            }
        ],
        "usage": {"prompt_tokens": 100, "completion_tokens": 20, "total_tokens": 120},
    }


def rate_limited(retry_after: str = "1") -> Reply:
    return Reply(
        429,
        {
            "error": {
                "message": "Rate limit reached for gpt-4o",
                "type": "requests",
                "param": None,
                "code": "rate_limit_exceeded",
            }
        },
        {"retry-after": retry_after},
    )


def insufficient_quota() -> Reply:
    return Reply(
        429,
        {
            "error": {
                "message": "You exceeded your current quota",
                "type": "insufficient_quota",
                "param": None,
                "code": "insufficient_quota",
            }
        },
    )


def _to_response(r: Reply) -> Response:
    if isinstance(r.body, str):
        return PlainTextResponse(r.body, r.status, headers=r.headers, media_type="application/json")
    return JSONResponse(r.body, r.status, headers=r.headers)


class FakeOpenAI:
    def __init__(self, default: Callable[[dict[str, Any]], Reply] | None = None) -> None:
        self.script: list[Reply] = []
        self.requests: list[dict[str, Any]] = []
        self.headers: list[dict[str, str]] = []
        self.times: list[float] = []
        self.default = default or (lambda body: Reply(body=completion('{"ok": true}')))
        self.app = FastAPI()

        @self.app.post("/v1/chat/completions")
        async def chat(request: Request) -> Response:
            body = await request.json()
            self.requests.append(body)
            self.headers.append(dict(request.headers))
            self.times.append(time.monotonic())
            reply = self.script.pop(0) if self.script else self.default(body)
            if reply.delay_s:
                await asyncio.sleep(reply.delay_s)
            return _to_response(reply)

    @property
    def calls(self) -> int:
        return len(self.requests)


class FakeDinoX:
    def __init__(self, objects: list[dict[str, Any]], polls_before_done: int = 2) -> None:
        self.objects = objects
        self.polls_before_done = polls_before_done
        self.fail = False
        self.submits: list[dict[str, Any]] = []
        self.tokens: list[str | None] = []
        self.polls: dict[str, int] = {}
        self.app = FastAPI()

        @self.app.post("/v2/task/dinox/detection")
        async def submit(request: Request) -> Response:
            token = request.headers.get("token")
            self.tokens.append(token)
            if not token:
                return JSONResponse({"code": 401, "msg": "missing Token"}, 401)
            self.submits.append(await request.json())
            task = uuid.uuid4().hex
            self.polls[task] = 0
            return JSONResponse({"code": 0, "msg": "ok", "data": {"task_uuid": task}})

        @self.app.get("/v2/task_status/{task}")
        async def status(task: str) -> Response:
            if task not in self.polls:
                return JSONResponse({"code": 404, "msg": "no such task"}, 404)
            self.polls[task] += 1
            if self.polls[task] <= self.polls_before_done:
                state = "waiting" if self.polls[task] == 1 else "running"
                return JSONResponse(
                    {"code": 0, "msg": "ok", "data": {"uuid": task, "status": state}}
                )
            if self.fail:
                data = {"uuid": task, "status": "failed", "error": "image could not be read"}
            else:
                data = {"uuid": task, "status": "success", "result": {"objects": self.objects}}
            return JSONResponse({"code": 0, "msg": "ok", "data": data})


def free_port(lo: int = 18100, hi: int = 18199) -> int:
    for port in range(lo, hi + 1):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError(f"no free port in {lo}-{hi}")


@contextlib.contextmanager
def serve(app: FastAPI, port: int | None = None) -> Iterator[str]:
    """Run ``app`` under uvicorn in a thread; yields its base URL; stops it afterwards."""
    port = port or free_port()
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        if time.monotonic() > deadline:
            raise RuntimeError("fake server did not start")
        time.sleep(0.01)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=5)
