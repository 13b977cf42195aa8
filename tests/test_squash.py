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
