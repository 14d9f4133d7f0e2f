"""Wire contracts of the VLM gateway (requests, results, responses) and its typed async client.

One endpoint per prompt of the paper: ``/v1/direction`` (φs, Eq. 1), ``/v1/localize`` (φC,
Eq. 10), ``/v1/switch`` (φD, Eq. 14), ``/v1/decompose`` and ``/v1/detect``. Every response carries
the validated ``result`` plus ``raw``, ``backend``, ``model``, ``prompt_id``, ``prompt_version``,
``cache`` (hit/miss) and ``latency_ms``. Boxes are in pixels of the image that was sent.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from services.common.http import ServiceClient
from services.common.schemas import Box, Matrix3, Matrix4, NpyB64, PngB64, Strict, Vec3

Axis = Literal[-1, 0, 1]
Int64 = Annotated[int, Field(ge=-(2**63), le=2**63 - 1)]
HintValue = bool | Int64 | float | str
"""A state hint's value; it is echoed in JSON answers, where integers beyond 64 bits do not go."""
W_D_LEVELS = (0.0, 0.5, 1.0)
NO_CACHE = {"Cache-Control": "no-cache"}
"""Request header: skip the cache lookup (the fresh answer is still stored)."""
NO_STORE = {"Cache-Control": "no-store"}
"""Request header: neither read nor write the cache."""
GOAL_OR_INSTRUCTION = "one of instruction and goal_image is needed"


def _given(field: str, kind: str) -> dict[str, Any]:
    return {"required": [field], "properties": {field: {"type": kind}}}


def _null(*fields: str) -> dict[str, Any]:
    return {"properties": {f: {"type": "null"} for f in fields}}


FIELD_DEPENDENCIES: list[Any] = [
    # a camera is K and its pose together, or neither
    {"anyOf": [_null("intrinsics", "world_T_cam"),
               {"allOf": [_given("intrinsics", "array"), _given("world_T_cam", "array")]}]},
    # depth is of an image: no depth without one (decompose takes an optional image)
    {"anyOf": [_null("depth"), _given("image", "string")]},
]  # fmt: skip
"""The dependencies between request fields, as JSON Schema, so the OpenAPI document says them."""
TASK_INPUT: dict[str, Any] = {
    "anyOf": [
        {"required": ["instruction"], "properties": {"instruction": {"pattern": "\\S"}}},
        _given("goal_image", "string"),
    ]
}
"""The paper's prompts need G or L: an instruction that is not blank, or a goal image."""


class GatewayRequest(Strict):
    """Fields common to every endpoint: the current observation `O_t` and the task input G ∨ L."""

    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"allOf": [*FIELD_DEPENDENCIES, TASK_INPUT]}
    )

    image: PngB64 = Field(description="current observation O_t, base64 PNG (RGB)")
    instruction: str = Field(default="", max_length=4000, description="language instruction L")
    goal_image: PngB64 | None = Field(default=None, description="goal image G, base64 PNG")
    task: str | None = Field(
        default=None, max_length=64, description="task family, if known (narrows the vocabulary)"
    )
    depth: NpyB64 | None = Field(default=None, description="H×W float32 metric depth, base64 npy")
    intrinsics: Matrix3 | None = Field(default=None, description="K (3×3) of the image")
    world_T_cam: Matrix4 | None = Field(default=None, description="camera pose, OpenCV axes")
    achieved: list[str | dict[str, HintValue]] = Field(
        default_factory=list,
        max_length=64,
        description='completed sub-tasks ("pick peach" or their index) and state hints '
        '({"grasped": true})',
    )
    subtask_index: int | None = Field(
        default=None, ge=0, description="force the current sub-task (else inferred)"
    )
    recalled: dict[str, Vec3] = Field(
        default_factory=dict,
        max_length=32,
        description="world points (metres) where the caller saw objects on an earlier frame, "
        "by class: an object to pick that O_t does not show, far from the gripper, is looked "
        "for there rather than assumed behind the gripper",
    )
    backend: str | None = Field(
        default=None, max_length=64, description='override the configured backend ("a>b" chains)'
    )
    oracle_boxes: dict[str, Box] | None = Field(
        default=None, description="ground-truth boxes by class, used only by the oracle backend"
    )
    needs_task_input: ClassVar[bool] = True
    """The paper's prompts need G or L (goal-image episodes send no instruction)."""

    @model_validator(mode="after")
    def _goal_or_instruction(self) -> GatewayRequest:
        if self.needs_task_input and not self.instruction.strip() and self.goal_image is None:
            raise ValueError(GOAL_OR_INSTRUCTION)
        return self


