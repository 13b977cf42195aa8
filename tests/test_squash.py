"""train --squash: a tanh-bounded PPO policy whose mean is clipped, and runs recorded before the clip."""

from __future__ import annotations

import json

import numpy as np
import torch
from conftest import ENV, TINY_PPO, run_tdrp

from tdrp_cli.envs import make_env
from tdrp_cli.policies import ClippedMeanPolicy
from tdrp_cli.policy_file import load_policy
from tdrp_cli.rl.run_dir import RunDir
from tdrp_cli.rollout import TrainedPolicy, noise_period


def test_squash_bounds_the_policy_and_is_recorded_only_when_set(tmp_path):
    run = tmp_path / "run"
    result = run_tdrp("train", ENV, "-o", run, "--timesteps", "256", "--squash", "--log-std-init", "-1", *TINY_PPO)
    assert result.code == 0, result.stderr
    files = RunDir(run)
    learner = json.loads(files.config.read_text())["learner"]
    assert learner["squash"] is True and learner["log_std_init"] == -1.0 and learner["clip_mean"] == 2.0
    model = load_policy(files.policy, make_env(ENV))
    assert model.use_sde and model.policy.squash_output
    assert isinstance(model.policy, ClippedMeanPolicy) and model.policy.clip_mean == 2.0
    plain = tmp_path / "plain"
    assert run_tdrp("train", ENV, "-o", plain, "--timesteps", "128", *TINY_PPO).code == 0
    recorded = json.loads(RunDir(plain).config.read_text())["learner"]
    assert not {"squash", "log_std_init", "clip_mean"} & set(recorded)  # as records made before them


def test_a_squashed_mean_is_clipped_where_tanh_still_moves(tmp_path):
    """A mean far past the bounds is held at the clip: the deterministic action is tanh(2), not 1,
    and the log-probability of a saturated action stays finite, so PPO's ratio cannot overflow."""
    run = tmp_path / "run"
    assert run_tdrp("train", ENV, "-o", run, "--timesteps", "128", "--squash", *TINY_PPO).code == 0
    env = make_env(ENV)
    policy = load_policy(RunDir(run).policy, env).policy
    with torch.no_grad():
        policy.action_net.bias.fill_(50.0)  # what an unclipped mean drifts to
    obs = torch.as_tensor(env.reset(seed=0)[0][None])
    action, _ = policy.predict(obs.numpy(), deterministic=True)
    np.testing.assert_allclose(action, np.tanh(2.0), rtol=1e-5)
    _, log_prob, _ = policy.evaluate_actions(obs, torch.ones(1, 2))
    assert torch.isfinite(log_prob).all()


def test_a_squashed_run_recorded_before_the_clip_resumes_unclipped(tmp_path):
    """`--clip-mean 0` records a squashed run as records made before the clip existed read (no
    clip_mean), and such a run resumes as it was made: unclipped, with SB3's own policy class."""
    run = tmp_path / "run"
    args = ("train", ENV, "-o", run, "--squash", "--clip-mean", "0", "--checkpoint-every", "64", *TINY_PPO)
    assert run_tdrp(*args, "--timesteps", "128").code == 0
    assert "clip_mean" not in json.loads(RunDir(run).config.read_text())["learner"]
    result = run_tdrp("train", ENV, "-o", run, "--resume", "--timesteps", "256")
    assert result.code == 0, result.stderr
    policy = load_policy(RunDir(run).policy, make_env(ENV)).policy
    assert type(policy).__name__ == "ActorCriticPolicy" and policy.squash_output


def test_stochastic_acting_redraws_gsde_noise_as_training_does_and_reproduces(tmp_path):
    """`evaluate --stochastic` samples as training does: gSDE's noise is a function of the state
    until its matrix is redrawn at the rollout length (n_steps), an episode's actions follow from its
    seed alone, and the caller's torch generator is left as it was."""
    run = tmp_path / "run"
    assert run_tdrp("train", ENV, "-o", run, "--timesteps", "128", "--squash", *TINY_PPO).code == 0
    env = make_env(ENV)
    policy = TrainedPolicy(RunDir(run).policy, env, stochastic=True)
    assert noise_period(policy.model) == 64
    obs = env.reset(seed=0)[0]
    torch.manual_seed(123)
    before = torch.get_rng_state()
    policy.reset(7)
    first = [policy.act(obs) for _ in range(65)]
    assert torch.equal(torch.get_rng_state(), before)
    np.testing.assert_array_equal(first[0], first[63])  # one matrix: the same state, the same noise
    assert not np.array_equal(first[63], first[64])  # redrawn at step 64
    policy.reset(7)
    np.testing.assert_array_equal(policy.act(obs), first[0])
    policy.reset(8)
    assert not np.array_equal(policy.act(obs), first[0])
    mean = TrainedPolicy(RunDir(run).policy, env).act(obs)
    assert not np.array_equal(mean, first[0])

    args = ("evaluate", ENV, RunDir(run).policy, "--episodes", "2", "--stochastic", "--json")
    sampled = [run_tdrp(*args) for _ in range(2)]
    assert all(r.code == 0 for r in sampled), sampled[0].stderr
    assert sampled[0].stdout == sampled[1].stdout
    assert json.loads(sampled[0].stdout)["stochastic"] is True
    plain = run_tdrp("evaluate", ENV, RunDir(run).policy, "--episodes", "1")
    assert plain.code == 0 and "(stochastic)" not in plain.stdout


def test_stochastic_acting_without_gsde_samples_at_every_step(tmp_path):
    run = tmp_path / "run"
    assert run_tdrp("train", ENV, "-o", run, "--timesteps", "128", *TINY_PPO).code == 0
    env = make_env(ENV)
    policy = TrainedPolicy(RunDir(run).policy, env, stochastic=True)
    assert noise_period(policy.model) is None
    obs = env.reset(seed=0)[0]
    policy.reset(0)
    assert not np.array_equal(policy.act(obs), policy.act(obs))
