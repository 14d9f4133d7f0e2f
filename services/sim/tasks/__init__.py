"""Task registry: importing this package registers every task family by name."""

from services.sim.tasks import (  # noqa: F401 - imported for registration
    long_horizon,
    move_to_area,
    obstructed,
    push_button,
    push_off_table,
    put_in_bowl,
    wipe_spill,
)
from services.sim.tasks.base import TASKS, Task, Waypoint

ORDER = (
    "push_button",
    "push_off_table",
    "put_in_bowl",
    "move_to_area",
    "wipe_spill",
    "long_horizon",
    *(
        f"{t}{obstructed.SUFFIX}"
        for t in ("push_button", "put_in_bowl", "wipe_spill", "long_horizon")
    ),
)
for _name in ORDER:  # the paper's order, whatever the import order was
    TASKS[_name] = TASKS.pop(_name)

__all__ = ["TASKS", "Task", "Waypoint"]
