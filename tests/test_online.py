"""train --online (the paper's Algorithm 1) and skill chaining: the encoder trained beside the policy."""

from __future__ import annotations

import json
import types
from dataclasses import replace

import numpy as np
import pytest
import torch
from conftest import ENV, TINY_PPO, run_tdrp

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.rl.run_dir import RunDir


def test_online_and_skill_chaining(shaping_models, tiny_dataset, tmp_path):
    first = tmp_path / "first"
    result = run_tdrp("train", ENV, "-o", first, "--timesteps", "1024", "--online", *TINY_PPO, "--json")
    assert result.code == 0, result.stderr
    assert "tdrp/online_updates" in RunDir(first).progress.read_text().splitlines()[0]
    assert (
        run_tdrp(
            "goals", shaping_models / "enc.pt", tiny_dataset, "-o", tmp_path / "chain.pt", "--from", "initial"
        ).code
        == 0
    )
    assert (
        run_tdrp("shape", shaping_models / "enc.pt", tmp_path / "chain.pt", "-o", tmp_path / "chain-reward.pt").code
        == 0
    )
    second = tmp_path / "second"
    result = run_tdrp(
        "train",
        ENV,
        "-o",
        second,
        "--timesteps",
        "512",
        "--init-policy",
        RunDir(first).policy,
        "--reward-model",
        tmp_path / "chain-reward.pt",
        *TINY_PPO,
        "--json",
    )
    assert result.code == 0, result.stderr
    config = json.loads(RunDir(second).config.read_text())
    assert config["init_policy"].endswith("policy.zip") and config["reward"]["mode"] == "chain"
    wrong = run_tdrp(
        "train",
        ENV,
        "-o",
        tmp_path / "third",
        "--timesteps",
        "512",
        "--init-policy",
        RunDir(first).policy,
        *TINY_PPO[:-1],
        "64,64",
    )
    assert wrong.code == 2 and "does not match this run's (--net-arch" in wrong.error_line()
    assert not (tmp_path / "third").exists()  # validated before anything is written: a retry is not blocked


def test_online_qrl_trains_on_the_logged_and_the_policys_episodes(shaping_models, tiny_dataset, tmp_path):
    run, reward = tmp_path / "run", tmp_path / "guarded.pt"  # guarded by the logged states: every refit keeps it
    made = run_tdrp(
        "shape", shaping_models / "enc.pt", shaping_models / "goals.pt", "--support", tiny_dataset, "-o", reward
    )
    assert made.code == 0, made.stderr
    result = run_tdrp(
        "train", ENV, "-o", run, "--timesteps", "1024", "--reward-model", reward, "--online",
        "--online-method", "qrl", "--online-data", tiny_dataset, *TINY_PPO, "--json",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    config = json.loads((run / "config.json").read_text())
    assert config["online_options"] == {"method": "qrl", "data": [str(tiny_dataset)]}
    updates = [row.split(",") for row in (run / "progress.csv").read_text().splitlines()]
    column = updates[0].index("tdrp/online_updates")
    assert max(float(r[column]) for r in updates[1:] if r[column]) >= 1  # every 4 rollouts, once an episode ended
    initial, online = RewardModel.load(reward), RewardModel.load(run / "reward-online.pt")
    states = load_dataset(tiny_dataset).obs
    assert not np.allclose(initial.encoder.encode(states), online.encoder.encode(states))
    assert online.lam > 0 and online.centres.shape[1] == initial.centres.shape[1]
    assert torch.equal(online.support.states, initial.support.states) and online.support.slope == initial.support.slope
    assert np.allclose(online.distance(states), replace(online, support=None).distance(states))  # D = d on the data


def test_online_option_errors_name_the_problem_and_write_nothing(shaping_models, tmp_path):
    other_env = tmp_path / "8d.mcap"
    assert run_tdrp("collect", "maze:umaze", "--episodes", "1", "--max-steps", "5", "-o", other_env).code == 0
    cases = [
        (["--online", "--online-data", tmp_path / "nope.mcap"], "nope.mcap"),
        (["--online", "--online-data", other_env], "8d.mcap: 8-d observations, the env gives 10-d"),
        (["--online", "--online-method", "bogus"], "--online-method must be one of tdrp, qrl"),
        (["--online-method", "qrl"], "--online-method: only with --online"),
    ]
    for i, (args, message) in enumerate(cases):
        result = run_tdrp("train", ENV, "-o", tmp_path / f"run{i}", "--timesteps", "512", *args)
        assert result.code == 2 and message in result.error_line(), result.stderr
        assert not (tmp_path / f"run{i}").exists()


def test_a_diverging_online_update_is_undone_and_the_reward_kept(tiny_dataset):
    """An online encoder update whose loss or weights go non-finite must not end (or poison) the
    policy's run: the update is undone, a warning says so, the next update starts from good weights."""
    from stable_baselines3.common.logger import configure

    from tdrp_cli.encoder.fit import FitConfig, Trainer
    from tdrp_cli.errors import TdrpWarning
    from tdrp_cli.rl.online import OnlineTDRP, logged_episodes

    data = logged_episodes((str(tiny_dataset),), 10)
    callback = OnlineTDRP(env=None, initial=None, options={"method": "tdrp", "step": 2, "epochs": 3})
    callback.model = types.SimpleNamespace(logger=configure(None, []))  # what a learner gives its callbacks
    callback.trainer = Trainer(FitConfig(method="tdrp", step=2, lr=1e30, hidden=(16,), dim=4), data, None)
    before = {k: v.clone() for k, v in callback.trainer.encoder.state_dict().items()}
    with pytest.warns(TdrpWarning, match="diverged"):
        assert callback._update_encoder(data) is False
    after = callback.trainer.encoder.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before) and callback.diverged == 1
    callback.trainer.optimizer.param_groups[0]["lr"] = 1e-3
    assert callback._update_encoder(data) is True  # the next update, at a sane rate, goes on from the good weights
