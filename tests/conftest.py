"""Shared fixtures: the real `tdrp` command, run as a user runs it, on tiny real data."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

if "PYTEST_XDIST_WORKER" in os.environ:  # `make test`'s workers fill the cores already: one thread each,
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # or torch's spinning threads fight (a test 32 s -> 242 s)

from forked import run_forked  # noqa: E402 - after the thread count, which the fork server inherits

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "datasets" / "maze-medium-expert.mcap"
ENV = "maze:umaze?distractors=2"  # the tiny dataset's env, with its fixed start
# learners small enough for a test to train in seconds
TINY_PPO = ["--num-envs", "2", "--n-steps", "64", "--batch-size", "64", "--n-epochs", "2", "--net-arch", "32,32"]
TINY_SAC = ["--algo", "sac", "--learning-starts", "100", "--batch-size", "32", "--buffer-size", "5000"]
TINY_SAC += ["--net-arch", "32,32"]


@dataclass
class Result:
    code: int
    stdout: str
    stderr: str

    def json(self):
        return json.loads(self.stdout)

    def error_line(self) -> str:
        lines = [line for line in self.stderr.splitlines() if line.strip()]
        assert len(lines) == 1, f"expected one line on stderr, got: {self.stderr!r}"
        assert "Traceback" not in self.stderr
        return lines[0]


def tdrp_command() -> list[str]:
    return [sys.executable, "-m", "tdrp_cli"]


def run_tdrp(*args: str, env: dict | None = None, timeout: float = 300) -> Result:
    full_env = {**os.environ, "COLUMNS": "200", **(env or {})}
    full_env.pop("TDRP_DEBUG", None) if env is None or "TDRP_DEBUG" not in env else None
    if os.environ.get("TDRP_TEST_SUBPROCESS") != "1":
        return Result(*run_forked([*map(str, args)], full_env, timeout))
    proc = subprocess.run(
        [*tdrp_command(), *map(str, args)], capture_output=True, text=True, env=full_env, timeout=timeout
    )
    return Result(proc.returncode, proc.stdout, proc.stderr)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """Six expert episodes on umaze with two distractor dims, recorded by the real command."""
    out = tmp_path_factory.mktemp("data") / "tiny.mcap"
    result = run_tdrp(
        "collect",
        "maze:umaze?start=random&distractors=2",
        "--policy",
        "expert",
        "--episodes",
        "6",
        "--seed",
        "3",
        "-o",
        out,
    )
    assert result.code == 0, result.stderr
    return out


@pytest.fixture(scope="session")
def tiny_models(tiny_dataset, tmp_path_factory) -> Path:
    """A small encoder, its goal set and reward model from `tiny_dataset`, made by the real
    commands: enc.pt, goals.pt and reward.pt in the returned directory."""
    out = tmp_path_factory.mktemp("models")
    fit = ["fit-encoder", tiny_dataset, "-o", out / "enc.pt", "--epochs", "2", "--hidden", "32", "--dim", "8"]
    assert run_tdrp(*fit).code == 0
    assert run_tdrp("goals", out / "enc.pt", tiny_dataset, "-o", out / "goals.pt", "--clusters", "3").code == 0
    assert run_tdrp("shape", out / "enc.pt", out / "goals.pt", "-o", out / "reward.pt").code == 0
    return out


@pytest.fixture(scope="session")
def shaping_models(tmp_path_factory, tiny_dataset):
    """enc.pt, goals.pt (4 centres) and reward.pt from the tiny dataset, made by the real commands with
    --step 10: the reward model the train, resume, online and shape tests share."""
    out = tmp_path_factory.mktemp("models")
    assert (
        run_tdrp(
            "fit-encoder",
            tiny_dataset,
            "-o",
            out / "enc.pt",
            "--step",
            "10",
            "--epochs",
            "2",
            "--hidden",
            "32",
            "--dim",
            "8",
        ).code
        == 0
    )
    result = run_tdrp("goals", out / "enc.pt", tiny_dataset, "-o", out / "goals.pt", "--clusters", "4", "--json")
    assert result.code == 0, result.stderr
    assert result.json()["centres"] == 4 and result.json()["states"] == 6
    result = run_tdrp("shape", out / "enc.pt", out / "goals.pt", "-o", out / "reward.pt", "--json")
    assert result.code == 0, result.stderr
    return out
