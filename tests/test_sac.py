"""`train --algo sac`: the second learner, with the reward applied to each sampled replay batch."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ENV, TINY_SAC, run_tdrp
from gymnasium import spaces
from stable_baselines3 import SAC
from torch import nn

from tdrp_cli.envs import make_env
from tdrp_cli.errors import ModelFileError
from tdrp_cli.policies import LayerNormCriticPolicy
from tdrp_cli.policy_file import load_policy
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


def test_critic_layer_norm_trains_resumes_and_loads_without_unpickling(reward, tmp_path):
    """--critic-layer-norm: LayerNorm in both Q networks and their targets, none in the actor;
    recorded, kept on --resume, and its zip read back as tdrp's own policy class."""
    run = tmp_path / "run"
    args = ["train", ENV, "-o", run, "--reward-model", reward, "--checkpoint-every", "300", *TINY_SAC]
    assert run_tdrp(*args, "--critic-layer-norm", "--timesteps", "300").code == 0
    files = RunDir(run, "sac")
    assert json.loads(files.config.read_text())["learner"]["critic_layer_norm"] is True
    env = make_env(ENV)
    model = load_policy(files.policy, env)
    assert isinstance(model.policy, LayerNormCriticPolicy)
    for critic in (model.policy.critic, model.policy.critic_target):
        norms = [m for m in critic.modules() if isinstance(m, nn.LayerNorm)]
        assert len(norms) == 4  # one per hidden layer (--net-arch 32,32) in each of the twin Qs
    assert not any(isinstance(m, nn.LayerNorm) for m in model.policy.actor.modules())
    resumed = run_tdrp(*args, "--timesteps", "600", "--resume")
    assert resumed.code == 0, resumed.stderr
    assert isinstance(load_policy(files.policy, env).policy, LayerNormCriticPolicy)
    # a plain critic's weights do not fit this one: refused in one line, nothing written
    plain = tmp_path / "plain"
    assert run_tdrp("train", ENV, "-o", plain, *TINY_SAC, "--timesteps", "100").code == 0
    assert "critic_layer_norm" not in json.loads(RunDir(plain, "sac").config.read_text())["learner"]
    into = tmp_path / "into"
    wrong = run_tdrp("train", ENV, "-o", into, *TINY_SAC, "--critic-layer-norm", "--init-policy",
                     RunDir(plain, "sac").policy, "--timesteps", "100")
    assert wrong.code == 2 and "--critic-layer-norm" in wrong.error_line() and not into.exists()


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
        success = {"success": bool(rng.random() < 0.05)}
        buffer.add(obs, nxt, rng.uniform(-1, 1, (1, 2)), rng.random(1) < 0.1, rng.random(1) < 0.05, [success])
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


def test_each_stored_distance_is_computed_once_per_model_and_row(reward):
    """The cache gives the distances a fresh pass gives; a row overwritten by `add`, or another
    model, is computed again; every other sample reads what is known."""
    from dataclasses import replace

    model = RewardModel.load(reward)
    calls = []
    counted = replace(model)
    counted.distance = lambda obs: calls.append(len(obs)) or model.distance(obs)
    buffer = _filled_buffer(np.random.default_rng(0), size=16)  # 9 rows filled
    buffer.reward_source = lambda: counted
    np.random.seed(2)
    first = buffer.sample(64)  # draws every filled row
    assert calls == [2 * 9]  # d(s) and d(s') of each distinct row, once, in one pass
    expected = first.rewards.numpy()[:, 0]
    direct = buffer._rows(np.arange(9))
    assert np.allclose(model.distance(direct["next_observations"]), buffer.distance_cache.values[:9, 1])
    np.random.seed(2)
    assert np.array_equal(buffer.sample(64).rewards.numpy()[:, 0], expected) and calls == [18]
    obs = np.full((1, 10), 3.0, np.float32)
    buffer.pos = 4  # the next add overwrites row 4
    buffer.add(obs, obs, np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])
    buffer.sample(64)
    assert calls == [18, 2]  # only the new row
    assert np.allclose(buffer.distance_cache.values[4], model.distance(np.vstack([obs, obs])))
    swapped = replace(model)  # an online update makes a new model: every row is stale
    swapped.distance = counted.distance
    buffer.reward_source = lambda: swapped
    np.random.seed(2)
    buffer.sample(64)  # draws rows 0-4 alone: the add left `pos` at 5
    assert calls == [18, 2, 2 * 5] and buffer.distance_cache.model is swapped
    assert buffer.distance_cache.known[:5].all() and not buffer.distance_cache.known[5:].any()


