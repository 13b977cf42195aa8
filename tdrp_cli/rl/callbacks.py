"""Callbacks of `tdrp train`: episode statistics (success, raw and shaped return) to the SB3
logger, the learning-curve CSV and the progress bar."""

from __future__ import annotations

import csv
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from tdrp_cli.artifacts import atomic_output
from tdrp_cli.rl.run_dir import CURVE_FIELDS, RunDir


@dataclass(frozen=True)
class TrainProgress:
    timesteps: int
    total: int
    episodes: int
    success_rate: float  # over the last 100 episodes
    raw_return: float
    shaped_return: float


class EpisodeStats(BaseCallback):
    """Reads `infos[i]["tdrp_episode"]` (from `ShapedReward`) and reports at each rollout's end."""

    def __init__(
        self,
        curve_path: Path,
        total: int,
        on_progress: Callable[[TrainProgress], None] | None = None,
        window: int = 100,
    ):
        super().__init__()
        self.curve_path = curve_path
        self.total = total
        self.on_progress = on_progress
        self.recent: deque[dict] = deque(maxlen=window)
        self.episodes = 0

    def _on_training_start(self) -> None:
        if not self.curve_path.exists():
            with open(self.curve_path, "w", newline="") as stream:
                csv.writer(stream).writerow(CURVE_FIELDS)

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            episode = info.get("tdrp_episode")
            if episode is not None:
                self.recent.append(episode)
                self.episodes += 1
        return True

    def summary(self) -> dict[str, float]:
        if not self.recent:
            return {"success_rate": 0.0, "raw_return": 0.0, "shaped_return": 0.0, "length": 0.0}
        return {
            key: float(np.mean([e[field] for e in self.recent]))
            for key, field in (
                ("success_rate", "success"),
                ("raw_return", "raw_return"),
                ("shaped_return", "shaped_return"),
                ("length", "length"),
            )
        }

    def _on_rollout_end(self) -> None:
        stats = self.summary()
        for key, value in stats.items():
            self.logger.record(f"tdrp/{key}", value)
        with open(self.curve_path, "a", newline="") as stream:
            csv.writer(stream).writerow([self.num_timesteps, self.episodes, *(stats[k] for k in CURVE_FIELDS[2:])])
        if self.on_progress is not None:
            self.on_progress(
                TrainProgress(
                    self.num_timesteps,
                    self.total,
                    self.episodes,
                    stats["success_rate"],
                    stats["raw_return"],
                    stats["shaped_return"],
                )
            )


class BestPolicy(BaseCallback):
    """Keeps the policy of the best training success rate so far as `best.zip` (with `best.json`).

    PPO can unlearn: on maze:detour a policy at 100% success fell to 0% within 100k steps under a
    fixed reward, so the final policy is not always the one worth keeping. Judged on the last
    `stats.recent` episodes (the stochastic policy, as in curve.csv), once the window is full.
    """

    def __init__(self, stats: EpisodeStats, run: RunDir):
        super().__init__()
        self.stats, self.run = stats, run
        self.best = run.read_best()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        recent = self.stats.recent
        if len(recent) < (recent.maxlen or 0):
            return
        rate = self.stats.summary()["success_rate"]
        if rate > self.best["success_rate"]:
            self.best = {"success_rate": rate, "timesteps": int(self.num_timesteps)}
            save_atomically(self.model, self.run.best_policy)
            self.run.write_json(self.run.best_record, self.best)


def save_atomically(model, path: Path) -> None:
    """SB3 zip written to a temporary name, then renamed: a kill never leaves half a checkpoint."""
    with atomic_output(path) as tmp:
        model.save(tmp)  # SB3 keeps a given suffix


class Checkpoints(BaseCallback):
    """Every `every` env steps, a checkpoint of the run (RunDir.checkpoint), written atomically."""

    def __init__(self, run: RunDir, every: int):
        super().__init__()
        self.run = run
        self.every = every
        self._next = every

    def _on_training_start(self) -> None:
        self.run.checkpoints.mkdir(parents=True, exist_ok=True)
        self._next = (self.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            save_atomically(self.model, self.run.checkpoint(self.num_timesteps))
            self._next += self.every
        return True
