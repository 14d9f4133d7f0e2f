"""requirements/*.txt (make lock): the locks cover pyproject.toml, agree with each other, are
hash-pinned, and are what the Dockerfiles and `make venv` install."""

from __future__ import annotations

import re
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
import yaml
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[2]
LOCKS = ROOT / "requirements"
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
# what each lock is for: the extras it installs on top of [project].dependencies
IMAGE_LOCKS = {"gateway": [], "sim": ["sim"], "torch": ["predictor", "planner"]}
# the lock's target: Linux x86_64, CPython 3.11.0 (markers such as python_full_version < 3.11.3)
TARGET = {
    "python_version": "3.11",
    "python_full_version": "3.11.0",
    "sys_platform": "linux",
    "platform_system": "Linux",
    "platform_machine": "x86_64",
    "implementation_name": "cpython",
    "platform_python_implementation": "CPython",
    "os_name": "posix",
}

# name==version, then its `--hash=sha256:…` continuation lines
_ENTRY = re.compile(
    r"^([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)((?:\s*\\\n\s+--hash=sha256:[0-9a-f]{64})*)", re.M
)


def read_lock(name: str) -> dict[str, tuple[Version, frozenset[str]]]:
    """canonical name -> (version, sha256 hashes)."""
    text = (LOCKS / f"{name}.txt").read_text()
    entries = {}
    for m in _ENTRY.finditer(text):
        hashes = frozenset(re.findall(r"sha256:([0-9a-f]{64})", m.group(3)))
        entries[canonicalize_name(m.group(1))] = (Version(m.group(2)), hashes)
    # every requirement line was parsed: none without ==, none we skipped
    assert len(entries) == len(re.findall(r"^[A-Za-z0-9]", text, re.M)), name
    return entries


def requirements(extras: list[str]) -> list[Requirement]:
    """[project].dependencies plus the named extras, self-references expanded."""
    optional = PYPROJECT["project"]["optional-dependencies"]
    reqs, todo, seen = [], list(extras), set()
    reqs += [Requirement(r) for r in PYPROJECT["project"]["dependencies"]]
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for r in map(Requirement, optional[extra]):
            if canonicalize_name(r.name) == canonicalize_name(PYPROJECT["project"]["name"]):
                todo += sorted(r.extras)
            else:
                reqs.append(r)
    reqs += [Requirement(r) for r in PYPROJECT["build-system"]["requires"]]
    return reqs


def assert_covers(lock: dict[str, tuple[Version, frozenset[str]]], reqs: list[Requirement]) -> None:
    for req in reqs:
        if req.marker is not None and not req.marker.evaluate(TARGET):
            continue
        name = canonicalize_name(req.name)
        assert name in lock, f"{req} is not in the lock: run `make lock`"
        version = lock[name][0]
        assert req.specifier.contains(version, prereleases=True), f"{name}=={version} vs {req}"


def test_dev_lock_covers_every_dependency_and_extra_of_pyproject() -> None:
    extras = list(PYPROJECT["project"]["optional-dependencies"])
    assert_covers(read_lock("dev"), requirements(extras))


@pytest.mark.parametrize("image", IMAGE_LOCKS)
def test_image_locks_cover_their_extras_with_the_dev_versions(image: str) -> None:
    lock, dev = read_lock(image), read_lock("dev")
    assert_covers(lock, requirements(IMAGE_LOCKS[image]))
    for name, (version, hashes) in lock.items():
        assert name in dev, name
        assert version == dev[name][0], f"{name}: {version} in {image}.txt, {dev[name][0]} in dev"
        assert hashes <= dev[name][1], name


@pytest.mark.parametrize("name", ["dev", *IMAGE_LOCKS])
def test_every_entry_is_hash_pinned(name: str) -> None:
    # pip --require-hashes refuses a lock with one unhashed entry
    for pkg, (_, hashes) in read_lock(name).items():
        assert hashes, f"{pkg} in {name}.txt has no hash"


def test_torch_is_the_cpu_build_and_no_cuda_wheels_come_with_it() -> None:
    for name in ("dev", "torch"):
        lock = read_lock(name)
        assert lock["torch"][0] == Version("2.13.0+cpu")
        assert not [p for p in lock if p.startswith(("nvidia-", "triton"))]
    assert "torch" not in read_lock("sim") and "torch" not in read_lock("gateway")


def test_build_in_is_the_build_system_of_pyproject() -> None:
    lines = (LOCKS / "build.in").read_text().splitlines()
    listed = [line for line in lines if line and not line.startswith("#")]
    assert listed == PYPROJECT["build-system"]["requires"]


def test_lock_is_closed_under_the_installed_packages_requirements() -> None:
    """Each locked package, where this environment has that version, needs only locked ones."""
    lock, checked = read_lock("dev"), 0
    for name, (version, _) in lock.items():
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            continue
        if Version(dist.version) != version:
            continue
        checked += 1
        for req in map(Requirement, dist.requires or []):
            env = dict(TARGET, extra="")
            if req.marker is None or req.marker.evaluate(env):
                assert canonicalize_name(req.name) in lock, f"{name} needs {req}"
    assert checked >= len(lock) // 2, "too few locked versions installed here to check"


def test_dockerfiles_and_make_venv_install_from_the_locks() -> None:
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]
    locks = {"sim": "sim", "vlm_gateway": "gateway", "predictor": "torch", "planner": "torch"}
    for service in locks:
        text = (ROOT / compose[service]["build"]["dockerfile"]).read_text()
        lock = f"requirements/{locks[service]}.txt"
        assert f"COPY {lock} " in text
        assert re.search(rf"pip install .*--require-hashes --no-deps .*-r {lock}", text, re.S)
        # the project itself adds no unlocked package
        assert "pip install --no-cache-dir --no-deps --no-build-isolation ." in text
        if locks[service] != "torch":
            assert "TORCH_INDEX_URL" not in text
    makefile = (ROOT / "Makefile").read_text()
    assert "--require-hashes --no-deps $(PIP_TORCH) -r $(LOCKS)/dev.txt" in makefile


def test_torch_services_share_one_base_stage_and_get_the_index_from_compose() -> None:
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]
    builds = [compose[s]["build"] for s in ("predictor", "planner")]
    assert builds[0]["dockerfile"] == builds[1]["dockerfile"]
    assert {b["target"] for b in builds} == {"predictor", "planner"}
    assert all("TORCH_INDEX_URL" in b["args"] for b in builds)
    text = (ROOT / builds[0]["dockerfile"]).read_text()
    stages = {name: base for base, name in re.findall(r"^FROM (\S+) AS (\S+)$", text, re.M)}
    assert stages["predictor"] == stages["planner"] == "torch-base"
    # torch is installed once, in the shared stage, before the stages part
    assert text.count("requirements/torch.txt") == 2  # COPY and pip install -r
    assert text.index("-r requirements/torch.txt") < text.index("AS predictor")
