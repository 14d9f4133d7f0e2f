"""One PyBullet DIRECT client with bodies addressed by name, primitive builders and rendering."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet as pb
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

from services.common.geometry import Camera, intrinsics_from_fov, look_at

TIME_STEP_S = 1.0 / 240.0
TABLE_RGB = (150, 120, 90)
FLOOR_RGB = (60, 60, 60)


def rgba(rgb: Sequence[int], alpha: float = 1.0) -> list[float]:
    return [c / 255.0 for c in rgb] + [alpha]


def box(
    half_extents: Sequence[float],
    pos: Sequence[float] = (0, 0, 0),
    orn: Sequence[float] = (0, 0, 0, 1),
) -> dict[str, Any]:
    return {"shapeType": pb.GEOM_BOX, "halfExtents": tuple(half_extents), "pos": pos, "orn": orn}


def cylinder(radius: float, length: float, pos: Sequence[float] = (0, 0, 0)) -> dict[str, Any]:
    return {"shapeType": pb.GEOM_CYLINDER, "radius": radius, "length": length, "pos": pos}


def sphere(radius: float) -> dict[str, Any]:
    return {"shapeType": pb.GEOM_SPHERE, "radius": radius}


@dataclass(frozen=True)
class CameraConfig:
    """A fixed external camera: eye and target in the world frame, vertical fov, clip planes."""

    eye: tuple[float, float, float] = (0.95, 0.0, 0.85)
    target: tuple[float, float, float] = (0.5, 0.0, 0.03)
    fov_y_deg: float = 38.0
    near_m: float = 0.05
    far_m: float = 4.0

    def camera(self, width: int, height: int) -> Camera:
        T = look_at(np.array(self.eye), np.array(self.target))
        return Camera(K=intrinsics_from_fov(width, height, self.fov_y_deg), world_T_cam=T)


@dataclass
class Frame:
    rgb: np.ndarray  # H×W×3 uint8
    depth: np.ndarray  # H×W float32, camera z in metres
    seg: np.ndarray | None  # H×W int32: body uid + ((link + 1) << 24), -1 for none


class World:
    """A physics client plus a name → body-uid table, so tasks never handle raw ids."""

    def __init__(self, camera: CameraConfig | None = None) -> None:
        self.client = BulletClient(connection_mode=pb.DIRECT)
        self.client.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.client.setGravity(0, 0, -9.81)
        self.client.setPhysicsEngineParameter(
            fixedTimeStep=TIME_STEP_S, numSolverIterations=50, deterministicOverlappingPairs=1
        )
        self.bodies: dict[str, int] = {}
        self.camera_config = camera or CameraConfig()
        self._view: list[float] = list(
            self.client.computeViewMatrix(
                self.camera_config.eye, self.camera_config.target, [0, 0, 1]
            )
        )

    # -- scene building ----------------------------------------------------------------------
    @contextlib.contextmanager
    def no_rendering(self) -> Iterator[None]:
        self.client.configureDebugVisualizer(pb.COV_ENABLE_RENDERING, 0)
        try:
            yield
        finally:
            self.client.configureDebugVisualizer(pb.COV_ENABLE_RENDERING, 1)

    def add(self, name: str, uid: int) -> int:
        if name in self.bodies:
            raise ValueError(f"body {name!r} exists already")
        self.bodies[name] = uid
        return uid

    def remove(self, name: str) -> None:
        """Take body ``name`` out of the world (a layout that is thrown away and drawn again)."""
        self.client.removeBody(self.bodies.pop(name))

    def load_urdf(self, name: str, path: str, **kw: Any) -> int:
        return self.add(name, self.client.loadURDF(path, **kw))

    def create(
        self,
        name: str,
        shapes: Sequence[dict[str, Any]],
        rgb: Sequence[int],
        position: Sequence[float],
        mass_kg: float = 0.0,
        collision: bool = True,
        friction: float = 1.0,
        orientation: Sequence[float] = (0, 0, 0, 1),
    ) -> int:
        """A (compound) body of primitives; each shape dict = createVisualShape kwargs + ``pos``."""
        c = self.client
        kinds = [s["shapeType"] for s in shapes]
        poss = [list(s.get("pos", (0, 0, 0))) for s in shapes]
        orns = [list(s.get("orn", (0, 0, 0, 1))) for s in shapes]

        def arrays(prefix: str) -> dict[str, Any]:
            return {
                "shapeTypes": kinds,
                "radii": [s.get("radius", 0.01) for s in shapes],
                "halfExtents": [list(s.get("halfExtents", (0.01, 0.01, 0.01))) for s in shapes],
                "lengths": [s.get("length", 0.01) for s in shapes],
                f"{prefix}FramePositions": poss,
                f"{prefix}FrameOrientations": orns,
            }

        vis = c.createVisualShapeArray(**arrays("visual"), rgbaColors=[rgba(rgb)] * len(shapes))
        col = c.createCollisionShapeArray(**arrays("collision")) if collision else -1
        uid = c.createMultiBody(
            baseMass=mass_kg,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=list(position),
            baseOrientation=list(orientation),
        )
        if collision:
            c.changeDynamics(uid, -1, lateralFriction=friction)
        return self.add(name, uid)

    def add_visual(
        self,
        name: str,
        half_extents: Sequence[float],
        rgb: Sequence[int],
        position: Sequence[float],
    ) -> int:
        """A collision-free flat marker (spill tiles): seen by the camera, never touched."""
        return self.create(name, [box(half_extents)], rgb, position, collision=False)

    def add_table(self, x_range: tuple[float, float], y_range: tuple[float, float]) -> None:
        """Table top surface at z = 0 (the robot base height), floor 0.6 m below."""
        hx, hy = (x_range[1] - x_range[0]) / 2, (y_range[1] - y_range[0]) / 2
        cx, cy = (x_range[0] + x_range[1]) / 2, (y_range[0] + y_range[1]) / 2
        self.create("table", [box((hx, hy, 0.025))], TABLE_RGB, (cx, cy, -0.025), friction=0.5)
        self.create("floor", [box((2.0, 2.0, 0.01))], FLOOR_RGB, (0.5, 0.0, -0.61))

    # -- state ---------------------------------------------------------------------------------
    def uid(self, name: str) -> int:
        return self.bodies[name]

    def position(self, name: str) -> np.ndarray:
        return np.asarray(self.client.getBasePositionAndOrientation(self.bodies[name])[0])

    def orientation(self, name: str) -> np.ndarray:
        return np.asarray(self.client.getBasePositionAndOrientation(self.bodies[name])[1])

    def set_pose(
        self, name: str, position: Sequence[float], orientation: Sequence[float] = (0, 0, 0, 1)
    ) -> None:
        self.client.resetBasePositionAndOrientation(
            self.bodies[name], list(position), list(orientation)
        )

    def step(self, substeps: int) -> None:
        for _ in range(substeps):
            self.client.stepSimulation()

    def in_contact(self, a: str, b: str) -> bool:
        return len(self.client.getContactPoints(self.bodies[a], self.bodies[b])) > 0

    # -- rendering -----------------------------------------------------------------------------
    def render(self, width: int, height: int, segmentation: bool = False) -> Frame:
        cfg = self.camera_config
        proj = self.client.computeProjectionMatrixFOV(
            cfg.fov_y_deg, width / height, cfg.near_m, cfg.far_m
        )
        flags = (
            pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX
            if segmentation
            else pb.ER_NO_SEGMENTATION_MASK
        )
        _, _, rgb, zbuf, seg = self.client.getCameraImage(
            width,
            height,
            viewMatrix=self._view,
            projectionMatrix=proj,
            shadow=0,
            lightDirection=[1.0, 0.4, 2.0],
            lightAmbientCoeff=0.65,
            lightDiffuseCoeff=0.35,
            lightSpecularCoeff=0.0,
            renderer=pb.ER_TINY_RENDERER,
            flags=flags,
        )
        rgb_arr = np.asarray(rgb, np.uint8).reshape(height, width, 4)[:, :, :3].copy()
        z = np.asarray(zbuf, np.float32).reshape(height, width)
        # z-buffer → camera-frame depth (metric, not the raw buffer)
        depth = cfg.far_m * cfg.near_m / (cfg.far_m - (cfg.far_m - cfg.near_m) * z)
        seg_arr = np.asarray(seg, np.int32).reshape(height, width) if segmentation else None
        return Frame(rgb=rgb_arr, depth=depth.astype(np.float32), seg=seg_arr)

    def close(self) -> None:
        with contextlib.suppress(pb.error):
            self.client.disconnect()
