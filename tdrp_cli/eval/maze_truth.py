"""Ground truth of a maze, for judging a learned distance: a fine grid over the free space, the
true shortest-path distance to the goal on it, and observations synthesised at its points."""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from tdrp_cli.envs.maze import CELL_SIZE, MazeLayout
from tdrp_cli.errors import EnvSpecError

# 8-connected moves on the raster: (drow, dcol)
MOVES = np.array([(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)])


@dataclass(frozen=True)
class FreeSpaceGrid:
    """Points at the centres of a `per_cell` x `per_cell` raster of every free cell."""

    layout: MazeLayout
    per_cell: int = 10

    @cached_property
    def free(self) -> np.ndarray:
        """(R*k, C*k) bool raster of the free space."""
        cells = np.array([[c != "#" for c in row] for row in self.layout.rows])
        return np.kron(cells, np.ones((self.per_cell, self.per_cell), bool)).astype(bool)

    @cached_property
    def pixels(self) -> np.ndarray:
        """(M, 2) raster (row, col) of every free point."""
        return np.argwhere(self.free)

    @cached_property
    def node(self) -> np.ndarray:
        """Raster -> point index (-1 on walls)."""
        node = np.full(self.free.shape, -1, np.int64)
        node[tuple(self.pixels.T)] = np.arange(len(self.pixels))
        return node

    @property
    def spacing(self) -> float:
        return CELL_SIZE / self.per_cell

    @cached_property
    def xy(self) -> np.ndarray:
        """(M, 2) world x-y of every point."""
        rows, cols = self.layout.shape
        r, c = self.pixels[:, 0], self.pixels[:, 1]
        x = (c + 0.5) * self.spacing - cols * CELL_SIZE / 2
        y = rows * CELL_SIZE / 2 - (r + 0.5) * self.spacing
        return np.stack([x, y], axis=1)

    @cached_property
    def goal_xy(self) -> np.ndarray:
        return self.layout.cell_center(self.layout.goal_cell)

    @cached_property
    def neighbours(self) -> np.ndarray:
        """(M, 8) index of each point's 8 neighbours, -1 where blocked. A diagonal move is
        allowed only when both orthogonal moves are, so no path cuts a wall's corner."""
        shape = np.array(self.free.shape)
        out = np.full((len(self.pixels), len(MOVES)), -1, np.int64)
        for k, move in enumerate(MOVES):
            target = self.pixels + move
            inside = np.all((target >= 0) & (target < shape), axis=1)
            idx = np.full(len(self.pixels), -1, np.int64)
            idx[inside] = self.node[tuple(target[inside].T)]
            out[:, k] = idx
        for k, (dr, dc) in enumerate(MOVES):
            if dr and dc:
                vertical = out[:, np.flatnonzero(((dr, 0) == MOVES).all(axis=1))[0]]
                horizontal = out[:, np.flatnonzero(((0, dc) == MOVES).all(axis=1))[0]]
                out[(vertical < 0) | (horizontal < 0), k] = -1
        return out

    @cached_property
    def edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every open move between neighbouring points: (from, to, index into MOVES)."""
        open_ = self.neighbours >= 0
        source, move = np.nonzero(open_)
        return source, self.neighbours[open_], move

    @cached_property
    def geodesic(self) -> np.ndarray:
        """(M,) true shortest-path distance (world units) from every point to the goal."""
        source = int(np.argmin(np.linalg.norm(self.xy - self.goal_xy, axis=1)))
        rows, cols, move = self.edges
        lengths = np.linalg.norm(MOVES, axis=1) * self.spacing
        size = len(self.pixels)
        graph = coo_matrix((lengths[move], (rows, cols)), (size, size))
        dist = dijkstra(graph.tocsr(), indices=source)
        return dist + np.linalg.norm(self.xy[source] - self.goal_xy)

    def descend(self, values: np.ndarray) -> np.ndarray:
        """Follow steepest descent of `values` (M,) over the grid, one neighbour at a time, from
        every point; returns the (M,) index of the point each descent ends at (a minimum)."""
        padded = np.append(values, np.inf)  # index -1 -> +inf, never chosen
        candidates = np.concatenate([np.arange(len(values))[:, None], self.neighbours], axis=1)
        best = candidates[np.arange(len(values)), np.argmin(padded[candidates], axis=1)]
        for _ in range(int(np.ceil(np.log2(len(values) + 1))) + 1):  # pointer doubling
            best = best[best]
        return best

    def progress_from(self, values: np.ndarray, start_xy: np.ndarray) -> float:
        """How much of the true path to the goal steepest descent of `values` covers from the
        point nearest `start_xy`: 1 - (true distance where it ends) / (true distance at the start);
        1 reaches the goal, 0 (or below) gets nowhere. Where a fixed-start policy following the
        distance would be led."""
        start = int(np.argmin(np.linalg.norm(self.xy - start_xy, axis=1)))
        end = self.descend(values)[start]
        return float(1.0 - self.geodesic[end] / self.geodesic[start])

    def near_goal(self, radius: float = 0.5 * CELL_SIZE) -> np.ndarray:
        """(M,) whether each point is within `radius` of the goal."""
        return np.linalg.norm(self.xy - self.goal_xy, axis=1) <= radius

    def descent_fraction(self, values: np.ndarray, radius: float = 0.5 * CELL_SIZE) -> float:
        """Fraction of points whose steepest descent ends within `radius` of the goal."""
        return float(np.mean(self.near_goal(radius)[self.descend(values)]))

    def lowest_passes(self, values: np.ndarray, radius: float = 0.5 * CELL_SIZE) -> np.ndarray:
        """(M,) for every point, the lowest `values` a walk from it to the goal must rise to: over
        every path, the highest value on it, least (a minimax Dijkstra from the goal). A point on
        a slope down to the goal has its own value; one in a false minimum's basin, the basin's rim."""
        passes = np.full(len(values), np.inf)
        goal = np.flatnonzero(self.near_goal(radius))
        passes[goal] = values[goal]
        heap = [(float(values[i]), int(i)) for i in goal]
        heapq.heapify(heap)
        while heap:
            level, i = heapq.heappop(heap)
            if level > passes[i]:
                continue
            for j in self.neighbours[i]:
                if j >= 0 and max(level, values[j]) < passes[j]:
                    passes[j] = max(level, values[j])
                    heapq.heappush(heap, (passes[j], int(j)))
        return passes

    def climb_from(self, values: np.ndarray, start_xy: np.ndarray) -> float:
        """How far a policy that follows `values` downhill from the point nearest `start_xy` may
        have to climb to reach the goal, in units of the value at the start: over the points it
        reaches from the start without rising above the start's value, the deepest false minimum,
        (its lowest pass to the goal - its floor) / value at the start. 0: from everywhere there,
        some path to the goal only descends. The shaped reward is lambda times the distance,
        lambda scaled by the start's distance, so this is the height of a false minimum's rim in
        the reward PPO sees: where it is large, the policy stalls in that basin (measured over the
        generated layouts, bench/LAYOUTS.md)."""
        start = int(np.argmin(np.linalg.norm(self.xy - start_xy, axis=1)))
        below = values <= values[start]
        rows, cols, _ = self.edges
        keep = below[rows] & below[cols]
        graph = coo_matrix((np.ones(int(keep.sum())), (rows[keep], cols[keep])), (len(values),) * 2)
        _, label = connected_components(graph, directed=False)
        reached = label == label[start]
        climb = (self.lowest_passes(values) - values)[reached].max()
        return float(climb / max(values[start], 1e-12))


def maze_observations(
    obs_names: list[str], xy: np.ndarray, velocity: np.ndarray, goal_xy: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Observations a maze env would give at positions `xy` (M, 2) with `velocity` (M, 2),
    laid out by `obs_names` (as recorded in the dataset); distractors drawn from `rng`."""
    values = {
        "achieved_goal[0]": xy[:, 0],
        "achieved_goal[1]": xy[:, 1],
        "desired_goal[0]": np.full(len(xy), goal_xy[0]),
        "desired_goal[1]": np.full(len(xy), goal_xy[1]),
        "observation[0]": xy[:, 0],
        "observation[1]": xy[:, 1],
        "observation[2]": velocity[:, 0],
        "observation[3]": velocity[:, 1],
    }
    obs = np.empty((len(xy), len(obs_names)), np.float32)
    for k, name in enumerate(obs_names):
        if name in values:
            obs[:, k] = values[name]
        elif name.startswith("distractor["):
            obs[:, k] = rng.standard_normal(len(xy))
        else:
            raise EnvSpecError(f"observation {name!r} is not part of a maze observation")
    return obs


def velocity_columns(obs_names: list[str]) -> list[int]:
    return [obs_names.index("observation[2]"), obs_names.index("observation[3]")]
