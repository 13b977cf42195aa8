"""`train --shaping bipars`: BiPaRS's learned shaping weight (explicit mapping), on tiny real data."""

from __future__ import annotations

import copy
import json
import shutil

import numpy as np
import pytest
import torch
from conftest import ENV, TINY_PPO, run_tdrp
from stable_baselines3 import PPO
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.envs import make_env
from tdrp_cli.errors import OptionError
from tdrp_cli.policy_file import bipars_weight_file
from tdrp_cli.reward.shape import make_reward_model
from tdrp_cli.reward.wrapper import ShapedReward
from tdrp_cli.rl.bipars import Bipars, BiparsCallback, BiparsOptions, bipars_reward
from tdrp_cli.rl.config import TrainConfig
from tdrp_cli.rl.presets import PPOPreset
from tdrp_cli.rl.run_dir import RunDir

# short episodes from any cell, some in the goal's: true rewards within a few hundred steps
SUCCEEDING = f"{ENV}&start=random&max_steps=10"
TINY = PPOPreset(num_envs=2, n_steps=64, batch_size=64, n_epochs=2, net_arch=(32, 32), learning_rate=3e-4)


@pytest.fixture(scope="module")
def bipars_run(tiny_models, tmp_path_factory):
    """512 steps of `--shaping bipars --goals goals.pt` (four rollouts), checkpoints at 256 and 512."""
    run = tmp_path_factory.mktemp("bipars-run") / "run"
    args = ["train", SUCCEEDING, "-o", run, "--shaping", "bipars", "--goals", tiny_models / "goals.pt", *TINY_PPO]
    result = run_tdrp(*args, "--timesteps", "512", "--checkpoint-every", "256", "--json")
    assert result.code == 0, result.stderr
    return run


def _state(path):
    return torch.load(path, map_location="cpu", weights_only=True)  # tensors only: no pickle


def _same(a, b) -> bool:
    """Two state dicts (nested, with tensors) hold the same values."""
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.shape == b.shape and bool(torch.equal(a, b))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(map(_same, a, b))
    return a == b


def _progress(run) -> dict[str, np.ndarray]:
    lines = RunDir(run).progress.read_text().splitlines()
    header, rows = lines[0].split(","), [line.split(",") for line in lines[1:]]
    return {key: np.array([float(r[i]) if r[i] else np.nan for r in rows]) for i, key in enumerate(header)}


def test_a_bipars_run_logs_z_and_learns_its_weight(bipars_run):
    files = RunDir(bipars_run)
    progress = _progress(bipars_run)
    assert len(progress["bipars/z_mean"]) == 4 and np.isfinite(progress["bipars/z_std"]).all()
    assert progress["bipars/z_mean"][0] == pytest.approx(1.0, abs=1e-6)  # z starts at 1: the shaping as given
    assert progress["bipars/z_std"][-1] > 0 and progress["bipars/updates"][-1] == 4
    config = json.loads(files.config.read_text())
    assert config["shaping"] == "bipars" and config["bipars_options"] == {"f": "euclid", "lr": 0.001}
    assert config["reward"]["kind"] == "bipars" and config["reward"]["shaping"]["lambda"] > 0
    names = sorted(p.name for p in files.checkpoints.iterdir())
    assert names == ["ppo_256_steps.bipars.pt", "ppo_256_steps.zip", "ppo_512_steps.bipars.pt", "ppo_512_steps.zip"]
    final = _state(files.bipars)
    initial = Bipars(10, BiparsOptions(), TINY, seed=0).state()
    assert _same(initial["weight"], Bipars(10, BiparsOptions(), TINY, seed=0).state()["weight"])  # seeded
    assert final["updates"] == 4 and not _same(final["weight"], initial["weight"])  # z_phi moved


