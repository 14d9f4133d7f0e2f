"""Camera geometry: unproject/project are inverses; the pinhole model matches hand values."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common.geometry import Camera, intrinsics_from_fov, look_at

coords = st.floats(-1.0, 1.0, allow_nan=False)


def _camera(eye: tuple[float, float, float], w: int = 128, h: int = 96) -> Camera:
    return Camera(
        K=intrinsics_from_fov(w, h, 60.0), world_T_cam=look_at(np.array(eye), np.zeros(3))
    )


@settings(max_examples=100, deadline=None)
@given(
    st.tuples(st.floats(1.0, 2.0), st.floats(-1.0, 1.0), st.floats(0.5, 1.5)),
    st.lists(
        st.tuples(st.floats(0, 127), st.floats(0, 95), st.floats(0.1, 5.0)), min_size=1, max_size=20
    ),
)
def test_project_unproject_round_trip(eye: tuple[float, float, float], px: list) -> None:
    cam = _camera(eye)
    p = np.asarray(px)
    world = cam.unproject(p[:, :2], p[:, 2])
    uv, depth = cam.project(world)
    np.testing.assert_allclose(uv, p[:, :2], atol=1e-6)
    np.testing.assert_allclose(depth, p[:, 2], atol=1e-9)


def test_optical_axis_and_axes_conventions() -> None:
    cam = _camera((2.0, 0.0, 0.0), w=129, h=97)  # looking along -x, world z up
    uv, d = cam.project(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5], [0.0, -0.5, 0.0]]))
    np.testing.assert_allclose(uv[0], [64.0, 48.0], atol=1e-9)
    np.testing.assert_allclose(d[0], 2.0)
    assert uv[1, 1] < 48.0  # up in the world is up (smaller v) in the image
    assert uv[2, 0] < 64.0  # facing -x with z up, world +y is to the right


def test_depth_image_unprojects_to_points() -> None:
    cam = _camera((1.5, 0.3, 1.0), w=16, h=12)
    depth = np.full((12, 16), 1.2)
    pts = cam.depth_to_points(depth)
    uv, d = cam.project(pts.reshape(-1, 3))
    np.testing.assert_allclose(d, 1.2, atol=1e-9)
    np.testing.assert_allclose(uv[5], [5.0, 0.0], atol=1e-6)


def test_scaled_camera_keeps_points_aligned() -> None:
    cam = _camera((1.5, 0.3, 1.0), w=128, h=96)
    small = cam.scaled(0.5, 0.5)
    p = np.array([[0.1, 0.2, 0.05]])
    uv, _ = cam.project(p)
    uv2, _ = small.project(p)
    np.testing.assert_allclose(uv2, (uv + 0.5) * 0.5 - 0.5, atol=1e-9)
