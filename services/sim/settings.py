"""Settings of the sim service (environment prefix ``SIM_``)."""

from __future__ import annotations

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.common.settings import ServiceSettings
from services.sim.robot import Limits
from services.sim.world import CameraConfig

_CAM = CameraConfig()
_LIM = Limits()


class SimSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="SIM_", extra="ignore")

    port: int = 8003
    max_envs: int = Field(default=16, ge=1, le=1024, description="429 beyond this many envs")
    max_rollout_frames: int = Field(
        default=4096, ge=1, description="largest N × T one rollout request may ask for"
    )
    max_rollout_bytes: int = Field(
        default=256 * 1024 * 1024, ge=1024, description="largest frames tensor of one rollout"
    )
    env_idle_s: float = Field(
        default=900.0, gt=0, description="at the cap, envs idle this long are evicted first"
    )
    camera_eye_m: tuple[float, float, float] = _CAM.eye
    camera_target_m: tuple[float, float, float] = _CAM.target
    camera_fov_y_deg: float = Field(default=_CAM.fov_y_deg, gt=1.0, lt=170.0)
    max_step_m: float = Field(default=_LIM.max_step_m, gt=0.0)
    max_rot_rad: float = Field(default=_LIM.max_rot_rad, gt=0.0)
    max_tilt_rad: float = Field(default=_LIM.max_tilt_rad, gt=0.0)
    workspace_min_m: tuple[float, float, float] = _LIM.workspace_min_m
    workspace_max_m: tuple[float, float, float] = _LIM.workspace_max_m
    max_reach_m: float = Field(default=_LIM.max_reach_m, gt=0.0)

    def camera(self) -> CameraConfig:
        return CameraConfig(
            eye=self.camera_eye_m, target=self.camera_target_m, fov_y_deg=self.camera_fov_y_deg
        )

    def limits(self) -> Limits:
        return Limits(
            max_step_m=self.max_step_m,
            max_rot_rad=self.max_rot_rad,
            max_tilt_rad=self.max_tilt_rad,
            workspace_min_m=self.workspace_min_m,
            workspace_max_m=self.workspace_max_m,
            max_reach_m=self.max_reach_m,
        )
