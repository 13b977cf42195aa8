"""The maze's true shortest-path distance as a reward: the ceiling a learned distance is judged
against. It has no false minimum, so a learner that fails with it fails for its own reasons."""

from __future__ import annotations

import numpy as np

from tdrp_cli.envs.maze import MazeLayout
from tdrp_cli.eval.maze_truth import FreeSpaceGrid
from tdrp_cli.reward.interface import FormulaShaping
from tdrp_cli.reward.presets import start_scaled_lambda


class TrueDistance(FormulaShaping):
    """A `Reward` whose distance is the geodesic to the goal at the observation's x-y (its first
    two dims, `achieved_goal`), read off a fine grid; lambda as the maze preset sets it."""

    def __init__(self, layout: MazeLayout, obs_dim: int, start_xy: np.ndarray, env: str, form: str = "paper"):
        self.grid = FreeSpaceGrid(layout, per_cell=20)
        self.obs_dim = obs_dim
        self.lam = start_scaled_lambda(float(self._lookup(start_xy[None])[0]))
        self.form, self.mode, self.gamma, self.env_spec = form, "goal", 0.99, env

    def _lookup(self, xy: np.ndarray) -> np.ndarray:
        nearest = np.argmin(((xy[:, None, :] - self.grid.xy[None]) ** 2).sum(-1), axis=1)
        return self.grid.geodesic[nearest]

    def distance(self, obs: np.ndarray) -> np.ndarray:
        return self._lookup(np.asarray(obs)[:, :2])  # achieved_goal = x, y

    def describe(self) -> dict:
        return {"kind": "true shortest-path distance", "lambda": self.lam, "form": self.form, "env_spec": self.env_spec}
