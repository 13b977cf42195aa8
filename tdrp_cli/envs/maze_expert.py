"""Scripted maze expert: shortest path over the layout's cells, PD control through the cell
centres, Gaussian action noise. The way D4RL's maze2d demonstrations were made."""

from __future__ import annotations

import numpy as np

from tdrp_cli.envs.maze import maze_layout_of


class MazeExpert:
    """Steers the point to the next cell on the shortest path, then onto the goal itself.

    It reads the true position and velocity from the simulator (a privileged expert), so it
    works from any start cell and whatever the observation holds (distractors included).
    """

    name = "expert"

    def __init__(self, env, kp: float = 10.0, kd: float = 1.0, noise: float = 0.2):
        self.layout = maze_layout_of(env)
        self.maze = env.unwrapped
        self.kp, self.kd, self.noise = kp, kd, noise
        self.low, self.high = env.action_space.low, env.action_space.high
        self._rng = np.random.default_rng()

    def reset(self, seed: int) -> None:
        self._rng = np.random.default_rng([seed, 0xE4])

    def target(self, xy: np.ndarray) -> np.ndarray:
        """Where to steer from `xy`: the next cell's centre, or the goal in the goal cell."""
        cell = self.layout.cell_at(xy)
        if cell == self.layout.goal_cell or not self.layout.is_free(cell):
            return np.asarray(self.maze.goal, dtype=np.float64)
        return self.layout.cell_center(self.layout.next_cell(cell))

    def act(self, obs: np.ndarray) -> np.ndarray:
        data = self.maze.point_env.data
        xy, velocity = data.qpos[:2].copy(), data.qvel[:2].copy()
        action = self.kp * (self.target(xy) - xy) - self.kd * velocity
        action += self.noise * self._rng.standard_normal(action.shape)
        return np.clip(action, self.low, self.high).astype(np.float32)
