"""train --resume: a run goes on from its checkpoint, after a kill -9 too, and refuses contradictions."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import numpy as np
from conftest import ENV, TINY_PPO, run_tdrp, tdrp_command
from stable_baselines3 import PPO

from tdrp_cli.rl.run_dir import RunDir


def test_resume_after_kill_9(tmp_path):
    run = tmp_path / "run"
    args = ["train", ENV, "-o", str(run), "--timesteps", "20000", "--checkpoint-every", "1024", *TINY_PPO]
    proc = subprocess.Popen([*tdrp_command(), *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    files = RunDir(run)
    while time.time() < deadline and len(list(files.checkpoints.glob("*.zip"))) < 2:
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert not files.policy.exists()
    result = run_tdrp(
        "train", ENV, "-o", run, "--timesteps", "4096", "--checkpoint-every", "1024", *TINY_PPO, "--resume", "--json"
    )
    assert result.code == 0, result.stderr
    assert result.json()["timesteps"] == 4096 and PPO.load(files.policy).num_timesteps == 4096
    curve = np.loadtxt(files.curve, delimiter=",", skiprows=1, ndmin=2)
    assert curve[-1, 0] == 4096 and len(list(run.glob("config.resume-*.json"))) == 1
    # the resumed run goes on from its checkpoint: no row after it kept, counts carried over
    assert (np.diff(curve[:, 0]) > 0).all() and (np.diff(curve[:, 1]) >= 0).all()
    episodes = np.loadtxt(files.episode_log, delimiter=",", skiprows=1, ndmin=2)
    assert curve[-1, 1] == len(episodes) and (np.diff(episodes[:, 0]) >= 0).all()


def test_resume_continues_the_run_as_recorded_and_refuses_contradictions(shaping_models, tmp_path):
    run, reward = tmp_path / "run", shaping_models / "reward.pt"
    first = ["train", ENV, "-o", run, "--reward-model", reward, "--timesteps", "256", *TINY_PPO]
    assert run_tdrp(*first, "--checkpoint-every", "256").code == 0
    refused = {
        "ENV": ("maze:umaze?distractors=3",),
        "--seed": (ENV, "--seed", "7"),
        "--n-steps": (ENV, "--n-steps", "32"),
        "--algo": (ENV, "--algo", "sac"),
        "--preset": (ENV, "--preset", "paper"),
    }
    for flag, given in refused.items():
        result = run_tdrp("train", *given, "-o", run, "--resume")
        assert result.code == 2 and result.error_line().startswith(f"tdrp: error: {flag} "), (flag, result.stderr)
        assert "was started with" in result.error_line()
    other = tmp_path / "other.pt"
    assert (
        run_tdrp("shape", shaping_models / "enc.pt", shaping_models / "goals.pt", "-o", other, "--lambda", "0.5").code
        == 0
    )
    result = run_tdrp("train", ENV, "-o", run, "--resume", "--reward-model", other)
    assert result.code == 2 and "not the reward model the run" in result.error_line()
    moved = tmp_path / "moved.pt"
    moved.write_bytes(reward.read_bytes())  # the same model elsewhere: the run goes on with it
    resumed = run_tdrp("train", ENV, "-o", run, "--resume", "--reward-model", moved, "--timesteps", "384", "--json")
    assert resumed.code == 0, resumed.stderr
    assert resumed.json()["timesteps"] == 384
    record = json.loads(next(run.glob("config.resume-*.json")).read_text())
    assert record["learner"]["num_envs"] == 2 and record["learner"]["n_steps"] == 64  # the run's, not the defaults
    assert record["reward"]["sha256"] == json.loads(RunDir(run).config.read_text())["reward"]["sha256"]
    bare = tmp_path / "bare"
    assert run_tdrp("train", ENV, "-o", bare, "--timesteps", "128", *TINY_PPO).code == 0
    result = run_tdrp("train", ENV, "-o", bare, "--resume", "--reward-model", reward)
    assert result.code == 2 and result.error_line().startswith("tdrp: error: --reward-model ")