class DirectionRequest(GatewayRequest):
    pass


class LocalizeRequest(GatewayRequest):
    pass


class SwitchRequest(GatewayRequest):
    pass


class DecomposeRequest(GatewayRequest):
    image: PngB64 | None = Field(default=None, description="optional scene image")  # type: ignore[assignment]


class DetectRequest(GatewayRequest):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"allOf": FIELD_DEPENDENCIES})
    needs_task_input: ClassVar[bool] = False
    prompt: str = Field(
        min_length=1, max_length=1000, description='open-vocabulary phrases, "red cube . blue bowl"'
    )
    box_threshold: float = Field(default=0.25, ge=0.0, le=1.0)


class SubTask(Strict):
    """One step of a decomposed instruction."""

    verb: str = Field(description="pick, place, push, reach, wipe, ...")
    target: str = Field(description="the object the robot interacts with")
    destination: str | None = Field(default=None, description="where the target goes")
    avoid: list[str] = Field(default_factory=list, description="interference objects")


class DirectionResult(Strict):
    """`{d̂x, d̂y, d̂z, r̂x, r̂y, r̂z, g}` of paper Eq. 1, world frame, signs only."""

    dx: Axis
    dy: Axis
    dz: Axis
    rx: Axis = 0
    ry: Axis = 0
    rz: Axis = 0
    g: Literal[0, 1]
    target: str = ""
    reasoning: str = ""

    def as_list(self) -> list[int]:
        return [self.dx, self.dy, self.dz, self.rx, self.ry, self.rz, self.g]


class LocalizeResult(Strict):
    """`{e_t, s_t, I_t}` of paper Eq. 10 and which sub-task they belong to."""

    end_effector: Box | None
    sub_goal: Box | None
    sub_goal_name: str
    interference: list[Box] = Field(default_factory=list)
    subtask_index: int = Field(ge=0)
    subtask: SubTask | None = None
    num_subtasks: int = Field(ge=0)
    missing: list[str] = Field(default_factory=list, description="named but not found")
    aim: list[float] | None = Field(
        default=None,
        min_length=2,
        max_length=2,
        description="[u, v] pixels of O_t: where the end effector's box centre should head "
        "next (the point the direction φs gave aims at); None where the backend gives none",
    )
    aim_m: list[float] | None = Field(
        default=None,
        min_length=3,
        max_length=3,
        description="[x, y, z] world metres: where the fingertips should go next (the same "
        "aim in 3-D, for Eq. 12 in world coordinates); None where the backend has no depth",
    )
    moved: Box | None = Field(
        default=None,
        description="the object the sub-task moves to s_t (X of push X → an area, place X → Y), "
        "or off the table, where the backend gives it: the moved-object term of Eq. 12 tracks it "
        "(docs/planner.md)",
    )
    destination_m: list[float] | None = Field(
        default=None,
        min_length=3,
        max_length=3,
        description="[x, y, z] world metres: where ``moved`` must go when that is no object "
        "of the scene (a push off the table: past the edge); the world form of the moved-object "
        "term measures to it instead of s_t; None elsewhere",
    )


