"""Wire contracts shared by every service (pydantic v2).

A service never redefines another service's payload: it imports it from here.

Conventions
-----------
* World frame = robot base frame: x forward (away from the robot), y to the robot's left, z up,
  metres.
* Camera frame = OpenCV: x right, y down, z forward (depth is the z coordinate, metres).
* Pixel coordinates: (u, v) = (column, row), the centre of pixel (i, j) at u = i, v = j.
* Images travel as base64 PNG strings in JSON; depth and other float arrays as base64 ``.npy``
  (see :mod:`services.common.codecs`); bulk tensors as binary ``.npz`` bodies.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, RootModel, field_validator, model_validator

from services.common import codecs

ACTION_DIM = 7
"""`[dx, dy, dz, rx, ry, rz, g]` — see :class:`Action`."""
FLOAT32_MAX = float(np.finfo(np.float32).max)
"""Actions travel as float32: a larger magnitude would turn into inf on the cast."""
ActionValue = Annotated[float, Field(ge=-FLOAT32_MAX, le=FLOAT32_MAX)]

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Quat = Annotated[list[float], Field(min_length=4, max_length=4, description="x, y, z, w")]
Matrix3 = Annotated[list[Vec3], Field(min_length=3, max_length=3)]
Matrix4 = Annotated[
    list[Annotated[list[float], Field(min_length=4, max_length=4)]],
    Field(min_length=4, max_length=4),
]
PngB64 = Annotated[str, Field(description="base64-encoded PNG image", min_length=1)]
NpyB64 = Annotated[str, Field(description="base64-encoded .npy array", min_length=1)]


class Strict(BaseModel):
    """Base for wire models: unknown fields are rejected so typos fail loudly."""

    model_config = ConfigDict(extra="forbid", frozen=False)


class Action(RootModel[list[float]]):
    """One 7-D end-effector command `a ∈ R^7` (paper §3.1).

    ``[dx, dy, dz]``: end-effector translation in metres, world/base frame.
    ``[rx, ry, rz]``: end-effector rotation delta in radians (axis-angle, world frame).
    ``g``: gripper command, 0 = open, 1 = closed (values in between are thresholded at 0.5).

    The simulator clips each action to its per-step limits and workspace and reports the clipping.
    """

    root: list[ActionValue] = Field(min_length=ACTION_DIM, max_length=ACTION_DIM)

    @field_validator("root")
    @classmethod
    def _finite(cls, v: list[float]) -> list[float]:
        if not all(math.isfinite(x) for x in v):
            raise ValueError("action values must be finite (no NaN or inf)")
        if not 0.0 <= v[6] <= 1.0:
            raise ValueError("gripper command g must lie in [0, 1]")
        return v

    def as_array(self) -> np.ndarray:
        return np.asarray(self.root, dtype=np.float32)

    @classmethod
    def from_array(cls, a: np.ndarray) -> Action:
        return cls(root=[float(x) for x in np.asarray(a, dtype=np.float64).reshape(ACTION_DIM)])


class EndEffectorPose(Strict):
    position_m: Vec3
    orientation_xyzw: Quat


class Observation(Strict):
    """What the external camera and the robot's proprioception give at one step."""

    rgb: PngB64 = Field(description="H×W×3 uint8 RGB, base64 PNG")
    depth: NpyB64 = Field(description="H×W float32 metric depth (camera z, metres), base64 npy")
    intrinsics: Matrix3 = Field(description="K, 3×3, pixels")
    world_T_cam: Matrix4 = Field(description="camera pose in the world frame, OpenCV axes")
    ee_pose: EndEffectorPose
    gripper_width_m: float = Field(ge=0.0)
    gripper_closed: bool
    step: int = Field(ge=0)

    def rgb_array(self) -> np.ndarray:
        return codecs.decode_png(self.rgb, channels=3)

    def depth_array(self) -> np.ndarray:
        return codecs.decode_npy_b64(self.depth, dtype=np.float32, ndim=2)

    def camera(self) -> Any:
        from services.common.geometry import Camera

        return Camera(
            K=np.asarray(self.intrinsics, np.float64),
            world_T_cam=np.asarray(self.world_T_cam, np.float64),
        )

    @model_validator(mode="after")
    def _rgb_depth_match(self) -> Observation:
        from services.common.geometry import check_camera

        h, w = self.rgb_array().shape[:2]
        if self.depth_array().shape != (h, w):
            raise ValueError("depth must have the same height and width as rgb")
        check_camera(np.asarray(self.intrinsics), np.asarray(self.world_T_cam), w, h)
        return self


class Box(Strict):
    """Axis-aligned box in pixels of the image that was sent: `[x1, y1, x2, y2]`."""

    x1: float
    y1: float
    x2: float
    y2: float
    label: str = ""
    score: float = Field(default=1.0, ge=0.0, le=1.0)

    @model_validator(mode="after")
    def _ordered(self) -> Box:
        if not (self.x2 >= self.x1 and self.y2 >= self.y1):
            raise ValueError("box corners must satisfy x2 >= x1 and y2 >= y1")
        if not all(math.isfinite(v) for v in (self.x1, self.y1, self.x2, self.y2)):
            raise ValueError("box coordinates must be finite")
        return self

    @property
    def center(self) -> tuple[float, float]:
        """`c(·)` of paper Eq. 12: the box centre (u, v)."""
        return ((self.x1 + self.x2) / 2.0, (self.y1 + self.y2) / 2.0)

    @property
    def area(self) -> float:
        return (self.x2 - self.x1) * (self.y2 - self.y1)

    def iou(self, other: Box) -> float:
        ix = max(0.0, min(self.x2, other.x2) - max(self.x1, other.x1))
        iy = max(0.0, min(self.y2, other.y2) - max(self.y1, other.y1))
        inter = ix * iy
        union = self.area + other.area - inter
        return inter / union if union > 0 else 0.0

    def as_xyxy(self) -> list[float]:
        return [self.x1, self.y1, self.x2, self.y2]


class TaskSpec(Strict):
    """What the robot is asked to do: a language instruction L, a goal image G, or both.

    A planner given a goal image alone sees no instruction and no task family: the scene's
    contents come from the images (the evaluation protocol's ``goal`` input).
    """

    task: str | None = Field(
        default=None, min_length=1, max_length=64, description="task family, e.g. put_in_bowl"
    )
    instruction: str = Field(default="", max_length=2000, description="language instruction L")
    goal_image: PngB64 | None = Field(default=None, description="goal image G, base64 PNG")

    @model_validator(mode="after")
    def _an_input(self) -> TaskSpec:
        if not self.instruction.strip() and self.goal_image is None:
            raise ValueError("a task needs an instruction or a goal image")
        return self


class Problem(BaseModel):
    """RFC 9457 problem details, the error body of every service."""

    model_config = ConfigDict(extra="allow")

    type: str = "about:blank"
    title: str
    status: int
    detail: str | None = None
    instance: str | None = None


class Health(Strict):
    status: Literal["ok"] = "ok"
    service: str


class Readiness(Strict):
    ready: bool
    service: str
    checks: dict[str, str] = Field(default_factory=dict)
