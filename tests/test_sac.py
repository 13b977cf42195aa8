"""`train --algo sac`: the second learner, with the reward applied to each sampled replay batch."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ENV, TINY_SAC, run_tdrp
from gymnasium import spaces
from stable_baselines3 import SAC

from tdrp_cli.errors import ModelFileError
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.rl.replay import ShapedReplayBuffer, load_buffer, save_buffer
from tdrp_cli.rl.run_dir import RunDir


@pytest.fixture(scope="module")
def reward(tiny_models):
    return tiny_models / "reward.pt"


def test_sac_run_checkpoints_its_buffer_and_resumes(reward, tmp_path):
    run = tmp_path / "run"
    args = ["train", ENV, "-o", run, "--reward-model", reward, "--checkpoint-every", "300", *TINY_SAC, "--json"]
    first = run_tdrp(*args, "--timesteps", "600")
    assert first.code == 0, first.stderr
    files = RunDir(run, "sac")
    config = json.loads(files.config.read_text())
    assert config["algo"] == "sac" and config["learner"]["batch_size"] == 32 and config["preset"] == "sb3"
    names = sorted(p.name for p in files.checkpoints.iterdir())
    # every checkpoint keeps its policy; only the newest keeps the (large) buffer
    assert names == ["sac_300_steps.zip", "sac_600_steps.replay.npz", "sac_600_steps.zip"], names
    assert SAC.load(files.policy).num_timesteps == 600  # plain SB3 loads it
    stored = np.load(files.replay(600), allow_pickle=False)
    assert stored["rewards"].shape[0] == 600 and (stored["rewards"] >= 0).all()  # raw rewards, not shaped
    resumed = run_tdrp(*args, "--timesteps", "900", "--resume")
    assert resumed.code == 0, resumed.stderr
    assert resumed.json()["timesteps"] == 900 and SAC.load(files.policy).num_timesteps == 900
    assert np.load(files.replay(900), allow_pickle=False)["rewards"].shape[0] == 900  # the buffer carried over
    assert run_tdrp("evaluate", ENV, files.policy, "--episodes", "1").code == 0
    assert run_tdrp("curves", run, "-o", tmp_path / "c.png").code == 0


def test_options_of_the_other_learner_are_refused(tmp_path):
    result = run_tdrp("train", ENV, "-o", tmp_path / "run", "--algo", "sac", "--n-epochs", "3")
    assert result.code == 2 and "--n-epochs: not a setting of --algo sac" in result.error_line()
    result = run_tdrp("train", ENV, "-o", tmp_path / "run", "--tau", "0.1")
    assert result.code == 2 and "--tau: not a setting of --algo ppo" in result.error_line()
    result = run_tdrp("train", ENV, "-o", tmp_path / "run", "--algo", "sac", "--sac-ent-coef", "lots")
    assert result.code == 2 and "--sac-ent-coef" in result.error_line()
    assert not (tmp_path / "run").exists()


def _filled_buffer(rng, size=64, obs_dim=10):
    space = spaces.Box(-10, 10, (obs_dim,), np.float32)
    buffer = ShapedReplayBuffer(size, space, spaces.Box(-1, 1, (2,), np.float32), device="cpu")
    for _ in range(size - 7):
        obs, nxt = rng.standard_normal((2, 1, obs_dim)).astype(np.float32)
        buffer.add(obs, nxt, rng.uniform(-1, 1, (1, 2)), rng.random(1) < 0.1, rng.random(1) < 0.05, [{}])
    return buffer


def test_sampled_batches_are_shaped_by_the_current_model(reward):
    """The buffer stores raw rewards; a sample is r - lambda * d(s') under whatever model is set now."""
    model = RewardModel.load(reward)
    buffer = _filled_buffer(np.random.default_rng(0))
    np.random.seed(1)
    raw = buffer.sample(16)
    buffer.reward_source = lambda: model
    np.random.seed(1)
    shaped = buffer.sample(16)
    assert np.array_equal(raw.observations.numpy(), shaped.observations.numpy())
    expected = raw.rewards.numpy()[:, 0] - model.lam * model.distance(raw.next_observations.numpy())
    assert np.allclose(shaped.rewards.numpy()[:, 0], expected, atol=1e-5)
    model.lam *= 2  # an online update: every stored transition is reshaped
    np.random.seed(1)
    again = buffer.sample(16).rewards.numpy()[:, 0]
    assert np.allclose(again, raw.rewards.numpy()[:, 0] - model.lam * model.distance(raw.next_observations.numpy()))


def test_buffer_file_round_trip_and_damage(tmp_path):
    rng = np.random.default_rng(2)
    buffer = _filled_buffer(rng)
    path = tmp_path / "replay.npz"
    save_buffer(buffer, path)
    other = _filled_buffer(np.random.default_rng(9))
    other.pos, other.full = 0, False
    assert load_buffer(other, path) == buffer.pos
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        assert np.array_equal(getattr(other, name)[: buffer.pos], getattr(buffer, name)[: buffer.pos]), name
    assert (other.pos, other.full) == (buffer.pos, buffer.full)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ModelFileError, match="unreadable replay buffer"):
        load_buffer(other, path)
