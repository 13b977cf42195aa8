"""`maze:random?seed=N`: reproducible PointMaze layouts where the straight line to the goal lies.

A benchmark over many mazes needs layouts nobody drew, the same on every machine, and built so
that Euclidean distance is a bad guide: start and goal are placed where the shortest path is at
least twice the straight line. Only PCG64's raw output is used (not `Generator` methods, whose
streams NumPy may change between versions), and every choice is made over lists in a fixed order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import shortest_path

from tdrp_cli.envs.maze import FREE, GOAL, START, WALL
from tdrp_cli.envs.spec import EnvSpec, parse_env_spec, parse_float, parse_int
from tdrp_cli.errors import EnvSpecError

RANDOM_NAME = "random"
RANDOM_OPTIONS = ("seed", "rows", "cols", "loops")
SIZE_RANGE = (5, 25)  # rows and cols of the outer grid, border walls included
MIN_RATIO = 2  # shortest path >= MIN_RATIO * straight line between start and goal centres
MIN_PATH = 8  # shortest path in cells, so that no task is trivial
TOP_FRACTION = 4  # start and goal: uniform among the top 1/TOP_FRACTION qualifying pairs by ratio
_STEPS = ((-1, 0), (1, 0), (0, -1), (0, 1))  # N, S, W, E on the lattice


@dataclass(frozen=True)
class RandomMaze:
    """The parameters of a generated layout; `name` spells them all, and parses back."""

    seed: int = 0
    rows: int = 9
    cols: int = 9
    loops: float = 0.2  # fraction of the perfect maze's dead ends opened into a loop

    @classmethod
    def from_spec(cls, spec: EnvSpec) -> RandomMaze:
        """Reads only this generator's options; the maze family rejects unknown ones."""
        lo, hi = SIZE_RANGE
        return cls(
            seed=parse_int(spec, "seed", cls.seed),
            rows=parse_int(spec, "rows", cls.rows, minimum=lo, maximum=hi),
            cols=parse_int(spec, "cols", cls.cols, minimum=lo, maximum=hi),
            loops=parse_float(spec, "loops", cls.loops, minimum=0.0, maximum=1.0),
        )

    @classmethod
    def from_name(cls, name: str) -> RandomMaze:
        """`random` or `random?seed=3&rows=9...` (a generated layout's name) -> its parameters."""
        spec = parse_env_spec(f"maze:{name}")
        unknown = sorted(set(spec.options) - set(RANDOM_OPTIONS))
        if unknown:
            raise EnvSpecError(f"unknown option(s) {', '.join(unknown)} in maze {name!r}; valid: {usage()}")
        return cls.from_spec(spec)

    @property
    def name(self) -> str:
        """`random?seed=...&rows=...&cols=...&loops=...`; the float's repr parses back to it exactly."""
        return f"{RANDOM_NAME}?seed={self.seed}&rows={self.rows}&cols={self.cols}&loops={self.loops!r}"

    def generate(self) -> tuple[str, ...]:
        """The layout's rows: `#` walls, `.` free, one `S` and one `G`."""
        draw = _Draw(self.seed)
        wall = _perfect_maze(draw, self.rows - 1 + self.rows % 2, self.cols - 1 + self.cols % 2)
        _braid(draw, wall, self.loops)
        wall = _stretch(draw, wall, self.rows, self.cols)
        start, goal = _place(draw, wall, self.name)
        grid = np.where(wall, WALL, FREE)
        grid[start], grid[goal] = START, GOAL
        return tuple("".join(row) for row in grid)


def usage() -> str:
    lo, hi = SIZE_RANGE
    d = RandomMaze()
    return (
        f"seed=N (>= 0, default {d.seed}), rows=N and cols=N ({lo}..{hi}, border walls included, "
        f"default {d.rows}x{d.cols}), loops=F (0..1, default {d.loops!r})"
    )


class _Draw:
    """Uniform integers from PCG64's raw 64-bit output, by rejection (no modulo bias)."""

    def __init__(self, seed: int):
        self._bits = np.random.default_rng(seed).bit_generator

    def below(self, n: int) -> int:
        limit = (1 << 64) - (1 << 64) % n
        while True:
            value = int(self._bits.random_raw())
            if value < limit:
                return value % n

    def shuffled(self, items: list) -> list:
        """Fisher-Yates."""
        items = list(items)
        for i in range(len(items) - 1, 0, -1):
            j = self.below(i + 1)
            items[i], items[j] = items[j], items[i]
        return items


def _lattice_neighbours(cell: tuple[int, int], shape: tuple[int, int]) -> list[tuple[int, int]]:
    a, b = cell
    return [(a + da, b + db) for da, db in _STEPS if 0 <= a + da < shape[0] and 0 <= b + db < shape[1]]