def test_resume_continues_with_the_checkpoints_z_phi(bipars_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(bipars_run, run)
    files = RunDir(run)
    saved = _state(files.bipars_state(512))  # what the newest checkpoint kept (before the 4th update)
    assert saved["updates"] == 3
    refused = run_tdrp("train", SUCCEEDING, "-o", run, "--resume", "--shaping", "fixed")
    assert refused.code == 2 and refused.error_line().startswith("tdrp: error: --shaping fixed: the run in")
    # a checkpoint every 130 steps: the first, at 520, comes before the resumed run's first update
    result = run_tdrp("train", SUCCEEDING, "-o", run, "--resume", "--timesteps", "640", "--checkpoint-every", "130")
    assert result.code == 0, result.stderr
    assert _same(_state(files.bipars_state(520)), saved)  # z_phi, V_true and both optimisers, as checkpointed
    assert _state(files.bipars)["updates"] == 4  # and it went on from there: one more rollout, one more update


def test_the_upper_level_reads_the_true_reward_and_leaves_the_policy(tiny_models, tmp_path):
    """One real rollout of zero true reward moves nothing (the shaped rewards are not what phi
    follows); a true reward does move phi, and the step leaves the policy's weights as they were."""
    config = TrainConfig(
        env=ENV, run_dir=tmp_path, learner=TINY, preset="maze", shaping="bipars", goals=tiny_models / "goals.pt"
    )
    shaping = bipars_reward(config, None)
    bipars = Bipars(10, BiparsOptions(), TINY, seed=0)
    env = bipars.observed(ShapedReward(DummyVecEnv([lambda: make_env(ENV)] * 2), shaping), shaping)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0, policy_kwargs={"net_arch": [32]})
    model.set_logger(Logger(None, []))  # SB3's default logger would leave a directory in the system temp dir
    callback = BiparsCallback(bipars, env)
    initial = copy.deepcopy(bipars.state())
    model.learn(total_timesteps=1, callback=callback)  # one rollout of 64 steps in 2 envs
    rollout = callback.rollout
    assert rollout.states.shape == (64, 2, 10) and rollout.actions.shape == (64, 2, 2)
    assert not rollout.rewards.any() and (model.rollout_buffer.rewards < -0.1).all()  # shaped, not true, < 0
    assert callback.stats["grad_norm"] == 0.0 and _same(bipars.state()["weight"], initial["weight"])
    np.testing.assert_allclose(rollout.weights, 1.0, atol=1e-6)  # what the policy saw: z_phi(s) = 1

    rollout.rewards[10, 0] = 1.0  # a success, in the true reward only
    policy = copy.deepcopy(model.policy.state_dict())
    grads = [None if p.grad is None else p.grad.clone() for p in model.policy.parameters()]
    stats = bipars.update(model.policy, rollout)
    assert stats["grad_norm"] > 0 and not _same(bipars.state()["weight"], initial["weight"])
    assert _same(model.policy.state_dict(), policy)  # the policy is held fixed: weights and gradients
    after = [p.grad for p in model.policy.parameters()]
    assert all(g is a is None or _same(a, g) for a, g in zip(after, grads, strict=True))


def test_f_model_is_the_reward_models_shaping_at_z_one(tiny_models, tmp_path):
    reward = make_reward_model(tiny_models / "enc.pt", tiny_models / "goals.pt").model
    config = TrainConfig(
        env=ENV, run_dir=tmp_path, learner=TINY, preset="maze", shaping="bipars", bipars_options={"f": "model"}
    )
    shaping = bipars_reward(config, reward)
    obs = np.stack([make_env(ENV).reset(seed=k)[0] for k in range(4)])
    before, after = shaping.distance(obs[:2]), shaping.distance(obs[2:])
    rewards = np.array([0.0, 1.0])
    shaping.weights = np.ones(2)
    np.testing.assert_allclose(shaping.shape(rewards, before, after), reward.shape(rewards, before, after))
    shaping.weights = np.zeros(2)
    np.testing.assert_allclose(shaping.shape(rewards, before, after), rewards)  # z = 0: the shaping ignored


