"""Generated maze layouts (`maze:random?seed=N`): reproducible, connected, with dead ends, start and
goal where the straight line lies; and the layout travelling with the data to the ground truth."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from conftest import SHIPPED, run_tdrp

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.data.schema import DatasetMeta
from tdrp_cli.envs import make_env, make_expert, parse_env_spec
from tdrp_cli.envs.maze import MazeLayout, maze_layout_of
from tdrp_cli.envs.maze_generator import MIN_PATH, RandomMaze
from tdrp_cli.errors import EnvSpecError
from tdrp_cli.eval.maze_truth import FreeSpaceGrid
from tdrp_cli.eval.metrics import dataset_layout
from tdrp_cli.rollout import rollout

SIZES = [(7, 7), (9, 9), (8, 8), (11, 14), (13, 13), (25, 25)]
# Pinned output of the generator: a change here changes every generated benchmark maze.
SMALL = ("#######", "#S#...#", "#.#G###", "#.#...#", "#.###.#", "#.....#", "#######")
DIGEST = ("random?seed=1&rows=12&cols=15&loops=0.5", "ba82ef3ace3b558c2cdf09ecb3dc930c80f4e36aeb42654058b22e97b6027585")
STEPS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def free_neighbours(layout: MazeLayout, cell) -> int:
    return sum(layout.is_free((cell[0] + di, cell[1] + dj)) for di, dj in STEPS)


def test_same_seed_same_layout_and_pinned_output():
    first = MazeLayout.load("random?seed=0&rows=7&cols=7")
    assert first.rows == MazeLayout.load("random?seed=0&rows=7&cols=7").rows == SMALL
    name, digest = DIGEST
    rows = MazeLayout.load(name).rows
    assert hashlib.sha256("\n".join(rows).encode()).hexdigest() == digest, "\n".join(rows)
    assert len({MazeLayout.load(f"random?seed={seed}").rows for seed in range(10)}) == 10


def test_name_spells_every_parameter_and_loads_back():
    layout = MazeLayout.from_spec(parse_env_spec("maze:random?seed=3&start=random&distractors=2"))
    assert layout.name == "random?seed=3&rows=9&cols=9&loops=0.2"
    assert MazeLayout.load(layout.name).rows == layout.rows == MazeLayout.load("random?seed=3").rows
    assert MazeLayout.load("random").rows == MazeLayout.load("random?seed=0").rows
    assert maze_layout_of(make_env("maze:random?seed=3")).rows == layout.rows
    assert layout.default_max_steps() == 25 * len(layout.free_cells)


@pytest.mark.parametrize("rows,cols", SIZES)
@pytest.mark.parametrize("loops", [0.0, 0.2, 1.0])
def test_every_layout_is_connected_and_the_straight_line_lies(rows, cols, loops):
    for seed in range(50):
        layout = MazeLayout.load(f"random?seed={seed}&rows={rows}&cols={cols}&loops={loops}")
        assert layout.shape == (rows, cols)
        assert len(layout.start_cells) == 1
        assert all(np.isfinite(layout.cell_distances[c]) for c in layout.free_cells)
        assert layout.path_ratio >= 2, layout.name
        assert layout.cell_distances[layout.start_cells[0]] >= MIN_PATH, layout.name
        ends = sum(free_neighbours(layout, c) == 1 for c in layout.free_cells)
        assert (ends > 0) == (loops < 1), layout.name  # default: dead ends stay; loops=1 braids them all
        if loops == 0:  # a perfect maze: a tree over the free cells
            edges = sum(free_neighbours(layout, c) for c in layout.free_cells) // 2
            assert edges == len(layout.free_cells) - 1, layout.name


def bfs(layout: MazeLayout, source) -> dict:
    dist, frontier = {source: 0}, [source]
    while frontier:
        nxt = []
        for i, j in frontier:
            for di, dj in STEPS:
                cell = (i + di, j + dj)
                if layout.is_free(cell) and cell not in dist:
                    dist[cell] = dist[(i, j)] + 1
                    nxt.append(cell)
        frontier = nxt
    return dist


def test_start_and_goal_are_a_long_way_round_but_not_always_the_extreme_pair():
    below_best = 0
    for seed in range(30):
        layout = MazeLayout.load(f"random?seed={seed}")
        ratios = sorted(
            (
                d / np.hypot(a[0] - b[0], a[1] - b[1])
                for a in layout.free_cells
                for b, d in bfs(layout, a).items()
                if a < b and d >= MIN_PATH and d * d >= 4 * ((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2)
            ),
            reverse=True,
        )
        top = ratios[: -(-len(ratios) // 4)]  # the generator draws among the top quarter
        assert top[-1] - 1e-9 <= layout.path_ratio <= top[0] + 1e-9, layout.name
        below_best += layout.path_ratio < top[0] - 1e-9
    assert below_best >= 10


def test_path_ratio_of_the_built_in_layouts():
    assert MazeLayout.load("umaze").path_ratio == pytest.approx(3.0)  # 6 cells around, 2 across
    assert MazeLayout.load("detour").path_ratio == pytest.approx(17 / 3)
    assert MazeLayout.load("medium").path_ratio == pytest.approx(10 / np.hypot(5, 5))


def test_no_qualifying_pair_is_an_env_spec_error():
    with pytest.raises(EnvSpecError, match="no start and goal cells"):
        RandomMaze(seed=0, rows=5, cols=5).generate()


@pytest.mark.parametrize(
    "spec,problem",
    [
        ("maze:random?rows=4", "rows=4"),
        ("maze:random?cols=26", "must be in 5..25"),
        ("maze:random?seed=-1", "must be >= 0"),
        ("maze:random?seed=x", "not an integer"),
        ("maze:random?loops=1.5", "loops=1.5"),
        ("maze:random?loops=nan", "not a finite number"),
        ("maze:random?walls=3", "unknown maze option(s) walls"),
        ("maze:medium?seed=3", "unknown maze option(s) seed"),
        ("maze:random?rows=5&cols=5", "no start and goal cells"),
    ],
)
def test_bad_parameters_give_one_line_and_exit_2(tmp_path, spec, problem):
    result = run_tdrp("collect", spec, "--episodes", "1", "-o", tmp_path / "x.mcap")
    assert result.code == 2, result.stderr
    assert problem in result.error_line()
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_scripted_expert_solves_generated_layouts(seed):
    env = make_env(f"maze:random?seed={seed}&start=random")
    expert = make_expert(env)
    records = [rollout(env, expert, episode, episode) for episode in range(10)]
    assert all(r.success.any() for r in records), [r.length for r in records]


def test_metadata_without_maze_fields_still_reads():
    meta = DatasetMeta("gym:CartPole-v1", 4, 1, ["o"] * 4, ["a"], 0.02, "random", 0, "id")
    record = meta.to_record()
    assert not any(key.startswith("maze_") for key in record)  # nothing written for a non-maze
    assert DatasetMeta.from_record(record) == meta
    full = DatasetMeta(**{**meta.__dict__, "maze_name": "umaze", "maze_rows": list(SMALL), "maze_ratio": 2.5})
    assert DatasetMeta.from_record(full.to_record()) == full
    assert DatasetMeta.from_record({**full.to_record(), "future_key": "x"}) == full  # unknown keys ignored
    with pytest.raises(ValueError):
        DatasetMeta.from_record({**full.to_record(), "maze_rows": '{"a": 1}'})


def test_generated_maze_data_carries_its_ground_truth(tmp_path):
    spec = "maze:random?seed=7&start=random"
    data, encoder = tmp_path / "data.mcap", tmp_path / "id.pt"
    result = run_tdrp("collect", spec, "--policy", "expert", "--episodes", "3", "-o", data)
    assert result.code == 0, result.stderr
    layout = MazeLayout.from_spec(parse_env_spec(spec))
    meta = load_dataset(data).meta
    assert (meta.maze_name, tuple(meta.maze_rows), meta.maze_ratio) == (layout.name, layout.rows, layout.path_ratio)

    info = run_tdrp("info", "--json", data)
    assert info.code == 0 and info.json()["maze_ratios"] == [pytest.approx(layout.path_ratio)]
    assert info.json()["successes"] == 3
    assert "path ratio" in run_tdrp("info", data).stdout

    assert run_tdrp("fit-encoder", data, "--method", "identity", "-o", encoder).code == 0
    report = run_tdrp("eval-encoder", encoder, data, "--json")
    assert report.code == 0, report.stderr
    truth = report.json()
    assert {"encoder_descent", "encoder_truth_spearman_goal", "xy_descent", "true_descent"} <= set(truth)
    assert truth["true_descent"] > 0.95

    other = run_tdrp("eval-encoder", encoder, data, "--env", "maze:random?seed=8", "--json").json()
    assert other["encoder_truth_spearman_goal"] != truth["encoder_truth_spearman_goal"]  # --env wins

    land = run_tdrp("viz", "--landscape", encoder, data, "-o", tmp_path / "land.png")
    assert land.code == 0, land.stderr
    assert (tmp_path / "land.png").stat().st_size > 0


def test_data_without_a_layout_has_no_ground_truth(tmp_path):
    assert dataset_layout(load_dataset(SHIPPED)) is None  # maze data recorded before layouts were
    encoder = tmp_path / "id.pt"
    assert run_tdrp("fit-encoder", SHIPPED, "--method", "identity", "-o", encoder).code == 0
    land = run_tdrp("viz", "--landscape", encoder, SHIPPED, "-o", tmp_path / "land.png")
    assert land.code == 2 and "records no maze layout" in land.error_line()


def test_start_progress_follows_descent_from_the_start_along_the_true_path():
    """The start-progress figure: the true distance leads all the way, a straight line behind a
    wall gets nowhere (the detour's start faces the wall), a flat distance does not move."""
    layout = MazeLayout.from_spec(parse_env_spec("maze:detour"))
    grid, start = FreeSpaceGrid(layout), layout.cell_center(layout.start_cells[0])
    assert grid.progress_from(grid.geodesic, start) > 0.99
    assert grid.progress_from(np.linalg.norm(grid.xy - grid.goal_xy, axis=1), start) < 0.1
    assert grid.progress_from(np.zeros(len(grid.xy)), start) == 0.0


def test_start_climb_is_the_rim_of_the_deepest_false_minimum_the_start_reaches_downhill():
    """No climb on the true distance; a pit of depth D dug around the start, or anywhere the start
    reaches without climbing (a far dead end the descent from the start never visits), must be
    climbed out of by about D, in units of the start's value; a straight line behind a wall must
    be climbed too."""
    layout = MazeLayout.from_spec(parse_env_spec("maze:detour"))
    grid, start_xy = FreeSpaceGrid(layout), layout.cell_center(layout.start_cells[0])
    start = int(np.argmin(np.linalg.norm(grid.xy - start_xy, axis=1)))
    assert grid.climb_from(grid.geodesic, start_xy) == 0.0
    depth, on_the_way = 2.0, grid.geodesic < grid.geodesic[start] - 3.0
    far = np.flatnonzero(on_the_way)[np.argmax(np.linalg.norm(grid.xy[on_the_way] - start_xy, axis=1))]
    for centre in (start_xy, grid.xy[far]):
        dug = np.where(np.linalg.norm(grid.xy - centre, axis=1) < 0.3, grid.geodesic - depth, grid.geodesic)
        assert grid.climb_from(dug, start_xy) == pytest.approx(depth / dug[start], rel=0.1), centre
    assert grid.near_goal()[grid.descend(dug)[start]]  # the far pit: descent from the start passes it by
    assert grid.climb_from(np.linalg.norm(grid.xy - grid.goal_xy, axis=1), start_xy) > 0.1
