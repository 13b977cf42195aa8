"""robosuite tasks behind the tdrp env contract (short horizons keep these quick)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import run_tdrp

from tdrp_cli.collect import rollout
from tdrp_cli.data.reader import load_dataset
from tdrp_cli.envs import make_env, make_expert
from tdrp_cli.errors import EnvSpecError


@pytest.mark.parametrize(
    "task,obs_dim,action_dim",
    [("Door", 64, 7), ("Lift", 60, 7), ("Wipe", 55, 6), ("NutAssemblySquare", 64, 7), ("TwoArmPegInHole", 109, 12)],
)
def test_paper_tasks_build_with_the_contract(task, obs_dim, action_dim):
    env = make_env(f"robosuite:{task}?max_steps=3")
    obs, _ = env.reset(seed=1)
    assert obs.dtype == np.float32 and obs.shape == (obs_dim,) == env.observation_space.shape
    assert env.action_space.shape == (action_dim,) and env.control_dt == pytest.approx(0.05)
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(np.zeros(action_dim, np.float32))
        assert isinstance(info["success"], bool) and reward == 0.0  # sparse
    assert truncated and not terminated  # the horizon is a time-out, not a terminal state


def test_reset_seed_reproduces_the_scene():
    env = make_env("robosuite:Lift?max_steps=5")
    first, _ = env.reset(seed=7)
    env.reset(seed=8)
    again, _ = env.reset(seed=7)
    assert np.array_equal(first, again)
    assert not np.array_equal(first, env.reset(seed=8)[0])


def test_lift_expert_collects_successful_episodes(tmp_path):
    result = run_tdrp("collect", "robosuite:Lift", "--policy", "expert", "--episodes", "2", "-o", tmp_path / "l.mcap")
    assert result.code == 0, result.stderr
    assert "robosuite" not in result.stderr.lower()  # its import-time chatter stays off stderr
    data = load_dataset(tmp_path / "l.mcap")
    assert data.episode_success.all() and data.terminated[-1]


def test_bad_robosuite_specs():
    with pytest.raises(EnvSpecError, match="valid tasks: Door"):
        make_env("robosuite:Dance")
    with pytest.raises(EnvSpecError, match="bad option"):
        make_env("robosuite:Lift?robots=Nobody")
    with pytest.raises(EnvSpecError, match="no scripted expert"):
        make_expert(make_env("robosuite:Wipe?max_steps=2"))


@pytest.mark.slow
@pytest.mark.parametrize("task", ["Lift", "Door"])
def test_scripted_expert_success_rate(task):
    env = make_env(f"robosuite:{task}")
    expert = make_expert(env)
    successes = sum(bool(rollout(env, expert, seed, seed).success.any()) for seed in range(20))
    assert successes / 20 >= 0.6