def test_a_sampled_failure_is_charged_under_the_absorbing_form(reward):
    """The buffer keeps each transition's success, so a sampled end by the env without one pays
    lambda * d(s') / (1 - gamma), and an end at a success or by the time limit the paper's term."""
    from dataclasses import replace

    model = replace(RewardModel.load(reward), form="absorbing")
    space = spaces.Box(-10, 10, (10,), np.float32)
    buffer = ShapedReplayBuffer(8, space, spaces.Box(-1, 1, (2,), np.float32), device="cpu")
    rng = np.random.default_rng(3)
    ends = [  # done, info
        (False, {}),
        (True, {"success": False}),  # a failure
        (True, {"success": True}),  # a success
        (True, {"success": False, "TimeLimit.truncated": True}),  # the time limit
    ]
    for done, info in ends:
        obs, nxt = rng.standard_normal((2, 1, 10)).astype(np.float32)
        buffer.add(obs, nxt, np.zeros((1, 2)), np.zeros(1), np.array([done]), [info])
    assert buffer.successes[:4, 0].tolist() == [0, 0, 1, 0]
    buffer.reward_source = lambda: model
    rows = np.arange(4)
    sampled = buffer._get_samples(rows)
    d = model.distance(buffer.next_observations[rows, 0])
    expected = -model.lam * d
    expected[1] /= 1 - model.gamma
    assert np.allclose(sampled.rewards.numpy()[:, 0], expected, rtol=1e-5)
    assert sampled.dones.numpy()[:, 0].tolist() == [0, 1, 1, 0]


def test_a_version_1_buffer_file_reads_as_no_failures(tmp_path):
    """Buffers saved before successes were kept: every termination read as a success (the paper's
    and the potential form never charged one)."""
    from tdrp_cli.rl.replay import BUFFER_FORMAT

    buffer = _filled_buffer(np.random.default_rng(4))
    arrays = {n: getattr(buffer, n)[: buffer.pos] for n in ("observations", "next_observations", "actions")}
    arrays |= {n: getattr(buffer, n)[: buffer.pos] for n in ("rewards", "dones", "timeouts")}
    header = np.array([1, buffer.buffer_size, buffer.pos, 0, 1], np.int64)
    path = tmp_path / "old.replay.npz"
    np.savez(path, format=np.array(BUFFER_FORMAT), header=header, **arrays)
    other = _filled_buffer(np.random.default_rng(5))
    assert load_buffer(other, path) == buffer.pos
    rows = slice(0, buffer.pos)
    assert np.array_equal(other.successes[rows], buffer.dones[rows] * (1 - buffer.timeouts[rows]))
    header[0] = 7
    np.savez(path, format=np.array(BUFFER_FORMAT), header=header, **arrays)
    with pytest.raises(ModelFileError, match="replay buffer version 7, this tdrp reads 1, 2"):
        load_buffer(other, path)


def test_buffer_file_round_trip_and_damage(tmp_path):
    rng = np.random.default_rng(2)
    buffer = _filled_buffer(rng)
    path = tmp_path / "replay.npz"
    save_buffer(buffer, path)
    other = _filled_buffer(np.random.default_rng(9))
    other.pos, other.full = 0, False
    assert load_buffer(other, path) == buffer.pos
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts", "successes"):
        assert np.array_equal(getattr(other, name)[: buffer.pos], getattr(buffer, name)[: buffer.pos]), name
    assert (other.pos, other.full) == (buffer.pos, buffer.full)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ModelFileError, match="unreadable replay buffer"):
        load_buffer(other, path)
