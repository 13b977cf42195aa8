"""Ctrl-C (once, twice, to the whole process group) and SIGTERM during collect, fit-encoder and
train: what the README promises is there afterwards, and the exit code says which signal."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest
from conftest import ENV, TINY_PPO, TINY_SAC, run_tdrp, tdrp_command
from stable_baselines3 import PPO, SAC

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.rl.run_dir import RunDir

FOREVER = ["--timesteps", "10000000", "--checkpoint-every", "10000000"]  # only a signal writes a checkpoint


def start(*args) -> subprocess.Popen:
    """The command in its own process group, as a shell runs a foreground job."""
    return subprocess.Popen(
        [*tdrp_command(), *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        env={**os.environ, "COLUMNS": "200"},
    )


def wait_until(ready, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if ready():
            return
        if proc.poll() is not None:
            raise AssertionError(f"ended early ({proc.returncode}): {proc.stderr.read()}")
        time.sleep(0.05)
    proc.kill()
    raise AssertionError("never got ready")


def learning(run) -> callable:
    """True once the run has written rows of its learning curve."""
    curve = RunDir(run).curve
    return lambda: curve.exists() and len(curve.read_text().splitlines()) > 1


def leftovers(directory) -> list[str]:
    return [p.name for p in directory.rglob("*") if ".tmp" in p.name or p.name.endswith(".active")]


def interrupted_run(run, proc, *signals, group: bool = False, gap: float = 0.0) -> dict:
    """Send `signals` once the run learns; its --json summary."""
    wait_until(learning(run), proc)
    for signum in signals:
        os.killpg(proc.pid, signum) if group else proc.send_signal(signum)
        time.sleep(gap)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signals[0], stderr
    assert "Traceback" not in stderr, stderr
    return json.loads(stdout)


@pytest.mark.parametrize(
    ("signals", "group", "vec_env"),
    [
        ((signal.SIGINT,), False, "dummy"),
        ((signal.SIGINT, signal.SIGINT), False, "dummy"),  # Ctrl-C twice in quick succession
        ((signal.SIGTERM,), False, "dummy"),
        ((signal.SIGINT,), True, "subproc"),  # the terminal's Ctrl-C reaches the env workers too
    ],
    ids=["sigint", "sigint-twice", "sigterm", "sigint-group-subproc"],
)
def test_train_interrupted_keeps_a_checkpoint_and_resumes(tmp_path, signals, group, vec_env):
    run = tmp_path / "run"
    proc = start("train", ENV, "-o", run, *FOREVER, "--vec-env", vec_env, *TINY_PPO, "--json")
    summary = interrupted_run(run, proc, *signals, group=group, gap=0.01)
    files = RunDir(run)
    steps = summary["timesteps"]
    assert summary["interrupted"] and summary["stopped_by"] == signal.Signals(signals[0]).name
    assert summary["checkpoint"] == str(files.checkpoint(steps)) and files.latest_checkpoint() == files.checkpoint(
        steps
    )
    assert PPO.load(files.checkpoint(steps)).num_timesteps == steps
    assert json.loads(files.summary.read_text())["interrupted"] and not files.policy.exists()
    assert leftovers(run) == []
    resumed = run_tdrp("train", ENV, "-o", run, "--resume", "--timesteps", steps + 128, "--json")
    assert resumed.code == 0, resumed.stderr
    assert resumed.json()["timesteps"] == steps + 128 and PPO.load(files.policy).num_timesteps == steps + 128


def test_sac_sigterm_keeps_its_replay_buffer(tmp_path):
    run = tmp_path / "run"
    proc = start("train", ENV, "-o", run, *FOREVER, *TINY_SAC, "--json")
    summary = interrupted_run(run, proc, signal.SIGTERM, signal.SIGTERM, gap=0.01)
    files = RunDir(run, "sac")
    steps = summary["timesteps"]
    assert SAC.load(files.checkpoint(steps)).num_timesteps == steps and files.replay(steps).is_file()
    assert leftovers(run) == []


@pytest.mark.parametrize(
    "signals", [(signal.SIGTERM,), (signal.SIGINT, signal.SIGINT)], ids=["sigterm", "sigint-twice"]
)
def test_collect_stopped_finishes_the_file(tmp_path, signals):
    out = tmp_path / "s.mcap"
    proc = start("collect", "maze:large?start=random", "--policy", "expert", "--episodes", "100000", "-o", out)
    active = out.with_name("s.mcap.active")
    wait_until(lambda: active.exists() and active.stat().st_size > 50_000, proc)
    for signum in signals:
        proc.send_signal(signum)  # twice: in quick succession, as a user's double Ctrl-C
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signals[0], stderr
    assert stdout.startswith("interrupted: recorded") and not active.exists()
    assert load_dataset(out).num_episodes >= 1


@pytest.mark.parametrize(
    "signals", [(signal.SIGTERM,), (signal.SIGINT, signal.SIGINT)], ids=["sigterm", "sigint-twice"]
)
def test_fit_encoder_stopped_writes_nothing(tmp_path, tiny_dataset, signals):
    out = tmp_path / "enc.pt"
    proc = start("fit-encoder", tiny_dataset, "-o", out, "--epochs", "100000", "--method", "tdrp")
    time.sleep(3)  # the fit is running: its imports and the data load take about two seconds
    for signum in signals:
        proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signals[0], stderr
    assert stderr.strip().splitlines()[-1] == "tdrp: error: interrupted" and "Traceback" not in stderr
    assert list(tmp_path.iterdir()) == []


def test_a_double_ctrl_c_at_any_moment_of_start_up_is_one_line_and_130(tmp_path, tiny_dataset):
    """While the command line loads, then while the command imports torch (its first two seconds
    or so): a stop there once cut torch's import in half (a traceback, exit 1), or left CPython to
    end the process by SIGINT itself after the line was printed (-2). Interpreter start-up itself,
    before any tdrp code runs (tens of milliseconds), is the one moment left out."""
    out = tmp_path / "enc.pt"
    for delay in (0.3, 0.8, 1.3, 1.8, 2.3):
        proc = start("fit-encoder", tiny_dataset, "-o", out, "--epochs", "100000", "--method", "tdrp")
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 130, (delay, stderr)
        # the one line last (the progress bar may have started) and nothing else: no traceback
        assert stderr.strip().splitlines()[-1] == "tdrp: error: interrupted", (delay, stderr)
        assert "Traceback" not in stderr and stderr.count("tdrp: error") == 1, (delay, stderr)
    assert list(tmp_path.iterdir()) == []
