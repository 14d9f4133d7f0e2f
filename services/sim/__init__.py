"""PyBullet Franka Panda simulator: tasks, cameras, success checks, oracle rollouts."""
