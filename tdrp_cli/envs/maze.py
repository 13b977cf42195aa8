"""The embedded default: Gymnasium Robotics' PointMaze with a fixed goal cell from an ASCII layout.

Walls make the Euclidean distance to the goal lie, which is what TDRP is meant to fix, and the
layout gives the ground truth (shortest-path distance) that judges a learned distance.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from tdrp_cli.envs._imports import gymnasium_robotics
from tdrp_cli.envs.spec import EnvSpec, parse_choice
from tdrp_cli.errors import EnvSpecError

if TYPE_CHECKING:
    from tdrp_cli.envs.maze_generator import RandomMaze

BUILTIN_LAYOUTS = ("umaze", "medium", "large", "detour")
MAZE_OPTIONS = ("start",)
WALL, FREE, START, GOAL = "#", ".", "S", "G"
SUCCESS_RADIUS = 0.45  # PointMaze's own success test: ||achieved - goal|| <= 0.45
CELL_SIZE = 1.0  # PointMaze builds every maze with maze_size_scaling=1
CONTROL_DT = 0.01  # PointMaze: MuJoCo timestep 0.01 s, frame_skip 1
GOAL_NOISE = 0.25 * CELL_SIZE  # PointMaze draws each episode's goal uniformly within this of the cell's centre
Cell = tuple[int, int]


@dataclass(frozen=True)
class MazeLayout:
    """An ASCII maze: `#` wall, `.` free, `S` start cell(s), `G` the goal cell (exactly one)."""

    name: str
    rows: tuple[str, ...]

    def __post_init__(self) -> None:
        problem = self._problem()
        if problem:
            raise EnvSpecError(f"maze layout {self.name}: {problem}")

    def _problem(self) -> str | None:
        if not self.rows:
            return "is empty"
        width = len(self.rows[0])
        if any(len(row) != width for row in self.rows):
            return "rows differ in length"
        bad = set("".join(self.rows)) - {WALL, FREE, START, GOAL}
        if bad:
            return f"unknown characters {''.join(sorted(bad))!r} (use # . S G)"
        border = self.rows[0] + self.rows[-1] + "".join(r[0] + r[-1] for r in self.rows)
        if set(border) != {WALL}:
            return "must be enclosed by walls (#) on every side"
        if len(self.cells_of(GOAL)) != 1:
            return "needs exactly one goal cell G"
        if not self.cells_of(START):
            return "needs at least one start cell S"
        unreachable = [c for c in self.free_cells if not np.isfinite(self.cell_distances[c])]
        if unreachable:
            return f"cells {unreachable[:3]} cannot reach the goal"
        return None

    @classmethod
    def load(cls, name: str) -> MazeLayout:
        """A built-in layout by name, a generated one (`random`, or a generated layout's name such
        as `random?seed=3&rows=9&cols=9&loops=0.2`), or a layout file by path."""
        if name == "random" or name.startswith("random?"):
            from tdrp_cli.envs.maze_generator import RandomMaze

            return cls.generated(RandomMaze.from_name(name))
        if name in BUILTIN_LAYOUTS:
            text = resources.files("tdrp_cli.envs.layouts").joinpath(f"{name}.txt").read_text()
            return cls.parse(name, text)
        path = Path(name)
        if not path.is_file():
            raise EnvSpecError(f"unknown maze {name!r}: expected {', '.join(BUILTIN_LAYOUTS)}, random or a layout file")
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise EnvSpecError(f"maze layout {path}: cannot read ({exc})") from None
        return cls.parse(str(path), text)

    @classmethod
    def parse(cls, name: str, text: str) -> MazeLayout:
        return cls(name, tuple(line.strip() for line in text.splitlines() if line.strip()))

    @classmethod
    def from_spec(cls, spec: EnvSpec) -> MazeLayout:
        """The layout a maze spec names; `maze:random` takes its parameters from the options
        (other options are left to the env)."""
        if spec.name == "random":
            from tdrp_cli.envs.maze_generator import RandomMaze

            return cls.generated(RandomMaze.from_spec(spec))
        return cls.load(spec.name)

    @classmethod
    def generated(cls, params: RandomMaze) -> MazeLayout:
        """The layout `maze_generator.RandomMaze` parameters make, named by them."""
        return cls(params.name, params.generate())

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.rows), len(self.rows[0])

    def cells_of(self, kind: str) -> list[Cell]:
        return [(i, j) for i, row in enumerate(self.rows) for j, c in enumerate(row) if c == kind]

    @cached_property
    def free_cells(self) -> list[Cell]:
        """Every cell the point can occupy (free, start and goal cells)."""
        return [(i, j) for i, row in enumerate(self.rows) for j, c in enumerate(row) if c != WALL]

    @property
    def goal_cell(self) -> Cell:
        return self.cells_of(GOAL)[0]

    @property
    def start_cells(self) -> list[Cell]:
        return self.cells_of(START)

    def is_free(self, cell: Cell) -> bool:
        i, j = cell
        rows, cols = self.shape
        return 0 <= i < rows and 0 <= j < cols and self.rows[i][j] != WALL

    @cached_property
    def cell_distances(self) -> np.ndarray:
        """Shortest path length in cells from every cell to the goal (inf for walls)."""
        dist = np.full(self.shape, np.inf)
        dist[self.goal_cell] = 0
        queue = deque([self.goal_cell])
        while queue:
            i, j = queue.popleft()
            for nxt in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
                if self.is_free(nxt) and not np.isfinite(dist[nxt]):
                    dist[nxt] = dist[i, j] + 1
                    queue.append(nxt)
        return dist

    @property
    def path_ratio(self) -> float:
        """Shortest path over straight line, in cells, from the first start cell (row-major) to the
        goal, centre to centre: how far the straight line lies (1: not at all)."""
        (i, j), (gi, gj) = self.start_cells[0], self.goal_cell
        return float(self.cell_distances[i, j]) / float(np.hypot(i - gi, j - gj))

    def next_cell(self, cell: Cell) -> Cell:
        """The neighbour one step closer to the goal (the goal cell maps to itself)."""
        i, j = cell
        best = cell
        for nxt in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if self.is_free(nxt) and self.cell_distances[nxt] < self.cell_distances[best]:
                best = nxt
        return best

    def cell_center(self, cell: Cell) -> np.ndarray:
        """World x-y of a cell's centre, as PointMaze places it (row 0 at the top, +y up)."""
        rows, cols = self.shape
        i, j = cell
        return np.array([(j + 0.5 - cols / 2) * CELL_SIZE, (rows / 2 - i - 0.5) * CELL_SIZE])

    def cell_at(self, xy: np.ndarray) -> Cell:
        """The cell holding world point `xy`."""
        rows, cols = self.shape
        j = int(np.floor(xy[0] / CELL_SIZE + cols / 2))
        i = int(np.floor(rows / 2 - xy[1] / CELL_SIZE))
        return min(max(i, 0), rows - 1), min(max(j, 0), cols - 1)

    def to_maze_map(self) -> list[list[int | str]]:
        """The `maze_map` PointMaze takes: 1 wall, 0 free, 'g' goal, 'r' reset (start) cells."""
        code = {WALL: 1, FREE: 0, START: "r", GOAL: "g"}
        return [[code[c] for c in row] for row in self.rows]

    def default_max_steps(self) -> int:
        """PointMaze's own limits for its built-in mazes; about 25 steps per free cell otherwise."""
        return {"umaze": 300, "medium": 600, "large": 800}.get(self.name, 25 * len(self.free_cells))


