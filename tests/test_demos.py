"""`train --demos`: logged episodes in a share of every SAC batch, shaped as the policy's own."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ENV, TINY_PPO, TINY_SAC, run_tdrp
from gymnasium import spaces

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.envs import make_env
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.rl.demos import as_transitions, demo_split, demo_transitions
from tdrp_cli.rl.replay import ShapedReplayBuffer
from tdrp_cli.rl.run_dir import RunDir


@pytest.fixture(scope="module")
def demos(tiny_dataset):
    env = make_env(ENV)
    try:
        yield demo_transitions((tiny_dataset,), ENV, env)
    finally:
        env.close()


def test_transitions_follow_each_episode_to_its_final_state(tiny_dataset, demos):
    data = load_dataset(tiny_dataset)
    assert len(demos) == data.num_steps and demos.episodes == data.num_episodes
    for e in range(data.num_episodes):
        rows = data.episode_slice(e)
        states = data.episode_states(e)
        assert np.array_equal(demos.observations[rows], states[:-1])
        assert np.array_equal(demos.next_observations[rows], states[1:])  # s_T at the end, not the next start
        assert demos.dones[rows].tolist() == [0.0] * (len(states) - 2) + [1.0]
    assert np.array_equal(demos.successes, data.success.astype(np.float32))
    assert not demos.timeouts.any()  # the expert's episodes end at the goal
    assert np.allclose(demos.actions, np.clip(data.actions, -1, 1))  # PointMaze's bounds [-1, 1]: as logged


def test_actions_are_scaled_to_the_learners_range_as_sb3_stores_its_own(tiny_dataset):
    data = load_dataset(tiny_dataset)
    low, high = np.array([-2.0, 0.0]), np.array([2.0, 4.0])
    demos = as_transitions(data, low, high)
    expected = np.clip(2 * (data.actions - low) / (high - low) - 1, -1, 1)
    assert np.allclose(demos.actions, expected, atol=1e-6)


def test_demo_split_keeps_both_sources_in_every_batch():
    assert demo_split(256, 0.5) == 128 and demo_split(32, 0.25) == 8
    assert demo_split(4, 0.01) == 1 and demo_split(4, 0.99) == 3
    assert demo_split(1, 0.5) == 0


def test_a_batch_draws_its_share_from_the_demos_shaped_as_the_policys(demos, tiny_models):
    obs_dim = demos.observations.shape[1]
    space = spaces.Box(-10, 10, (obs_dim,), np.float32)
    buffer = ShapedReplayBuffer(64, space, spaces.Box(-1, 1, (2,), np.float32), device="cpu")
    rng = np.random.default_rng(0)
    for _ in range(40):  # the policy's own: far from every demo state
        obs, nxt = (100 + rng.standard_normal((2, 1, obs_dim))).astype(np.float32)
        buffer.add(obs, nxt, rng.uniform(-1, 1, (1, 2)), np.zeros(1), np.zeros(1), [{}])
    model = RewardModel.load(tiny_models / "reward.pt")
    buffer.reward_source = lambda: model
    buffer.mix_demos(demos, 0.25)
    np.random.seed(0)
    batch = buffer.sample(32)
    obs = batch.observations.numpy()
    from_demos = obs[:, 0] < 50
    assert from_demos.sum() == 8 and not from_demos[:24].any()  # the policy's rows first, then the demos'
    demo_rows = [int(np.flatnonzero((demos.observations == row).all(axis=1))[0]) for row in obs[from_demos]]
    assert np.array_equal(batch.actions.numpy()[from_demos], demos.actions[demo_rows])
    expected = demos.rewards[demo_rows] - model.lam * model.distance(demos.next_observations[demo_rows])
    assert np.allclose(batch.rewards.numpy()[from_demos, 0], expected, atol=1e-5)
    assert np.array_equal(batch.dones.numpy()[from_demos, 0], demos.dones[demo_rows])  # a success is terminal
    buffer.mix_demos(None, 0.25)
    assert (buffer.sample(32).observations.numpy()[:, 0] > 50).all()  # without demos: the policy's only


def test_a_sac_run_with_demos_records_them_and_resumes_only_with_the_same(tiny_dataset, tiny_models, tmp_path):
    run = tmp_path / "run"
    base = ["train", ENV, "-o", run, "--reward-model", tiny_models / "reward.pt", *TINY_SAC]
    first = run_tdrp(*base, "--demos", tiny_dataset, "--timesteps", "300", "--checkpoint-every", "300")
    assert first.code == 0, first.stderr
    config = json.loads(RunDir(run, "sac").config.read_text())
    assert config["demos"] == [str(tiny_dataset)] and config["demo_ratio"] == 0.5
    assert config["demos_data"]["transitions"] == load_dataset(tiny_dataset).num_steps
    # the buffer file holds the policy's transitions alone: the demos are read again from their file
    assert np.load(RunDir(run, "sac").replay(300), allow_pickle=False)["rewards"].shape[0] == 300
    other = tmp_path / "other.mcap"
    assert run_tdrp("collect", ENV, "--policy", "random", "--episodes", "1", "-o", other).code == 0
    before = sorted(p.name for p in run.rglob("*"))
    refused = run_tdrp("train", ENV, "-o", run, "--resume", "--timesteps", "600", "--demos", other)
    assert refused.code == 2 and "not the demos the run" in refused.error_line()
    refused = run_tdrp("train", ENV, "-o", run, "--resume", "--timesteps", "600", "--demo-ratio", "0.3")
    assert refused.code == 2 and "--demo-ratio 0.3" in refused.error_line()
    assert sorted(p.name for p in run.rglob("*")) == before  # nothing written by a refused resume
    moved = tmp_path / "moved.mcap"
    moved.write_bytes(tiny_dataset.read_bytes())
    resumed = run_tdrp("train", ENV, "-o", run, "--resume", "--timesteps", "600", "--demos", moved, "--json")
    assert resumed.code == 0, resumed.stderr
    assert resumed.json()["timesteps"] == 600


def test_a_run_started_without_demos_resumes_without_them(tiny_dataset, tmp_path):
    run = tmp_path / "run"
    first = run_tdrp("train", ENV, "-o", run, *TINY_SAC, "--timesteps", "300", "--checkpoint-every", "300")
    assert first.code == 0, first.stderr
    refused = run_tdrp("train", ENV, "-o", run, "--resume", "--timesteps", "600", "--demos", tiny_dataset)
    assert refused.code == 2 and "not the demos the run" in refused.error_line()


@pytest.mark.parametrize(
    ("options", "problem"),
    [
        (["--demos", "{data}", *TINY_PPO], "--demos: SAC only"),
        (["--demo-ratio", "0.3", *TINY_SAC], "--demo-ratio: only with --demos"),
        (["--demos", "{data}", "--demo-ratio", "1", *TINY_SAC], "--demo-ratio must be in (0, 1)"),
        (["--demos", "{missing}", *TINY_SAC], "missing.mcap"),
        (["--demos", "{damaged}", *TINY_SAC], "damaged.mcap"),
        (["--demos", "{medium}", *TINY_SAC], "obs/action dims 8/2, the run's env 10/2"),
        (["--demos", "{layout}", *TINY_SAC], "another maze layout"),
    ],
)
def test_bad_demos_are_refused_before_anything_is_written(options, problem, tiny_dataset, tmp_path):
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(tiny_dataset.read_bytes()[:200])
    medium = tmp_path / "medium.mcap"
    layout = tmp_path / "layout.mcap"
    env = ENV
    if "{medium}" in options:
        assert run_tdrp("collect", "maze:medium", "--policy", "random", "--episodes", "1", "-o", medium).code == 0
    if "{layout}" in options:  # generated layouts share a name: the recorded layout tells them apart
        env = "maze:random?seed=1"
        assert (
            run_tdrp("collect", "maze:random?seed=2", "--policy", "random", "--episodes", "1", "-o", layout).code == 0
        )
    paths = {"data": tiny_dataset, "missing": tmp_path / "missing.mcap", "damaged": damaged, "medium": medium}
    options = [str(o).format(**paths, layout=layout) for o in options]
    result = run_tdrp("train", env, "-o", tmp_path / "run", "--timesteps", "200", *options)
    assert result.code == 2 and problem in result.error_line()
    assert not (tmp_path / "run").exists()
