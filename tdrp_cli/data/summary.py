"""What `tdrp info` reports about a dataset, computed while streaming (memory: one chunk)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from tdrp_cli.data.reader import EpisodeSummary, ShardDecoder, resolve_paths


@dataclass(frozen=True)
class DatasetSummary:
    shards: int
    episodes: int
    steps: int
    successes: int
    mean_length: float
    mean_return: float
    obs_dim: int
    action_dim: int
    env_specs: list[str]
    policies: list[str]
    dataset_ids: list[str]
    format_version: int
    bytes: int
    maze_ratios: list[float]  # shortest path / straight line, start to goal, of each distinct maze layout

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes if self.episodes else 0.0

    def to_dict(self) -> dict:
        return {**asdict(self), "success_rate": self.success_rate}


def summarize(paths: Sequence[str | Path]) -> DatasetSummary:
    shards = resolve_paths(paths)
    lengths: list[int] = []
    returns: list[float] = []
    successes = 0
    metas = []
    for path in shards:
        decoder = ShardDecoder(path)
        for item in decoder.items():
            if isinstance(item, EpisodeSummary):
                lengths.append(item.length)
                returns.append(item.episode_return)
                successes += item.success
        metas.append(decoder.meta)

    def distinct(values) -> list:
        return list(dict.fromkeys(values))

    layouts = {tuple(m.maze_rows): m.maze_ratio for m in metas if m.maze_rows and m.maze_ratio is not None}
    return DatasetSummary(
        shards=len(shards),
        episodes=len(lengths),
        steps=int(sum(lengths)),
        successes=int(successes),
        mean_length=float(np.mean(lengths)) if lengths else 0.0,
        mean_return=float(np.mean(returns)) if returns else 0.0,
        obs_dim=metas[0].obs_dim,
        action_dim=metas[0].action_dim,
        env_specs=distinct(m.env_spec for m in metas),
        policies=distinct(m.policy for m in metas),
        dataset_ids=distinct(m.dataset_id for m in metas),
        format_version=metas[0].format_version,
        bytes=sum(p.stat().st_size for p in shards),
        maze_ratios=list(layouts.values()),
    )
