"""Env specs, the maze layout and ground truth, wrappers, and the scripted maze expert."""

from __future__ import annotations

import numpy as np
import pytest

from tdrp_cli.envs import make_env, make_expert, parse_env_spec
from tdrp_cli.envs.maze import MazeLayout, maze_layout_of
from tdrp_cli.errors import EnvSpecError
from tdrp_cli.rollout import rollout


def test_spec_roundtrip_and_options():
    spec = parse_env_spec("maze:medium?start=random&distractors=16")
    assert (spec.family, spec.name, dict(spec.options)) == ("maze", "medium", {"start": "random", "distractors": "16"})
    assert str(spec) == "maze:medium?start=random&distractors=16"
    assert parse_env_spec("maze").name == "medium"
    assert str(parse_env_spec("gym:CartPole-v1").with_options(max_steps="5")) == "gym:CartPole-v1?max_steps=5"


@pytest.mark.parametrize("bad", ["", "bogus:x", "robosuite", "maze:medium?start", "maze:medium?a=1&a=2"])
def test_bad_specs_say_what_is_valid(bad):
    with pytest.raises(EnvSpecError):
        parse_env_spec(bad)


def test_unknown_family_lists_valid_ones():
    with pytest.raises(EnvSpecError, match="maze.*robosuite.*gym"):
        parse_env_spec("mujoco:Ant")


def test_maze_layout_ground_truth_matches_pointmaze():
    env = make_env("maze:medium")
    layout = maze_layout_of(env)
    maze = env.unwrapped.maze
    for cell in layout.free_cells:
        assert np.allclose(layout.cell_center(cell), maze.cell_rowcol_to_xy(np.array(cell)))
        assert layout.cell_at(layout.cell_center(cell)) == cell
    assert layout.cell_distances[layout.goal_cell] == 0
    assert layout.cell_distances[layout.start_cells[0]] == 10  # medium: S at (1,1), G at (6,6)


def test_layout_file_and_its_errors(tmp_path):
    good = tmp_path / "wall.txt"
    good.write_text("#####\n#S#G#\n#.#.#\n#...#\n#####\n")
    env = make_env(f"maze:{good}")
    assert maze_layout_of(env).cell_distances[1, 1] == 6  # around the wall, not through it
    for text, problem in [
        ("####\n#S.#\n####\n", "goal"),
        ("#####\n#S.G.\n#####\n", "enclosed"),
        ("#####\n#SxG#\n#####\n", "unknown characters"),
        ("#####\n#S#G#\n#####\n", "cannot reach"),
    ]:
        bad = tmp_path / "bad.txt"
        bad.write_text(text)
        with pytest.raises(EnvSpecError, match=problem):
            MazeLayout.load(str(bad))
    with pytest.raises(EnvSpecError, match="unknown maze"):
        make_env("maze:nowhere")


def test_maze_env_contract():
    env = make_env("maze:umaze?max_steps=7&distractors=3")
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (11,) == env.observation_space.shape
    assert env.obs_names[-1] == "distractor[2]" and len(env.obs_names) == 11
    for _ in range(7):
        obs, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        assert "success" in info
    assert truncated and not terminated  # the time limit is a truncation


def test_start_random_covers_free_cells_and_fixed_keeps_s():
    layout = maze_layout_of(make_env("maze:medium"))
    for mode, expected in (("fixed", {layout.start_cells[0]}), ("random", set(layout.free_cells))):  # goal cell too
        env = make_env(f"maze:medium?start={mode}")
        cells = set()
        for seed in range(300):
            obs, _ = env.reset(seed=seed)
            cells.add(layout.cell_at(obs[:2]))
        assert cells == expected


def test_reset_with_seed_is_reproducible():
    env = make_env("maze:medium?start=random&distractors=2")
    first = [env.reset(seed=5)[0]] + [env.step(np.ones(2, np.float32))[0] for _ in range(3)]
    second = [env.reset(seed=5)[0]] + [env.step(np.ones(2, np.float32))[0] for _ in range(3)]
    assert all(np.array_equal(a, b) for a, b in zip(first, second, strict=True))


@pytest.mark.parametrize("spec", ["maze:umaze?start=random", "maze:medium?start=random", "maze:medium", "maze:detour"])
def test_maze_expert_succeeds_from_any_start(spec):
    env = make_env(spec)
    expert = make_expert(env)
    successes = sum(bool(rollout(env, expert, seed, seed).success.any()) for seed in range(20))
    assert successes / 20 >= 0.95


def test_gym_family_flattens_and_reports_success():
    env = make_env("gym:CartPole-v1?max_steps=5")
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.max_steps == 5
    _, _, _, _, info = env.step(env.action_space.sample())
    assert info["success"] is False
    with pytest.raises(EnvSpecError, match="Nope"):
        make_env("gym:Nope-v0")
    with pytest.raises(EnvSpecError, match="no scripted expert"):
        make_expert(env)
