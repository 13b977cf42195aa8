"""The run directory of `tdrp train`: every file name in it, in one place.

`train` writes it, `curves`, `evaluate`, the benchmarks and the tests read it; nothing else spells
a name. Written files go through tdrp_cli.artifacts (temporary name, then rename).
"""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tdrp_cli.artifacts import write_text_atomically
from tdrp_cli.errors import OptionError
from tdrp_cli.policy_file import bipars_weight_file
from tdrp_cli.rl.presets import OFF_POLICY

_CHECKPOINT = re.compile(r"^([a-z]+)_(\d+)_steps\.zip$")  # <algo>_<env steps>_steps.zip
CURVE_FIELDS = ["timesteps", "episodes", "success_rate", "raw_return", "shaped_return", "length"]
EPISODE_FIELDS = ["timesteps", "raw_return", "shaped_return", "length", "success"]


def read_curve(path: Path) -> dict[str, np.ndarray]:
    """A learning curve (curve.csv) as columns."""
    with open(path, newline="") as stream:
        rows = list(csv.DictReader(stream))
    return {key: np.array([float(r[key]) for r in rows]) for key in CURVE_FIELDS}


@dataclass(frozen=True)
class RunDir:
    path: Path
    algo: str = "ppo"  # the learner, which names the checkpoints

    REPLAY_SUFFIX = ".replay.npz"

    # what a run leaves behind
    @property
    def config(self) -> Path:
        """The resolved configuration of the run's first start."""
        return self.path / "config.json"

    def resume_config(self, stamp: str) -> Path:
        """The configuration of a later `--resume` (the first start's config.json is kept)."""
        return self.path / f"config.resume-{stamp.replace(':', '')}.json"

    @property
    def command(self) -> Path:
        return self.path / "command.txt"

    @property
    def versions(self) -> Path:
        return self.path / "versions.json"

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    def checkpoint(self, timesteps: int) -> Path:
        return self.checkpoints / f"{self.algo}_{timesteps}_steps.zip"

    def replay(self, timesteps: int) -> Path:
        """An off-policy checkpoint's replay buffer, as plain arrays (rl/replay.py)."""
        return self.checkpoints / f"{self.algo}_{timesteps}_steps{self.REPLAY_SUFFIX}"

    @property
    def policy(self) -> Path:
        """The final policy (plain `PPO.load` reads it)."""
        return self.path / "policy.zip"

    @property
    def best_policy(self) -> Path:
        """The policy of the best training success rate over a full window."""
        return self.path / "best.zip"

    @property
    def best_record(self) -> Path:
        return self.path / "best.json"

    @property
    def curve(self) -> Path:
        """Success rate, raw and shaped return per rollout (tdrp's own learning curve)."""
        return self.path / "curve.csv"

    @property
    def episode_log(self) -> Path:
        """Every finished episode: the env step it ended at, raw and shaped return, length, success."""
        return self.path / "episodes.csv"

    @property
    def progress(self) -> Path:
        """SB3's own log (its csv writer)."""
        return self.path / "progress.csv"

    def progress_before(self, timesteps: int) -> Path:
        """Where a resumed run keeps the progress.csv rows of before (SB3 rewrites the file)."""
        return self.path / f"progress.before-{timesteps}.csv"

    @property
    def summary(self) -> Path:
        return self.path / "summary.json"

    def bipars_state(self, timesteps: int) -> Path:
        """A `--shaping bipars` checkpoint's upper level (z_phi, V_true, their optimisers), as tensors."""
        return bipars_weight_file(self.checkpoint(timesteps))

    @property
    def bipars(self) -> Path:
        """The upper level a `--shaping bipars` run ended with (its policy.zip and best.zip's)."""
        return bipars_weight_file(self.policy)

    @property
    def online_reward(self) -> Path:
        """The reward model an online run ended with (`--reward-model` can reuse it)."""
        return self.path / "reward-online.pt"

    # questions about it
    def is_run(self) -> bool:
        return self.config.is_file()

    def is_finished(self) -> bool:
        """A run that wrote its summary and was not interrupted."""
        return self.summary.is_file() and not json.loads(self.summary.read_text()).get("interrupted", False)

    @staticmethod
    def checkpoint_steps(path: Path) -> int | None:
        """The env steps a checkpoint was written at, from its name; None for another file."""
        m = _CHECKPOINT.match(path.name)
        return int(m.group(2)) if m else None

    def latest_checkpoint(self) -> Path | None:
        """The newest complete checkpoint of this run's learner (off-policy: with its replay buffer)."""
        found, buffered = [], self.algo in OFF_POLICY
        for p in self.checkpoints.glob(f"{self.algo}_*_steps.zip"):
            m = _CHECKPOINT.match(p.name)
            if m and m.group(1) == self.algo and (not buffered or self.replay(int(m.group(2))).is_file()):
                found.append((int(m.group(2)), p))
        return max(found)[1] if found else None

    def require_curve(self) -> Path:
        if not self.curve.is_file():
            raise OptionError(f"{self.path}: not a run directory of tdrp train (no {self.curve.name})")
        return self.curve

    def read_curve(self) -> dict[str, np.ndarray]:
        return read_curve(self.require_curve())

    def read_best(self) -> dict:
        """The best training success rate a run kept a policy for, and when (0.0 and None: none yet)."""
        if self.best_record.exists():
            return json.loads(self.best_record.read_text())
        return {"success_rate": 0.0, "timesteps": None}

    def write_json(self, path: Path, record: dict) -> None:
        write_text_atomically(path, json.dumps(record, indent=2) + "\n")
