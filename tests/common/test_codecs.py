"""Round trips and malformed payloads for the image and tensor codecs."""

from __future__ import annotations

import base64
import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays

from services.common import codecs
from services.common.codecs import CodecError

images = arrays(np.uint8, st.tuples(st.integers(1, 24), st.integers(1, 24), st.just(3)))


@settings(max_examples=60, deadline=None)
@given(images)
def test_png_round_trip(img: np.ndarray) -> None:
    assert np.array_equal(codecs.decode_png(codecs.encode_png(img)), img)


@settings(max_examples=60, deadline=None)
@given(
    arrays(
        st.sampled_from([np.float32, np.float64, np.uint8, np.int64]),
        array_shapes(min_dims=0, max_dims=4, max_side=5),
    )
)
def test_npy_round_trip(arr: np.ndarray) -> None:
    if arr.dtype.kind == "f":
        arr = np.nan_to_num(arr, nan=0.0, posinf=1.0, neginf=-1.0)
    out = codecs.decode_npy(codecs.encode_npy(arr), dtype=arr.dtype, shape=arr.shape)
    assert out.dtype == arr.dtype and np.array_equal(out, arr)


@settings(max_examples=40, deadline=None)
@given(arrays(np.uint8, st.tuples(*[st.integers(1, 4)] * 4)), arrays(np.float32, (2, 7)))
def test_tensor_bundle_round_trip(frames: np.ndarray, actions: np.ndarray) -> None:
    actions = np.nan_to_num(actions, nan=0.0, posinf=1.0, neginf=-1.0)
    body = codecs.encode_tensors({"frames": frames, "actions": actions})
    out = codecs.decode_tensors(
        body, {"frames": (np.uint8, (None,) * 4), "actions": (np.float32, (None, 7))}
    )
    assert np.array_equal(out["frames"], frames) and np.array_equal(out["actions"], actions)


def test_wrong_dtype_shape_missing_and_nan_are_rejected() -> None:
    body = codecs.encode_tensors({"a": np.zeros((2, 7), np.float64)})
    with pytest.raises(CodecError, match="dtype float32"):
        codecs.decode_tensors(body, {"a": (np.float32, (2, 7))})
    with pytest.raises(CodecError, match="shape"):
        codecs.decode_tensors(body, {"a": (np.float64, (3, 7))})
    with pytest.raises(CodecError, match="missing arrays: b"):
        codecs.decode_tensors(body, {"b": (np.float64, (2, 7))})
    nan = codecs.encode_tensors({"a": np.full((1,), np.nan, np.float32)})
    with pytest.raises(CodecError, match="NaN"):
        codecs.decode_tensors(nan, {"a": (np.float32, (1,))})


def test_truncated_and_garbage_bodies_are_rejected() -> None:
    body = codecs.encode_tensors({"a": np.arange(100, dtype=np.float32)})
    for bad in (body[: len(body) // 2], b"", b"not a zip at all", body[:-5]):
        with pytest.raises(CodecError):
            codecs.decode_tensors(bad, {"a": (np.float32, (100,))})
    with pytest.raises(CodecError):
        codecs.decode_npy(codecs.encode_npy(np.zeros(10))[:-3])


def test_non_image_and_truncated_png_are_rejected() -> None:
    png = codecs.encode_png_bytes(np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(CodecError, match="not a PNG"):
        codecs.decode_png_bytes(b"GIF89a" + b"\0" * 40)
    with pytest.raises(CodecError, match="truncated or corrupt"):
        codecs.decode_png_bytes(png[:40])
    with pytest.raises(CodecError, match="base64"):
        codecs.decode_png("@@@ not base64 @@@")


def test_decompression_bomb_is_rejected_before_decoding() -> None:
    png = bytearray(codecs.encode_png_bytes(np.zeros((4, 4, 3), np.uint8)))
    png[16:20] = (100_000).to_bytes(4, "big")
    png[20:24] = (100_000).to_bytes(4, "big")
    with pytest.raises(CodecError, match="exceeds the limit"):
        codecs.decode_png_bytes(bytes(png))


def test_data_url_is_accepted() -> None:
    img = np.full((3, 5, 3), 7, np.uint8)
    url = "data:image/png;base64," + codecs.encode_png(img)
    assert np.array_equal(codecs.decode_png(url), img)


def test_pickled_npy_is_refused() -> None:
    buf = io.BytesIO()
    np.save(buf, np.array([{"x": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(CodecError):
        codecs.decode_npy_b64(base64.b64encode(buf.getvalue()).decode())
