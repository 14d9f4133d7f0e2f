"""Hostile inputs at the shared layers: npz bombs, chunked oversize bodies, OPTIONS / 405 Allow,
declared problem responses, garbage cameras, float32-overflowing actions."""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest
from fastapi import APIRouter
from fastapi.testclient import TestClient

from services.common import codecs
from services.common.geometry import check_camera, intrinsics_from_fov, look_at
from services.common.schemas import Action
from services.common.service import create_service_app
from services.common.settings import ServiceSettings

router = APIRouter()


@router.get("/things/{name}")
async def get_thing(name: str) -> dict[str, str]:
    return {"name": name}


@router.delete("/things/{name}", status_code=204)
async def delete_thing(name: str) -> None:
    return None


@router.post("/echo")
async def echo(action: Action) -> dict[str, list[float]]:
    return {"action": action.root}


def _client() -> TestClient:
    settings = ServiceSettings(max_body_bytes=4096)
    return TestClient(create_service_app("t", settings, routers=[router]))


def npz_bomb(
    shape: tuple[int, ...],
    dtype: str = "<f4",
    name: str = "actions",
    extra: dict[str, np.ndarray] | None = None,
) -> bytes:
    """A deflated ``.npz`` whose header declares ``shape`` and whose data are zeros, written in
    chunks so that building it never holds the array (plus ``extra`` small arrays)."""
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": dtype, "fortran_order": False, "shape": shape}
    )
    size = int(np.prod(shape)) * np.dtype(dtype).itemsize
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for key, arr in (extra or {}).items():
            zf.writestr(f"{key}.npy", codecs.encode_npy(arr))
        with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
            f.write(b"\x93NUMPY\x01\x00" + header.getvalue()[8:])
            chunk = bytes(1 << 20)
            for _ in range(size >> 20):
                f.write(chunk)
            f.write(bytes(size & ((1 << 20) - 1)))
    return buf.getvalue()


def test_npz_header_is_checked_before_any_array_is_read() -> None:
    bomb = npz_bomb((1 << 16, 64, 7))  # 117 MB declared, 0.1 MB sent
    assert len(bomb) < 200_000
    with pytest.raises(codecs.PayloadTooLarge, match="exceeds the limit"):
        codecs.decode_tensors(bomb, {"actions": (np.float32, (None, None, 7))}, max_bytes=1 << 20)
    with pytest.raises(codecs.PayloadTooLarge):  # the default cap holds without a spec too
        codecs.decode_tensors(npz_bomb((1 << 25, 1)))
    with pytest.raises(codecs.CodecError, match="expected shape"):
        codecs.decode_tensors(npz_bomb((4, 3, 6)), {"actions": (np.float32, (None, None, 7))})
    with pytest.raises(codecs.CodecError, match="expected dtype"):
        codecs.decode_tensors(
            npz_bomb((2, 2, 7), "<f8"), {"actions": (np.float32, (None, None, 7))}
        )
    with pytest.raises(codecs.CodecError, match="object arrays"):
        codecs.decode_tensors(npz_bomb((2,), "|O"))
    good = codecs.encode_tensors({"actions": np.ones((2, 3, 7), np.float32)})
    out = codecs.decode_tensors(good, {"actions": (np.float32, (None, None, 7))}, max_bytes=168)
    assert out["actions"].shape == (2, 3, 7) and out["actions"].sum() == 42


def test_chunked_oversize_body_is_413_not_a_parse_error() -> None:
    def chunks():
        for _ in range(10):
            yield b" " * 1000

    with _client() as c:
        r = c.post("/echo", content=chunks(), headers={"content-type": "application/json"})
        assert r.status_code == 413 and r.headers["content-type"] == "application/problem+json"
        assert "exceeds the limit of 4096" in r.json()["detail"]

        def small():
            yield b"[0.01, 0, 0, "
            yield b"0, 0, 0, 1]"

        r = c.post("/echo", content=small(), headers={"content-type": "application/json"})
        assert r.status_code == 200 and r.json()["action"][0] == 0.01


def test_options_and_405_name_every_method_of_the_resource() -> None:
    with _client() as c:
        r = c.options("/things/a")
        assert r.status_code == 204 and r.headers["allow"] == "DELETE, GET, OPTIONS"
        r = c.put("/things/a")
        assert r.status_code == 405 and r.headers["allow"] == "DELETE, GET, OPTIONS"
        assert r.headers["content-type"] == "application/problem+json"
        assert c.options("/echo").headers["allow"] == "OPTIONS, POST"


def test_openapi_declares_the_problem_responses_it_serves() -> None:
    with _client() as c:
        spec = c.get("/openapi.json").json()
    assert "Problem" in spec["components"]["schemas"]
    assert "HTTPValidationError" not in spec["components"]["schemas"]
    problem = {"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}}
    get, post = spec["paths"]["/things/{name}"]["get"], spec["paths"]["/echo"]["post"]
    assert {"404", "422"} <= set(get["responses"]) and "413" not in get["responses"]
    assert {"413", "422"} <= set(post["responses"]) and "404" not in post["responses"]
    for op in (get, post):
        for code, response in op["responses"].items():
            if int(code) >= 400:
                assert response["content"] == problem, code


def test_actions_beyond_float32_are_422() -> None:
    with _client() as c:
        for big in (3.5e38, 1e39, -1e300):
            r = c.post("/echo", json=[0, 0, big, 0, 0, 0, 0])
            assert r.status_code == 422, big
    assert Action(root=[3.4e38, 0, 0, 0, 0, 0, 1]).as_array()[0] == np.float32(3.4e38)


W, H = 64, 48
K = intrinsics_from_fov(W, H, 60.0)
T = look_at(np.array([1.0, 0.0, 0.8]), np.array([0.4, 0.0, 0.0]))


def _with(m: np.ndarray, idx: tuple[int, int], v: float) -> np.ndarray:
    m = m.copy()
    m[idx] = v
    return m


@pytest.mark.parametrize(
    ("K_", "T_", "why"),
    [
        (np.zeros((3, 3)), T, "focal"),
        (np.full((3, 3), np.nan), T, "finite"),
        (_with(K, (0, 0), -50.0), T, "focal"),
        (_with(K, (0, 2), 500.0), T, "principal point"),
        (K, np.zeros((4, 4)), "rigid"),
        (K, np.full((4, 4), 1e308), "rigid"),
        (K, _with(T, (0, 3), 1e308), "further than"),
        (K, np.diag([1.0, 1.0, -1.0, 1.0]), "reflection"),
    ],
)
def test_garbage_cameras_are_refused(K_: np.ndarray, T_: np.ndarray, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        check_camera(K_, T_, W, H)


def test_a_real_camera_passes() -> None:
    check_camera(K, T, W, H)
