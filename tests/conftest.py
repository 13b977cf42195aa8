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

from forked import MODULE, run_forked  # noqa: E402 - after the thread count, which the fork server inherits

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # the benchmarks' package: `python -m pytest` from the root finds it, bare `pytest` not
    sys.path.insert(0, str(ROOT))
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
    return [sys.executable, "-m", MODULE]


def run_tdrp(*args: str, env: dict | None = None, timeout: float = 300) -> Result:
    full_env = {**os.environ, "COLUMNS": "200", **(env or {})}
    full_env.pop("TDRP_DEBUG", None) if env is None or "TDRP_DEBUG" not in env else None
    args = [*map(str, args)]
    if os.environ.get("TDRP_TEST_SUBPROCESS") != "1":
        return Result(*run_forked(args, full_env, timeout))
    proc = subprocess.run([*tdrp_command(), *args], capture_output=True, text=True, env=full_env, timeout=timeout)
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


def _reward_models(out: Path, dataset: Path, clusters: int, *fit_options: str) -> dict:
    """enc.pt, goals.pt and reward.pt in `out`, by the real commands; the `goals --json` summary."""
    fit = ["fit-encoder", dataset, "-o", out / "enc.pt", "--epochs", "2", "--hidden", "32", "--dim", "8"]
    result = run_tdrp(*fit, *fit_options)
    assert result.code == 0, result.stderr
    goals = run_tdrp("goals", out / "enc.pt", dataset, "-o", out / "goals.pt", "--clusters", str(clusters), "--json")
    assert goals.code == 0, goals.stderr
    result = run_tdrp("shape", out / "enc.pt", out / "goals.pt", "-o", out / "reward.pt")
    assert result.code == 0, result.stderr
    return goals.json()


@pytest.fixture(scope="session")
def tiny_models(tiny_dataset, tmp_path_factory) -> Path:
    """A small encoder, its goal set (3 centres) and reward model from `tiny_dataset`:
    enc.pt, goals.pt and reward.pt in the returned directory."""
    out = tmp_path_factory.mktemp("models")
    _reward_models(out, tiny_dataset, 3)
    return out


@pytest.fixture(scope="session")
def shaping_models(tmp_path_factory, tiny_dataset):
    """As tiny_models, with 4 centres and --step 10: the reward model the train, resume, online and
    shape tests share."""
    out = tmp_path_factory.mktemp("models")
    goals = _reward_models(out, tiny_dataset, 4, "--step", "10")
    assert goals["centres"] == 4 and goals["states"] == 6
    return out
