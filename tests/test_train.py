"""train, evaluate and curves with PPO: the run directory, the best policy, what train refuses."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ENV, TINY_PPO, run_tdrp
from stable_baselines3 import PPO

from tdrp_cli.rl.run_dir import RunDir


def test_train_writes_a_complete_run_directory(shaping_models, tmp_path):
    run = tmp_path / "run"
    result = run_tdrp(
        "train",
        ENV,
        "-o",
        run,
        "--reward-model",
        shaping_models / "reward.pt",
        "--timesteps",
        "1024",
        "--checkpoint-every",
        "512",
        *TINY_PPO,
        "--json",
    )
    assert result.code == 0, result.stderr
    summary = result.json()
    assert summary["timesteps"] == 1024 and summary["shaped_return"] < summary["raw_return"]
    files = RunDir(run)
    config = json.loads(files.config.read_text())
    assert config["reward"]["lambda"] > 0 and config["learner"]["n_steps"] == 64 and config["preset"] == "maze"
    assert files.command.read_text().startswith("tdrp train")
    assert "stable-baselines3" in json.loads(files.versions.read_text())
    assert sorted((run / "checkpoints").iterdir()) == [files.checkpoint(1024), files.checkpoint(512)]
    assert list(run.glob("events.out.tfevents*"))
    header = files.progress.read_text().splitlines()[0]
    assert "tdrp/success_rate" in header and "tdrp/shaped_return" in header and "tdrp/raw_return" in header
    assert PPO.load(files.policy).num_timesteps == 1024  # plain SB3 loads it
    evaluation = run_tdrp("evaluate", ENV, files.policy, "--episodes", "2", "--json")
    assert evaluation.code == 0, evaluation.stderr
    distances = {"start_distance", "final_distance", "least_distance", "failed_end_fraction"}
    figures = {"episodes", "stochastic", "success_rate", "mean_return", "mean_length"}
    assert set(evaluation.json()) == figures | distances
    assert evaluation.json()["stochastic"] is False
    assert all(evaluation.json()[k] is None for k in distances)  # no reward model, no distances
    judged = run_tdrp(
        "evaluate", ENV, files.policy, "--episodes", "2", "--reward-model", shaping_models / "reward.pt", "--json"
    )
    assert judged.code == 0, judged.stderr
    where = judged.json()
    assert 0 <= where["least_distance"] <= min(where["start_distance"], where["final_distance"])
    assert where["failed_end_fraction"] is None or where["failed_end_fraction"] >= 0
    other = run_tdrp("evaluate", "maze:umaze", files.policy, "--reward-model", shaping_models / "reward.pt")
    assert other.code == 2 and "reward.pt: the reward model takes 10-d observations" in other.error_line()
    again = run_tdrp("train", ENV, "-o", run, "--timesteps", "1024")
    assert again.code == 2 and "already holds files" in again.error_line()


def test_train_keeps_the_policy_of_the_best_success_rate(tmp_path):
    run = tmp_path / "run"
    env = "maze:umaze?start=random&max_steps=10"  # short episodes, some starting in the goal cell
    result = run_tdrp("train", env, "-o", run, "--timesteps", "3072", *TINY_PPO, "--json")
    assert result.code == 0, result.stderr
    summary, files = result.json(), RunDir(run)
    curve = np.loadtxt(files.curve, delimiter=",", skiprows=1, ndmin=2)
    full = curve[curve[:, 1] >= 100]  # rows whose 100-episode window is full
    assert len(full) and summary["best_success_rate"] == pytest.approx(full[:, 2].max())
    assert summary["best_at"] == int(full[np.argmax(full[:, 2]), 0])
    assert files.read_best()["timesteps"] == summary["best_at"]
    assert summary["best_policy"] == str(files.best_policy)
    assert PPO.load(files.best_policy).num_timesteps == summary["best_at"]
    assert run_tdrp("evaluate", env, files.best_policy, "--episodes", "2").code == 0


@pytest.mark.parametrize("form", ["potential", "absorbing"])
def test_train_refuses_shaping_made_for_another_discount(shaping_models, tmp_path, form):
    """Potential-based shaping keeps the optimal policy only with the learner's own gamma; the
    absorbing form's charge at a failure is the learner's discounted sum."""
    made_for = tmp_path / f"{form}.pt"
    made = run_tdrp("shape", shaping_models / "enc.pt", shaping_models / "goals.pt", "--form", form, "-o", made_for)
    assert made.code == 0, made.stderr
    result = run_tdrp("train", ENV, "-o", tmp_path / "run", "--reward-model", made_for, "--gamma", "0.95")
    line = result.error_line()
    assert result.code == 2 and f"{form} shaping made for gamma 0.99" in line and "0.95" in line
    assert not (tmp_path / "run").exists()


def test_train_refuses_a_reward_model_of_another_env(shaping_models, tmp_path):
    result = run_tdrp("train", "maze:umaze", "-o", tmp_path / "run", "--reward-model", shaping_models / "reward.pt")
    assert result.code == 2 and "10-d observations" in result.error_line()
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "args,problem",
    [
        (["--timesteps", "0"], "--timesteps must be >= 1"),
        (["--preset", "fast"], "unknown PPO preset"),
        (["--lr", "-1"], "--lr must be > 0"),
        (["--vec-env", "threads"], "--vec-env"),
    ],
)
def test_bad_train_options(tmp_path, args, problem):
    result = run_tdrp("train", "maze:umaze", "-o", tmp_path / "run", *args)
    assert result.code == 2 and problem in result.error_line()
    assert not (tmp_path / "run").exists()


def test_evaluate_errors(tmp_path):
    result = run_tdrp("evaluate", "maze:umaze", tmp_path / "none.zip")
    assert result.code == 2 and "no such policy file" in result.error_line()


def test_curves_plots_runs(tmp_path):
    run = tmp_path / "run"
    assert run_tdrp("train", "maze:umaze", "-o", run, "--timesteps", "256", *TINY_PPO).code == 0
    result = run_tdrp("curves", run, "-o", tmp_path / "c.png", "--title", "t")
    assert result.code == 0, result.stderr
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = run_tdrp("curves", tmp_path, "-o", tmp_path / "d.png")
    assert bad.code == 2 and "no curve.csv" in bad.error_line()


def test_a_policy_gone_nan_is_one_line_and_keeps_the_run(tmp_path):
    run = tmp_path / "run"
    result = run_tdrp("train", ENV, "-o", run, "--timesteps", "4096", *TINY_PPO, "--lr", "1e10")
    assert result.code == 2 and "Traceback" not in result.stderr, result.stderr
    assert result.error_line().startswith(f"tdrp: error: {run}: the policy's weights became non-finite")
    summary = json.loads(RunDir(run).summary.read_text())
    assert summary["diverged_at"] == summary["timesteps"] < 4096 and not summary["interrupted"]
    assert not RunDir(run).policy.exists() and RunDir(run).curve.exists()
