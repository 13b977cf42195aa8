"""What `tdrp viz` draws: embeddings beside raw observations, and distance landscapes."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from sklearn.decomposition import PCA
from sklearn.manifold import TSNE

from tdrp_cli.data.reader import Dataset
from tdrp_cli.encoder.model import Encoder
from tdrp_cli.envs.maze import MazeLayout
from tdrp_cli.envs.spec import EnvSpec
from tdrp_cli.eval.maze_truth import FreeSpaceGrid
from tdrp_cli.eval.metrics import goal_centres, maze_layout_for, maze_truth, raw_view
from tdrp_cli.eval.plots import Landscape, Scatter, plot_embeddings, plot_landscapes

Labelled = tuple[str, Encoder]


def _episodes(data: Dataset, count: int, seed: int) -> np.ndarray:
    """Up to `count` episodes, successful ones first (the paper shows 30 successful ones)."""
    rng = np.random.default_rng(seed)
    good, other = np.flatnonzero(data.episode_success), np.flatnonzero(~data.episode_success)
    order = np.concatenate([rng.permutation(good), rng.permutation(other)])
    return np.sort(order[:count])


def embedding_figure(
    encoders: Sequence[Labelled], data: Dataset, path: Path, episodes: int = 30, seed: int = 0
) -> None:
    """Raw observations (t-SNE) beside each encoder's embedding (PCA to 2-D), by timestep."""
    chosen = _episodes(data, episodes, seed)
    states = [data.episode_states(e) for e in chosen]
    obs = np.concatenate(states)
    timestep = np.concatenate([np.arange(len(s)) for s in states])
    raw = raw_view(encoders[0][1]).encode(obs)
    perplexity = float(min(30, max(2, len(obs) // 4)))
    panels = [
        Scatter(
            "raw observations (t-SNE)",
            TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(raw),
            timestep,
        )
    ]
    for label, encoder in encoders:
        z = encoder.encode(obs)
        points = PCA(n_components=2, random_state=seed).fit_transform(z) if z.shape[1] > 2 else z
        panels.append(Scatter(f"{label} (PCA)", points, timestep))
    plot_embeddings(panels, path, suptitle=f"{len(chosen)} episodes of {data.meta.env_spec}")


def landscape_figure(
    encoders: Sequence[Labelled],
    data: Dataset,
    maze: EnvSpec | MazeLayout,
    path: Path,
    seed: int = 0,
    clusters: int = 10,
) -> dict[str, dict[str, float]]:
    """Distance to the goal (at rest) over the maze (a spec, or a layout such as the one the data
    records) at zero velocity for each encoder, raw observations, plain x-y distance and the true
    shortest path; returns the figures shown in the titles and the same for the goal set."""
    layout = maze_layout_for(maze)
    grid = FreeSpaceGrid(layout)
    panels, figures = [], {}
    for label, encoder in [*encoders, ("raw observations", raw_view(encoders[0][1]))]:
        centres = goal_centres(encoder, data, clusters, seed)
        truth = maze_truth(encoder, centres, grid, data, np.random.default_rng(seed))
        panels.append(Landscape(label, truth.distance_goal, truth.spearman_goal, truth.descent))
        figures[label] = {
            "spearman_goal": truth.spearman_goal,
            "descent": truth.descent,
            "spearman_still": truth.spearman_still,
            "spearman_moving": truth.spearman_moving,
            "goal_set_descent": truth.goal_set_descent,
        }
    xy = np.linalg.norm(grid.xy - grid.goal_xy, axis=1)
    for label, values in (("x-y distance", xy), ("true shortest path", grid.geodesic)):
        panels.append(Landscape(label, values, None, grid.descent_fraction(values)))
        figures[label] = {"descent": grid.descent_fraction(values)}
    plot_landscapes(
        grid,
        panels,
        path,
        suptitle=f"distance to the goal over {maze if isinstance(maze, EnvSpec) else layout.name} (zero velocity); "
        "hatched: steepest descent misses the goal",
    )
    return figures
