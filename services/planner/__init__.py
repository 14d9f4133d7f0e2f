"""VLMPC and Traj-VLMPC planning, episodes and traces."""