def _between(p: tuple[int, int], q: tuple[int, int]) -> tuple[int, int]:
    """The grid cell of the wall between two adjacent lattice cells (lattice (a, b) is grid (2a+1, 2b+1))."""
    return p[0] + q[0] + 1, p[1] + q[1] + 1


def _perfect_maze(draw: _Draw, rows: int, cols: int) -> np.ndarray:
    """Randomized depth-first search on the lattice of an odd `rows` x `cols` grid: a spanning tree
    of the lattice cells, so one path between any two and dead ends at its leaves. True = wall."""
    shape = ((rows - 1) // 2, (cols - 1) // 2)
    wall = np.ones((rows, cols), bool)
    first = divmod(draw.below(shape[0] * shape[1]), shape[1])
    visited = {first}
    wall[2 * first[0] + 1, 2 * first[1] + 1] = False
    stack = [first]
    while stack:
        fresh = [n for n in _lattice_neighbours(stack[-1], shape) if n not in visited]
        if not fresh:
            stack.pop()
            continue
        nxt = fresh[draw.below(len(fresh))]
        wall[_between(stack[-1], nxt)] = False
        wall[2 * nxt[0] + 1, 2 * nxt[1] + 1] = False
        visited.add(nxt)
        stack.append(nxt)
    return wall


def _braid(draw: _Draw, wall: np.ndarray, loops: float) -> None:
    """Opens round(loops * dead ends) of the perfect maze's dead ends (in a drawn order) into a
    neighbour, preferring a neighbour that is a dead end too. loops=1 leaves none."""
    shape = ((wall.shape[0] - 1) // 2, (wall.shape[1] - 1) // 2)
    cells = [(a, b) for a in range(shape[0]) for b in range(shape[1])]

    def closed(cell):
        return [n for n in _lattice_neighbours(cell, shape) if wall[_between(cell, n)]]

    def dead_end(cell):
        return len(_lattice_neighbours(cell, shape)) - len(closed(cell)) == 1

    ends = [c for c in cells if dead_end(c)]
    for cell in draw.shuffled(ends)[: math.floor(loops * len(ends) + 0.5)]:
        if not dead_end(cell):  # opened from its neighbour already
            continue
        choices = [n for n in closed(cell) if dead_end(n)] or closed(cell)
        wall[_between(cell, choices[draw.below(len(choices))])] = False


def _stretch(draw: _Draw, wall: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """An even size: the odd maze one smaller with one interior wall row (column) doubled, so the
    passages through it are two cells long; corridors stay one cell wide and dead ends stay."""
    if rows % 2 == 0:
        i = 2 + 2 * draw.below((wall.shape[0] - 3) // 2)
        wall = np.insert(wall, i, wall[i], axis=0)
    if cols % 2 == 0:
        j = 2 + 2 * draw.below((wall.shape[1] - 3) // 2)
        wall = np.insert(wall, j, wall[:, j], axis=1)
    return wall


def _place(draw: _Draw, wall: np.ndarray, name: str) -> tuple[tuple[int, int], tuple[int, int]]:
    """Start and goal: among the free-cell pairs whose shortest path is >= MIN_PATH cells and >=
    MIN_RATIO times the straight line (checked in integers), sorted by that ratio (ties by cell
    order), one drawn uniformly from the top 1/TOP_FRACTION; then which end is the goal."""
    free = np.argwhere(~wall)  # row-major
    index = np.full(wall.shape, -1)
    index[tuple(free.T)] = np.arange(len(free))
    edges = [(index[i, j], index[i + di, j + dj]) for i, j in free for di, dj in ((1, 0), (0, 1))]
    src, dst = np.array([e for e in edges if e[1] >= 0]).T
    graph = coo_matrix((np.ones(len(src)), (src, dst)), shape=(len(free),) * 2).tocsr()
    path = shortest_path(graph, directed=False, unweighted=True)
    if not np.isfinite(path).all():
        raise AssertionError(f"generated maze {name} has unreachable cells")  # a spanning tree cannot
    path = path.astype(np.int64)
    a, b = np.triu_indices(len(free), k=1)
    line2 = ((free[a] - free[b]) ** 2).sum(axis=1)
    steps = path[a, b]
    ok = (steps >= MIN_PATH) & (steps * steps >= MIN_RATIO * MIN_RATIO * line2)
    if not ok.any():
        raise EnvSpecError(
            f"maze {name}: no start and goal cells with a shortest path >= {MIN_PATH} cells and >= {MIN_RATIO}x "
            "the straight line; use a larger maze or fewer loops"
        )
    a, b, ratio2 = a[ok], b[ok], steps[ok] ** 2 / line2[ok]
    order = np.lexsort((b, a, -ratio2))
    pick = order[draw.below(max(1, -(-len(order) // TOP_FRACTION)))]
    ends = (tuple(free[a[pick]]), tuple(free[b[pick]]))
    start, goal = ends if draw.below(2) == 0 else ends[::-1]
    return (int(start[0]), int(start[1])), (int(goal[0]), int(goal[1]))
