"""The rewards the benchmarks train PPO with, made by the library's own builders."""

from __future__ import annotations

from tdrp_cli.data.reader import Dataset
from tdrp_cli.encoder.model import Encoder
from tdrp_cli.envs.maze import MazeLayout
from tdrp_cli.eval.true_distance import TrueDistance
from tdrp_cli.goals import make_goals
from tdrp_cli.reward.model import RewardModel


def reward_model(
    encoder: Encoder,
    data: Dataset,
    form: str,
    env: str,
    source: str = "final",
    lam: float | None = None,
) -> RewardModel:
    """What `goals` then `shape --preset maze` make for `env`: goals from `data`'s final states
    (the goal) or initial ones (a chain's next skill); lambda the maze preset's unless `lam` is given."""
    goals = make_goals(encoder, data, source)
    preset = "maze" if lam is None else None
    return RewardModel.from_goals(encoder, goals, lam=lam, preset=preset, form=form, env_spec=env)


def true_distance(layout: MazeLayout, obs_dim: int, env: str) -> TrueDistance:
    """The maze's true shortest-path distance as a reward, lambda set from its (first) start cell."""
    return TrueDistance(layout, obs_dim, layout.cell_center(layout.start_cells[0]), env)