def test_bad_combinations_are_one_line(tiny_models, tmp_path):
    cases = [
        (["--shaping", "bipars", "--goals", tiny_models / "goals.pt", "--algo", "sac"], "--shaping bipars: PPO only"),
        (["--shaping", "bipars", "--bipars-f", "model"], "--bipars-f model: needs --reward-model"),
        (["--shaping", "magic"], "--shaping 'magic': expected fixed or bipars"),
    ]
    for i, (args, message) in enumerate(cases):
        result = run_tdrp("train", ENV, "-o", tmp_path / f"run{i}", "--timesteps", "128", *args)
        assert result.code == 2 and message in result.error_line(), result.stderr
        assert not (tmp_path / f"run{i}").exists()
    library = [
        ({"bipars_options": {"f": "model"}}, "--bipars-f: only with --shaping bipars"),
        ({"goals": tiny_models / "goals.pt"}, "--goals: only with --shaping bipars"),
        ({"shaping": "bipars", "online": True}, "not with --online"),
        ({"shaping": "bipars", "bipars_options": {"f": "cubic"}}, "--bipars-f 'cubic'"),
        ({"shaping": "bipars", "bipars_options": {"lr": -1.0}}, "--bipars-lr must be > 0"),
    ]
    for fields, message in library:
        with pytest.raises(OptionError, match=message):
            TrainConfig(env=ENV, run_dir=tmp_path / "x", learner=TINY, preset="maze", **fields)
    reward = make_reward_model(tiny_models / "enc.pt", tiny_models / "goals.pt").model
    both = TrainConfig(
        env=ENV, run_dir=tmp_path / "x", learner=TINY, preset="maze", shaping="bipars", goals=tiny_models / "goals.pt"
    )
    with pytest.raises(OptionError, match="give --goals or --reward-model"):
        bipars_reward(both, reward)
    with pytest.raises(OptionError, match="needs --goals"):
        bipars_reward(TrainConfig(env=ENV, run_dir=tmp_path / "x", learner=TINY, preset="maze", shaping="bipars"), None)


# slow: the suite must stay well inside CI's 20 minutes on 2 cores (make test-slow runs it)
@pytest.mark.slow
def test_evaluate_and_collect_run_a_bipars_policy_with_its_z_phi(bipars_run, tmp_path):
    """A BiPaRS policy observes (s, z_phi(s)): evaluate and collect load z_phi from the weight file
    that belongs to the policy, and collect records the env's own observations."""
    files = RunDir(bipars_run)
    assert bipars_weight_file(files.policy) == bipars_weight_file(files.best_policy) == files.bipars
    assert bipars_weight_file(files.checkpoint(256)) == files.bipars_state(256)
    for policy in (files.policy, files.checkpoint(256)):
        result = run_tdrp("evaluate", SUCCEEDING, policy, "--episodes", "2", "--json")
        assert result.code == 0, result.stderr
        assert 0.0 <= result.json()["success_rate"] <= 1.0
    out = tmp_path / "x.mcap"
    result = run_tdrp("collect", SUCCEEDING, "--policy", files.policy, "--episodes", "1", "-o", out)
    assert result.code == 0, result.stderr
    assert load_dataset(out).obs.shape[1] == 10  # the env's observation, not (s, z)

    run = tmp_path / "run"
    shutil.copytree(bipars_run, run)
    files = RunDir(run)
    files.bipars.write_bytes(b"not a torch file")
    damaged = run_tdrp("evaluate", SUCCEEDING, files.policy, "--episodes", "1")
    assert damaged.code == 2 and str(files.bipars) in damaged.error_line()
    files.bipars.unlink()
    missing = run_tdrp("evaluate", SUCCEEDING, files.policy, "--episodes", "1")
    assert missing.code == 2 and str(files.bipars) in missing.error_line() and "missing" in missing.error_line()
