"""How well a distance counts transitions (the paper's Table 1, as numbers): the within-episode
figures of `tdrp_cli.encoder.quality` and,
- on a maze, against ground truth over states spread across the free space (at rest): Spearman
  of the distance against the true shortest-path distance, and the descent figure (the fraction
  of points from which steepest descent on the distance reaches within half a cell of the goal).
  Both are measured for the distance to the goal itself (the goal cell's centre, at rest), which
  judges the distance, and for the distance to the goal set (k-means centres of the successful
  final states), which is what shaping uses. The goal set's minimum can lie anywhere in the union
  of the episodes' success discs (PointMaze moves the goal up to a quarter cell each episode,
  and arrivals are at speed), so its descent figure also judges the goal set, not only phi.
Each figure is reported beside the same one for raw (normalised) observations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdrp_cli.data.reader import Dataset
from tdrp_cli.encoder.model import Encoder
from tdrp_cli.encoder.quality import (
    ENCODER_KEY,
    RAW_KEY,
    raw_view,
    spearman,
    with_legacy_keys,
    within_episode_figures,
)
from tdrp_cli.envs.maze import MazeLayout
from tdrp_cli.envs.spec import EnvSpec, parse_env_spec
from tdrp_cli.errors import DatasetError, EnvSpecError
from tdrp_cli.eval.maze_truth import FreeSpaceGrid, maze_observations, velocity_columns
from tdrp_cli.goals import goal_distance, make_goals


@dataclass(frozen=True)
class MazeTruth:
    """Ground-truth figures of one distance (an encoder and its goal centres) on a maze."""

    spearman_still: float  # distance to the goal set, zero velocity
    spearman_moving: float  # distance to the goal set, velocities drawn from the data
    goal_set_descent: float  # steepest descent on the distance to the goal set reaches the goal
    spearman_goal: float  # distance to the goal at rest, zero velocity
    descent: float  # steepest descent on the distance to the goal at rest reaches the goal
    start_progress: float  # share of the true path covered by descent on the distance to the goal set from the start
    start_climb: float  # rim of the deepest false minimum the start reaches downhill, over the start's distance
    distance_still: np.ndarray  # (M,) distance to the goal set at zero velocity, for pictures
    distance_goal: np.ndarray  # (M,) distance to the goal at rest, at zero velocity


def goal_centres(encoder: Encoder, data: Dataset, clusters: int = 10, seed: int = 0) -> np.ndarray:
    """k-means centres of the encoded final states of the successful episodes in `data`, as
    `tdrp goals` makes them."""
    return make_goals(encoder, data, "final", clusters, seed).centres


def maze_layout_for(maze: EnvSpec | MazeLayout) -> MazeLayout:
    """The layout a maze spec names (generated ones included), or the layout itself."""
    if isinstance(maze, MazeLayout):
        return maze
    if maze.family != "maze":
        raise EnvSpecError(f"{maze}: ground-truth figures need a maze env")
    return MazeLayout.from_spec(maze)


def dataset_layout(data: Dataset) -> MazeLayout | None:
    """The maze layout recorded in the data's metadata (None if it records none: not a maze, or
    written before layouts were recorded). Shards of different layouts have no one ground truth."""
    recorded = [tuple(m.maze_rows) if m.maze_rows else None for m in data.metas]
    if all(rows is None for rows in recorded):
        return None
    if len(set(recorded)) > 1:
        raise DatasetError("the shards record different maze layouts (or some none); pass --env for the ground truth")
    meta = data.metas[0]
    return MazeLayout.parse(meta.maze_name or meta.env_spec, "\n".join(meta.maze_rows))


def ground_truth_maze(env: str | None, data: Dataset) -> EnvSpec | MazeLayout | None:
    """The maze a command's ground-truth figures are on: `--env` if given, else the layout the
    data records (None: neither)."""
    return parse_env_spec(env) if env else dataset_layout(data)


DISTRACTOR_DRAWS = 5


def maze_truth(
    encoder: Encoder, centres: np.ndarray, grid: FreeSpaceGrid, data: Dataset, rng: np.random.Generator
) -> MazeTruth:
    """Figures over the grid. Distractor dimensions get fresh noise at every point; since one
    draw can make or break a descent, with distractors the descent figures are the mean over
    DISTRACTOR_DRAWS draws (the Spearman figures and the pictures use the first)."""
    names = data.meta.obs_names
    draws = DISTRACTOR_DRAWS if any(n.startswith("distractor[") for n in names) else 1
    set_descents, goal_descents, progress, climbs = [], [], [], []
    starts = [grid.layout.cell_center(cell) for cell in grid.layout.start_cells]
    for draw in range(draws):
        still = maze_observations(names, grid.xy, np.zeros_like(grid.xy), grid.goal_xy, rng)
        z_still = encoder.encode(still)
        at_goal = maze_observations(names, grid.goal_xy[None], np.zeros((1, 2)), grid.goal_xy, rng)
        to_set = goal_distance(z_still, centres)
        to_goal = np.linalg.norm(z_still - encoder.encode(at_goal), axis=1)
        set_descents.append(grid.descent_fraction(to_set))
        goal_descents.append(grid.descent_fraction(to_goal))
        progress.append(np.mean([grid.progress_from(to_set, start) for start in starts]))
        climbs.append(np.mean([grid.climb_from(to_set, start) for start in starts]))
        if draw == 0:
            dist_still, dist_goal = to_set, to_goal
    velocities = data.obs[rng.integers(data.num_steps, size=len(grid.xy))][:, velocity_columns(names)]
    moving = maze_observations(names, grid.xy, velocities, grid.goal_xy, rng)
    dist_moving = goal_distance(encoder.encode(moving), centres)
    return MazeTruth(
        spearman(dist_still, grid.geodesic),
        spearman(dist_moving, grid.geodesic),
        float(np.mean(set_descents)),
        spearman(dist_goal, grid.geodesic),
        float(np.mean(goal_descents)),
        float(np.mean(progress)),
        float(np.mean(climbs)),
        dist_still,
        dist_goal,
    )


def evaluate(
    encoder: Encoder, data: Dataset, maze: EnvSpec | MazeLayout | None = None, seed: int = 0, clusters: int = 10
) -> dict[str, float]:
    """Every figure for `encoder` and for raw observations, as a flat dict for `--json`; the ground
    truth on `maze` (a spec or a layout, e.g. `dataset_layout(data)`) if given."""
    if data.obs.shape[1] != encoder.config.obs_dim:
        raise DatasetError(
            f"{data.shards[0]}: {data.obs.shape[1]}-d observations, the encoder takes {encoder.config.obs_dim}"
        )
    report: dict[str, float] = {"episodes": data.num_episodes, "steps": data.num_steps}
    layout = maze_layout_for(maze) if maze is not None else None
    grid = FreeSpaceGrid(layout) if layout is not None else None
    for name, model in ((ENCODER_KEY, encoder), (RAW_KEY, raw_view(encoder))):
        rng = np.random.default_rng(seed)
        report.update({f"{name}_{key}": value for key, value in within_episode_figures(model, data, rng).items()})
        if grid is not None:
            truth = maze_truth(model, goal_centres(model, data, clusters, seed), grid, data, rng)
            report[f"{name}_truth_spearman_still"] = truth.spearman_still
            report[f"{name}_truth_spearman_moving"] = truth.spearman_moving
            report[f"{name}_goal_set_descent"] = truth.goal_set_descent
            report[f"{name}_truth_spearman_goal"] = truth.spearman_goal
            report[f"{name}_descent"] = truth.descent
            report[f"{name}_start_progress"] = truth.start_progress
            report[f"{name}_start_climb"] = truth.start_climb
    if grid is not None:
        report["xy_descent"] = grid.descent_fraction(np.linalg.norm(grid.xy - grid.goal_xy, axis=1))
        report["true_descent"] = grid.descent_fraction(grid.geodesic)
    return with_legacy_keys(report)
