"""Traj-VLMPC (paper §4): GMM trajectory sampling, voxel value map, closed-loop execution.

Importing the package registers the ``traj-vlmpc`` planner with the planner service.
"""

from services.planner.traj.planner import TrajVLMPC

__all__ = ["TrajVLMPC"]