class SwitchResult(Strict):
    """`w_D` of paper Eq. 14: weight of the pixel cost in Eq. 15."""

    w_D: float = Field(description="0, 0.5 or 1")
    reason: str = ""

    @field_validator("w_D")
    @classmethod
    def _three_levels(cls, v: float) -> float:
        if v not in W_D_LEVELS:
            raise ValueError(f"w_D must be one of {W_D_LEVELS}, got {v}")
        return float(v)


class DecomposeResult(Strict):
    subtasks: list[SubTask] = Field(min_length=1)


class DetectResult(Strict):
    boxes: list[Box] = Field(default_factory=list)


R = TypeVar("R", bound=BaseModel)


class GatewayResponse(Strict):
    raw: str = Field(description="what the backend said, verbatim (JSON text for local)")
    backend: str
    model: str
    prompt_id: str
    prompt_version: int
    cache: Literal["hit", "miss"]
    latency_ms: float
    fallback_from: str | None = Field(default=None, description="backend that failed, if any")


class DirectionResponse(GatewayResponse):
    result: DirectionResult


class LocalizeResponse(GatewayResponse):
    result: LocalizeResult


class SwitchResponse(GatewayResponse):
    result: SwitchResult


class DecomposeResponse(GatewayResponse):
    result: DecomposeResult


class DetectResponse(GatewayResponse):
    result: DetectResult


ENDPOINTS: dict[str, tuple[type[GatewayRequest], type[GatewayResponse]]] = {
    "direction": (DirectionRequest, DirectionResponse),
    "localize": (LocalizeRequest, LocalizeResponse),
    "switch": (SwitchRequest, SwitchResponse),
    "decompose": (DecomposeRequest, DecomposeResponse),
    "detect": (DetectRequest, DetectResponse),
}
RESULTS: dict[str, type[BaseModel]] = {
    "direction": DirectionResult,
    "localize": LocalizeResult,
    "switch": SwitchResult,
    "decompose": DecomposeResult,
    "detect": DetectResult,
}


class GatewayError(Exception):
    """A problem+json answer from the gateway."""

    def __init__(self, status: int, body: dict[str, Any]) -> None:
        super().__init__(f"{status}: {body.get('detail') or body.get('title')}")
        self.status = status
        self.body = body


G = TypeVar("G", bound=GatewayResponse)


class GatewayClient(ServiceClient):
    """Typed async client of the gateway; use as ``async with GatewayClient(url) as gw``."""

    error = GatewayError
    retry_post = True  # gateway calls are pure functions of the request: a retry is harmless

    async def _post(
        self, endpoint: str, req: GatewayRequest, response: type[G], cache: str | None
    ) -> G:
        headers = {"Cache-Control": cache} if cache else None
        body = req.model_dump(mode="json", exclude_none=True)
        r = await self._call("POST", f"/v1/{endpoint}", json=body, headers=headers)
        return response.model_validate_json(r.content)

    async def direction(self, req: DirectionRequest, cache: str | None = None) -> DirectionResponse:
        """φs (Eq. 1): per-axis movement direction and gripper state."""
        return await self._post("direction", req, DirectionResponse, cache)

    async def localize(self, req: LocalizeRequest, cache: str | None = None) -> LocalizeResponse:
        """φC (Eq. 10): end effector, next sub-goal and interference boxes."""
        return await self._post("localize", req, LocalizeResponse, cache)

    async def switch(self, req: SwitchRequest, cache: str | None = None) -> SwitchResponse:
        """φD (Eq. 14): the switcher weight w_D."""
        return await self._post("switch", req, SwitchResponse, cache)

    async def decompose(self, req: DecomposeRequest, cache: str | None = None) -> DecomposeResponse:
        """Long instruction → ordered sub-tasks."""
        return await self._post("decompose", req, DecomposeResponse, cache)

    async def detect(self, req: DetectRequest, cache: str | None = None) -> DetectResponse:
        """Open-vocabulary detection: phrases → scored boxes."""
        return await self._post("detect", req, DetectResponse, cache)
