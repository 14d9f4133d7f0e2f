"""Codecs for images (PNG, base64 in JSON) and bulk tensors (binary ``.npz``).

Every decoder checks what it is given and raises :class:`CodecError` (a ``ValueError``) with a
message that says what was wrong; the service layer turns it into a 422 problem+json.
"""

from __future__ import annotations

import base64
import binascii
import io
import math
import zipfile
from collections.abc import Mapping

import cv2
import numpy as np

NPZ_MEDIA_TYPE = "application/x-npz"
MAX_IMAGE_PIXELS = 4096 * 4096
"""Decoded-size cap: a tiny PNG can claim a huge canvas (decompression bomb)."""


class CodecError(ValueError):
    """A payload that does not decode to what the contract says."""


class PayloadTooLarge(CodecError):
    """A payload that would unpack beyond its limit (answered 413)."""


def _b64decode(text: str) -> bytes:
    if text.startswith("data:"):
        # data URLs are accepted so clients can pass what they would send to a VLM.
        _, _, text = text.partition(",")
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as e:
        raise CodecError(f"not valid base64: {e}") from e


def encode_png_bytes(image: np.ndarray) -> bytes:
    """uint8 H×W×3 RGB (or H×W grey) → PNG bytes."""
    arr = np.ascontiguousarray(image)
    if arr.dtype != np.uint8 or arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] != 3):
        raise CodecError(f"PNG encoder wants uint8 H×W or H×W×3, got {arr.dtype} {arr.shape}")
    bgr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR) if arr.ndim == 3 else arr
    ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise CodecError("PNG encoding failed")
    return bytes(buf.tobytes())


def encode_png(image: np.ndarray) -> str:
    """uint8 RGB image → base64 PNG string."""
    return base64.b64encode(encode_png_bytes(image)).decode("ascii")


def png_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a PNG header without decoding the pixels."""
    if len(data) < 24 or data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        raise CodecError("not a PNG image")
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def decode_png_bytes(
    data: bytes, channels: int = 3, max_pixels: int = MAX_IMAGE_PIXELS
) -> np.ndarray:
    """PNG bytes → uint8 RGB H×W×3 (channels=3) or H×W (channels=1)."""
    w, h = png_size(data)
    if w <= 0 or h <= 0 or w * h > max_pixels:
        raise CodecError(f"image of {w}×{h} pixels exceeds the limit of {max_pixels} pixels")
    flag = cv2.IMREAD_COLOR if channels == 3 else cv2.IMREAD_GRAYSCALE
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    if img is None:
        raise CodecError("PNG data is truncated or corrupt")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if channels == 3 else img


def decode_png(text: str, channels: int = 3, max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """base64 PNG (or a ``data:image/png;base64,`` URL) → uint8 array."""
    return decode_png_bytes(_b64decode(text), channels=channels, max_pixels=max_pixels)


def encode_npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(array, order="C"), allow_pickle=False)
    return buf.getvalue()


def decode_npy(
    data: bytes,
    dtype: np.dtype | type | None = None,
    ndim: int | None = None,
    shape: tuple[int | None, ...] | None = None,
) -> np.ndarray:
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise CodecError(f"not a valid .npy array: {e}") from e
    return check_array(arr, dtype=dtype, ndim=ndim, shape=shape)


def encode_npy_b64(array: np.ndarray) -> str:
    return base64.b64encode(encode_npy(array)).decode("ascii")


def decode_npy_b64(
    text: str,
    dtype: np.dtype | type | None = None,
    ndim: int | None = None,
    shape: tuple[int | None, ...] | None = None,
) -> np.ndarray:
    return decode_npy(_b64decode(text), dtype=dtype, ndim=ndim, shape=shape)


def check_shape(
    shape: tuple[int, ...],
    dtype: np.dtype,
    want_dtype: np.dtype | type | None = None,
    ndim: int | None = None,
    want_shape: tuple[int | None, ...] | None = None,
    name: str = "array",
) -> None:
    """Check a dtype and shape (``None`` in ``want_shape`` = any size on that axis)."""
    if want_dtype is not None and dtype != np.dtype(want_dtype):
        raise CodecError(f"{name}: expected dtype {np.dtype(want_dtype)}, got {dtype}")
    if ndim is not None and len(shape) != ndim:
        raise CodecError(f"{name}: expected {ndim} dimensions, got shape {shape}")
    if want_shape is not None and (
        len(shape) != len(want_shape)
        or any(s is not None and s != a for s, a in zip(want_shape, shape, strict=True))
    ):
        want = "×".join("*" if s is None else str(s) for s in want_shape)
        raise CodecError(f"{name}: expected shape {want}, got {shape}")


def check_array(
    arr: np.ndarray,
    dtype: np.dtype | type | None = None,
    ndim: int | None = None,
    shape: tuple[int | None, ...] | None = None,
    name: str = "array",
) -> np.ndarray:
    """Check dtype and shape (``None`` in ``shape`` = any size on that axis), and finiteness."""
    check_shape(arr.shape, arr.dtype, dtype, ndim, shape, name)
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise CodecError(f"{name}: contains NaN or inf")
    return arr


def encode_tensors(arrays: Mapping[str, np.ndarray]) -> bytes:
    """Named arrays → one ``.npz`` body (uncompressed: frames are already small, speed wins)."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v, order="C") for k, v in arrays.items()})  # type: ignore[arg-type]
    return buf.getvalue()


