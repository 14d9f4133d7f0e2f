"""The sim's pure-Python core (no web framework): ``make_env``, ``TASKS``, the scripted expert."""

from services.sim.env import SimEnv, StepResult, make_env
from services.sim.expert import Expert, expert_action, make_expert, reset_expert, run_expert
from services.sim.robot import Limits
from services.sim.tasks import TASKS, Task
from services.sim.world import CameraConfig

__all__ = [
    "TASKS",
    "CameraConfig",
    "Expert",
    "Limits",
    "SimEnv",
    "StepResult",
    "Task",
    "expert_action",
    "make_env",
    "make_expert",
    "reset_expert",
    "run_expert",
]
