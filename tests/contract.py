"""The contract every service app honours, checked the same way for each (tests/<service>/)."""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.testclient import TestClient

PROBLEM = "application/problem+json"


def check_ops_contract(app: FastAPI, name: str) -> None:
    with TestClient(app) as client:
        r = client.get("/healthz")
        assert r.status_code == 200 and r.json() == {"status": "ok", "service": name}
        assert r.headers["x-request-id"]

        r = client.get("/healthz", headers={"X-Request-ID": "abc123"})
        assert r.headers["x-request-id"] == "abc123"

        r = client.get("/readyz")
        assert r.status_code == 200, r.text
        assert r.json()["ready"] is True and r.json()["service"] == name

        r = client.get("/metrics")
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/plain")
        assert 'http_requests_total{method="GET",route="/healthz",status="200"}' in r.text

        spec = client.get("/openapi.json").json()
        assert spec["info"]["title"] == f"vlmpc {name}"
        assert {"/healthz", "/readyz", "/metrics"} <= set(spec["paths"])

        r = client.get("/no/such/resource")
        assert r.status_code == 404
        assert r.headers["content-type"] == PROBLEM
        body = r.json()
        assert body["status"] == 404 and body["title"] == "Not found" and body["type"]

        r = client.post("/healthz")
        assert r.status_code == 405 and r.headers["content-type"] == PROBLEM

        big = b"x" * (app.state.settings.max_body_bytes + 1)
        r = client.post("/healthz", content=big, headers={"content-type": "application/json"})
        assert r.status_code == 413 and r.headers["content-type"] == PROBLEM