TensorSpec = Mapping[str, tuple[np.dtype | type, tuple[int | None, ...]]]
MAX_TENSOR_BYTES = 64 * 1024 * 1024
"""Default cap on the unpacked size of an ``.npz`` body: 1 MiB of deflate can hold 1 GiB."""
_HEADER_READERS = {
    (1, 0): np.lib.format.read_array_header_1_0,
    (2, 0): np.lib.format.read_array_header_2_0,
}


def _declared(zf: zipfile.ZipFile, member: str) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype from a member's ``.npy`` header, reading nothing of its data."""
    with zf.open(member) as f:
        version = np.lib.format.read_magic(f)
        reader = _HEADER_READERS.get(version)
        if reader is None:
            raise CodecError(f"{member}: unsupported .npy format version {version}")
        shape, _, dtype = reader(f)
    if dtype.hasobject:
        raise CodecError(f"{member}: object arrays are refused (they unpickle)")
    return shape, dtype


def _check_headers(
    zf: zipfile.ZipFile, spec: TensorSpec | None, max_bytes: int | None
) -> list[str]:
    """The member names to read, once every declared shape, dtype and size is acceptable."""
    members = {m.removesuffix(".npy"): m for m in zf.namelist()}
    names = list(members) if spec is None else list(spec)
    missing = sorted(set(names) - set(members))
    if missing:
        raise CodecError(f"missing arrays: {', '.join(missing)}")
    total = 0
    for name in names:
        shape, dtype = _declared(zf, members[name])
        if spec is not None:
            want_dtype, want_shape = spec[name]
            check_shape(shape, dtype, want_dtype, None, want_shape, name)
        total += math.prod(shape) * dtype.itemsize
        if max_bytes is not None and total > max_bytes:
            raise PayloadTooLarge(
                f"the arrays declare {total} bytes unpacked, which exceeds the limit of {max_bytes}"
            )
    return names


def decode_tensors(
    data: bytes, spec: TensorSpec | None = None, max_bytes: int | None = MAX_TENSOR_BYTES
) -> dict[str, np.ndarray]:
    """``.npz`` body → named arrays, each checked against ``spec`` = {name: (dtype, shape)}.

    The headers are checked (shapes, dtypes, the total against ``max_bytes``) before any array is
    read, so a small archive that unpacks to gigabytes is refused without unpacking it. A fully
    specified ``spec`` bounds the size by itself: pass ``max_bytes=None`` then.
    """
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            names = _check_headers(zf, spec, max_bytes)
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in names}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as e:
        if isinstance(e, CodecError):
            raise
        raise CodecError(f"not a valid .npz body: {e}") from e
    for name, (dtype, shape) in (spec or {}).items():
        check_array(arrays[name], dtype=dtype, shape=shape, name=name)
    return arrays
