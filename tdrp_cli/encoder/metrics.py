"""How well a distance counts transitions (the paper's Table 1, as numbers).

- pairs: Spearman of ||phi(s_i) - phi(s_j)|| against |i - j|, pairs sampled within episodes;
- to-final: Spearman of ||phi(s_t) - phi(s_T)|| against T - t;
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
import torch
from scipy.stats import spearmanr

from tdrp_cli.data.reader import Dataset
from tdrp_cli.encoder.model import Encoder, EncoderConfig
from tdrp_cli.envs.maze import MazeLayout
from tdrp_cli.envs.maze_truth import FreeSpaceGrid, maze_observations, velocity_columns
from tdrp_cli.envs.spec import EnvSpec
from tdrp_cli.errors import DatasetError, EnvSpecError
from tdrp_cli.goals import fit_centres, goal_distance, goal_states


def raw_view(encoder: Encoder) -> Encoder:
    """The identity encoder with `encoder`'s normaliser: raw observations, same scaling."""
    raw = Encoder(EncoderConfig(encoder.config.obs_dim, kind="identity"))
    with torch.no_grad():
        raw.obs_mean.copy_(encoder.obs_mean)
        raw.obs_std.copy_(encoder.obs_std)
    return raw


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)


def episode_embeddings(encoder: Encoder, data: Dataset) -> list[np.ndarray]:
    """phi(s_0..s_T) of every episode."""
    states = [data.episode_states(e) for e in range(data.num_episodes)]
    flat = encoder.encode(np.concatenate(states))
    bounds = np.cumsum([0] + [len(s) for s in states])
    return [flat[bounds[i] : bounds[i + 1]] for i in range(len(states))]


def pair_spearman(episodes: list[np.ndarray], rng: np.random.Generator, pairs: int = 256) -> float:
    dists, gaps = [], []
    for z in episodes:
        if len(z) < 2:
            continue
        i, j = rng.integers(len(z), size=(2, pairs))
        keep = i != j
        dists.append(np.linalg.norm(z[i[keep]] - z[j[keep]], axis=1))
        gaps.append(np.abs(i[keep] - j[keep]))
    return spearman(np.concatenate(dists), np.concatenate(gaps)) if dists else float("nan")


def final_spearman(episodes: list[np.ndarray]) -> float:
    dists = [np.linalg.norm(z[:-1] - z[-1], axis=1) for z in episodes if len(z) > 1]
    togo = [np.arange(len(z) - 1, 0, -1) for z in episodes if len(z) > 1]
    return spearman(np.concatenate(dists), np.concatenate(togo)) if dists else float("nan")


@dataclass(frozen=True)
class MazeTruth:
    """Ground-truth figures of one distance (an encoder and its goal centres) on a maze."""

    spearman_still: float  # distance to the goal set, zero velocity
    spearman_moving: float  # distance to the goal set, velocities drawn from the data
    goal_set_descent: float  # steepest descent on the distance to the goal set reaches the goal
    spearman_goal: float  # distance to the goal at rest, zero velocity
    descent: float  # steepest descent on the distance to the goal at rest reaches the goal
    distance_still: np.ndarray  # (M,) distance to the goal set at zero velocity, for pictures
    distance_goal: np.ndarray  # (M,) distance to the goal at rest, at zero velocity


def goal_centres(encoder: Encoder, data: Dataset, clusters: int = 10, seed: int = 0) -> np.ndarray:
    """k-means centres of the encoded final states of the successful episodes in `data`."""
    return fit_centres(encoder.encode(goal_states(data, "final")), clusters, seed)


def maze_layout_for(spec: EnvSpec) -> MazeLayout:
    if spec.family != "maze":
        raise EnvSpecError(f"{spec}: ground-truth figures need a maze env")
    return MazeLayout.load(spec.name)


DISTRACTOR_DRAWS = 5


def maze_truth(
    encoder: Encoder, centres: np.ndarray, grid: FreeSpaceGrid, data: Dataset, rng: np.random.Generator
) -> MazeTruth:
    """Figures over the grid. Distractor dimensions get fresh noise at every point; since one
    draw can make or break a descent, with distractors the descent figures are the mean over
    DISTRACTOR_DRAWS draws (the Spearman figures and the pictures use the first)."""
    names = data.meta.obs_names
    draws = DISTRACTOR_DRAWS if any(n.startswith("distractor[") for n in names) else 1
    set_descents, goal_descents = [], []
    for draw in range(draws):
        still = maze_observations(names, grid.xy, np.zeros_like(grid.xy), grid.goal_xy, rng)
        z_still = encoder.encode(still)
        at_goal = maze_observations(names, grid.goal_xy[None], np.zeros((1, 2)), grid.goal_xy, rng)
        to_set = goal_distance(z_still, centres)
        to_goal = np.linalg.norm(z_still - encoder.encode(at_goal), axis=1)
        set_descents.append(grid.descent_fraction(to_set))
        goal_descents.append(grid.descent_fraction(to_goal))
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
        dist_still,
        dist_goal,
    )


def evaluate(
    encoder: Encoder, data: Dataset, maze: EnvSpec | None = None, seed: int = 0, clusters: int = 10
) -> dict[str, float]:
    """Every figure for `encoder` and for raw observations, as a flat dict for `--json`."""
    if data.obs.shape[1] != encoder.config.obs_dim:
        raise DatasetError(
            f"the data has {data.obs.shape[1]}-d observations, the encoder takes {encoder.config.obs_dim}"
        )
    report: dict[str, float] = {"episodes": data.num_episodes, "steps": data.num_steps}
    layout = maze_layout_for(maze) if maze is not None else None
    grid = FreeSpaceGrid(layout) if layout is not None else None
    for name, model in (("tdrp", encoder), ("raw", raw_view(encoder))):
        rng = np.random.default_rng(seed)
        episodes = episode_embeddings(model, data)
        report[f"{name}_pairs_spearman"] = pair_spearman(episodes, rng)
        report[f"{name}_final_spearman"] = final_spearman(episodes)
        if grid is not None:
            truth = maze_truth(model, goal_centres(model, data, clusters, seed), grid, data, rng)
            report[f"{name}_truth_spearman_still"] = truth.spearman_still
            report[f"{name}_truth_spearman_moving"] = truth.spearman_moving
            report[f"{name}_goal_set_descent"] = truth.goal_set_descent
            report[f"{name}_truth_spearman_goal"] = truth.spearman_goal
            report[f"{name}_descent"] = truth.descent
    if grid is not None:
        report["xy_descent"] = grid.descent_fraction(np.linalg.norm(grid.xy - grid.goal_xy, axis=1))
        report["true_descent"] = grid.descent_fraction(grid.geodesic)
    return report