class MazeStart(gym.Wrapper):
    """Chooses the start cell: the layout's `S` cells, or (`start=random`) any free cell.

    Random starts make data that covers the maze; the task is unchanged (same goal, same success).
    The goal cell is a start like any other: those episodes succeed at once, and their final
    states are the goal at rest, which arrival states at speed alone would not show.
    """

    def __init__(self, env: gym.Env, layout: MazeLayout, start: str):
        super().__init__(env)
        self.layout = layout
        self.start = start
        self._choices = layout.free_cells if start == "random" else layout.start_cells
        self._rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        cell = self._choices[self._rng.integers(len(self._choices))]
        options = {**(options or {}), "reset_cell": np.array(cell)}
        return self.env.reset(seed=seed, options=options)


def make_maze_env(spec: EnvSpec) -> tuple[gym.Env, MazeLayout]:
    """PointMaze on the spec's layout: fixed goal, sparse reward, success ends the episode."""
    valid = "start=fixed|random, max_steps=N, distractors=N"
    allowed = set(MAZE_OPTIONS)
    if spec.name == "random":
        from tdrp_cli.envs.maze_generator import RANDOM_OPTIONS, usage

        valid, allowed = f"{usage()}, {valid}", allowed | set(RANDOM_OPTIONS)
    unknown = set(spec.options) - allowed
    if unknown:
        raise EnvSpecError(f"unknown maze option(s) {', '.join(sorted(unknown))} in {spec}; valid: {valid}")
    layout = MazeLayout.from_spec(spec)
    start = parse_choice(spec, "start", ("fixed", "random"))
    gymnasium_robotics()
    from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv

    env = PointMazeEnv(
        maze_map=layout.to_maze_map(),
        reward_type="sparse",
        continuing_task=False,
        reset_target=False,
    )
    return MazeStart(env, layout, start), layout


def maze_layout_of(env: gym.Env) -> MazeLayout:
    """The layout behind a maze env made by `make_env`, for tools that need ground truth."""
    try:
        return env.get_wrapper_attr("layout")
    except AttributeError:
        raise EnvSpecError("this environment is not a tdrp maze") from None
