"""deploy/k8s: both kustomizations render, every object is valid Kubernetes, and the deployment
has what docs/deploy.md promises (probes, resources, replicas, HPA, Secret, ConfigMap, volume)."""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import kubernetes_validate
import pytest
import yaml

K8S = Path(__file__).resolve().parents[2] / "deploy" / "k8s"
KUSTOMIZATIONS = ["base", "overlays/local"]
SERVICES = {"planner": 8000, "vlm-gateway": 8001, "predictor": 8002, "sim": 8003}
# the oldest Kubernetes release still maintained upstream, and the newest the validator knows
K8S_VERSIONS = ["1.30.0", kubernetes_validate.latest_version()]

Obj = dict[str, Any]


def _kubectl() -> str:
    path = shutil.which("kubectl")
    if path is None:
        if os.environ.get("CI"):
            pytest.fail("kubectl (with its built-in kustomize) is needed to render deploy/k8s")
        pytest.skip("kubectl not on PATH")
    return path


@pytest.fixture(scope="module", params=KUSTOMIZATIONS)
def rendered(request: pytest.FixtureRequest) -> list[Obj]:
    out = subprocess.run(
        [_kubectl(), "kustomize", str(K8S / request.param)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    return [doc for doc in yaml.safe_load_all(out.stdout) if doc]


def _one(objs: list[Obj], kind: str, name: str) -> Obj:
    found = [o for o in objs if o["kind"] == kind and o["metadata"]["name"] == name]
    assert len(found) == 1, f"{kind}/{name}: {len(found)} objects"
    return found[0]


def _containers(objs: list[Obj]) -> Iterator[tuple[str, Obj]]:
    for o in objs:
        if o["kind"] == "Deployment":
            for c in o["spec"]["template"]["spec"]["containers"]:
                yield o["metadata"]["name"], c


@pytest.mark.parametrize("version", K8S_VERSIONS)
def test_every_object_is_valid_against_the_kubernetes_schemas(
    rendered: list[Obj], version: str
) -> None:
    # 5 Deployments, 5 Services, 4 PDBs, HPA, PVC, ConfigMap, Secret (+ the overlay's Namespace)
    assert len(rendered) >= 18
    for obj in rendered:
        # strict: an unknown field (a typo such as `readinesProbe`) is an error, not ignored
        kubernetes_validate.validate(obj, version, strict=True)


def test_the_validator_rejects_a_misspelt_field(rendered: list[Obj]) -> None:
    spec = dict(_one(rendered, "Deployment", "planner")["spec"], replica=2)
    bad = dict(_one(rendered, "Deployment", "planner"), spec=spec)
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(bad, K8S_VERSIONS[-1], strict=True)


def test_services_probe_readyz_and_healthz_on_their_port(rendered: list[Obj]) -> None:
    seen = {}
    for name, c in _containers(rendered):
        if name not in SERVICES:
            continue
        ports = {p["name"]: p["containerPort"] for p in c["ports"]}
        assert ports["http"] == SERVICES[name]
        assert c["readinessProbe"]["httpGet"] == {"path": "/readyz", "port": "http"}
        assert c["livenessProbe"]["httpGet"] == {"path": "/healthz", "port": "http"}
        # liveness starts only after the start-up probe passed (slow imports, weights)
        assert c["startupProbe"]["httpGet"]["path"] == "/healthz"
        seen[name] = True
    assert set(seen) == set(SERVICES)


def test_every_container_has_requests_within_limits(rendered: list[Obj]) -> None:
    units = {"m": 1e-3, "Ki": 2**10, "Mi": 2**20, "Gi": 2**30}

    def amount(v: str) -> float:
        for suffix, factor in units.items():
            if v.endswith(suffix):
                return float(v[: -len(suffix)]) * factor
        return float(v)

    containers = list(_containers(rendered))
    assert len(containers) == 5
    for name, c in containers:
        res = c["resources"]
        for kind in ("cpu", "memory"):
            assert amount(res["requests"][kind]) <= amount(res["limits"][kind]), (name, kind)


def test_replicas_and_the_predictor_autoscaler(rendered: list[Obj]) -> None:
    for name in ("planner", "sim"):
        assert _one(rendered, "Deployment", name)["spec"]["replicas"] >= 2
    predictor = _one(rendered, "Deployment", "predictor")
    assert "replicas" not in predictor["spec"]  # the HPA owns it
    hpa = _one(rendered, "HorizontalPodAutoscaler", "predictor")["spec"]
    target = {"apiVersion": "apps/v1", "kind": "Deployment", "name": "predictor"}
    assert hpa["scaleTargetRef"] == target
    assert 2 <= hpa["minReplicas"] < hpa["maxReplicas"]
    (metric,) = hpa["metrics"]
    assert metric["resource"]["name"] == "cpu"
    assert metric["resource"]["target"]["type"] == "Utilization"


def test_settings_from_the_configmap_and_keys_from_the_secret(rendered: list[Obj]) -> None:
    configmaps = {o["metadata"]["name"]: o for o in rendered if o["kind"] == "ConfigMap"}
    secrets = {o["metadata"]["name"]: o for o in rendered if o["kind"] == "Secret"}
    for name, c in _containers(rendered):
        if name not in SERVICES:
            continue
        (source,) = c["envFrom"]
        settings = configmaps[source["configMapRef"]["name"]]["data"]  # the generated name
        # the in-cluster addresses: Service names, as DNS has them
        for service, port in SERVICES.items():
            prefix = "GATEWAY" if service == "vlm-gateway" else service.upper()
            assert settings[f"{prefix}_URL"] == f"http://{service}:{port}"
        assert settings["REDIS_URL"].startswith("redis://redis:6379")
        # a Service named planner would otherwise inject PLANNER_PORT=tcp://…
        assert c.get("env", []) == [] or name == "vlm-gateway"
    pod = _one(rendered, "Deployment", "planner")["spec"]["template"]["spec"]
    assert pod["enableServiceLinks"] is False
    gateway = next(c for n, c in _containers(rendered) if n == "vlm-gateway")
    keys = {e["name"]: e["valueFrom"]["secretKeyRef"] for e in gateway["env"]}
    assert set(keys) == {"OPENAI_API_KEY", "DINOX_API_TOKEN"}
    for env_name, ref in keys.items():
        assert env_name in secrets[ref["name"]]["data"]


def test_planner_writes_runs_to_the_claimed_volume(rendered: list[Obj]) -> None:
    pod = _one(rendered, "Deployment", "planner")["spec"]["template"]["spec"]
    (mount,) = pod["containers"][0]["volumeMounts"]
    (volume,) = [v for v in pod["volumes"] if v["name"] == mount["name"]]
    claim = _one(rendered, "PersistentVolumeClaim", volume["persistentVolumeClaim"]["claimName"])
    assert claim["spec"]["resources"]["requests"]["storage"]
    configmap = next(o for o in rendered if o["kind"] == "ConfigMap")
    assert configmap["data"]["PLANNER_RUNS_DIR"] == mount["mountPath"]


def test_every_service_selects_pods_and_targets_a_named_port(rendered: list[Obj]) -> None:
    pods = {
        o["metadata"]["name"]: o["spec"]["template"] for o in rendered if o["kind"] == "Deployment"
    }
    for svc in (o for o in rendered if o["kind"] == "Service"):
        selector = svc["spec"]["selector"]
        matches = [
            n for n, t in pods.items() if selector.items() <= t["metadata"]["labels"].items()
        ]
        assert len(matches) == 1, svc["metadata"]["name"]
        port_names = {p["name"] for c in pods[matches[0]]["spec"]["containers"] for p in c["ports"]}
        for port in svc["spec"]["ports"]:
            assert port["targetPort"] in port_names
