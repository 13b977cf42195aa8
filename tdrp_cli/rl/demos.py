"""Logged episodes in SAC's batches (`train --demos`): every sampled batch draws a fixed share of
its transitions from them, the rest from the policy's own replay buffer.

This is RLPD's symmetric sampling (Ball et al. 2023, half of each batch from the offline data) and
the idea of SACfD/DDPGfD (Vecerik et al. 2017): the critic sees what the demos did, and what it
earned, before the policy stumbles on it. On a task whose success comes after a long stretch of
precise work (Wipe's markers, a nut on its peg) the shaped reward alone leaves the learner to find
that stretch by chance. The demos stay apart from the replay buffer: a full buffer never
overwrites them, the buffer file saved with each checkpoint stays the policy's own, and `--resume`
reads the same demos again from their files (their fingerprints say they are the same).

Demo transitions are shaped exactly as the policy's, at sampling time, with the current reward
model, from their raw rewards as recorded: the data must be of the run's env (family and name;
the options after '?' may differ, as for data read together).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tdrp_cli.errors import DatasetError, OptionError

if TYPE_CHECKING:
    from tdrp_cli.data.reader import Dataset

# RLPD's share of each batch drawn from the offline data
DEFAULT_DEMO_RATIO = 0.5


@dataclass(frozen=True)
class DemoTransitions:
    """The demos' transitions as SAC's replay buffer holds its own: actions in the learner's
    [-1, 1] scale, the real next state (s_T at an episode's end), and how each episode ended."""

    observations: np.ndarray  # (N, obs_dim) float32
    next_observations: np.ndarray  # (N, obs_dim) float32
    actions: np.ndarray  # (N, action_dim) float32, scaled to [-1, 1] as SAC stores its own
    rewards: np.ndarray  # (N,) float32, raw, as recorded
    dones: np.ndarray  # (N,) float32: the episode ended here (terminated or truncated)
    timeouts: np.ndarray  # (N,) float32: ended by a time limit, not by the env
    successes: np.ndarray  # (N,) float32
    episodes: int
    shards: tuple[Path, ...]  # the files they were read from

    def __len__(self) -> int:
        return len(self.rewards)

    def rows(self, index: np.ndarray, names: tuple[str, ...]) -> dict[str, np.ndarray]:
        """These arrays (ShapedReplayBuffer's names, which these fields share) at these rows."""
        return {name: getattr(self, name)[index] for name in names}


def check_demo_ratio(ratio: float) -> None:
    if not 0 < ratio < 1:
        raise OptionError(f"--demo-ratio must be in (0, 1) (a share of each batch), got {ratio}")


def demo_split(batch_size: int, ratio: float) -> int:
    """How many of a batch's transitions come from the demos: at least one, never all."""
    return min(max(round(batch_size * ratio), 1), batch_size - 1) if batch_size > 1 else 0


def demo_transitions(paths: tuple[Path, ...], spec: str, env) -> DemoTransitions:
    """The `--demos` episodes as transitions, checked against the run's env (`env`, made from
    `spec`) before any run file is written: the same env (for a maze, the same layout), the same
    observation and action names, as shards read together must be (`incompatibility`)."""
    from tdrp_cli.collect import CollectConfig, dataset_meta
    from tdrp_cli.data.reader import incompatibility, load_dataset

    data = load_dataset(list(paths))
    here = replace(dataset_meta(CollectConfig(spec, Path()), env, "", "", 0), format_version=data.meta.format_version)
    for path, meta in zip(data.shards, data.metas, strict=True):
        problem = incompatibility(here, "the run's env", meta)
        if problem is not None:
            raise DatasetError(f"{path}: {problem}: demos must be of the run's env")
    return as_transitions(data, env.action_space.low, env.action_space.high)


def as_transitions(data: Dataset, low: np.ndarray, high: np.ndarray) -> DemoTransitions:
    """`data`'s steps as transitions, its actions scaled from the bounds [low, high] to [-1, 1]."""
    last = data.episode_starts + data.episode_lengths - 1  # each episode's last step
    next_obs = np.empty_like(data.obs)
    next_obs[:-1] = data.obs[1:]
    next_obs[last] = data.final_obs
    # as SB3's policy.scale_action: bounds to [-1, 1]; clipped, since a logged action may lie outside them
    span = np.where(high > low, high - low, 1.0)
    actions = np.clip(2.0 * (data.actions - low) / span - 1.0, -1.0, 1.0).astype(np.float32)
    dones = data.terminated | data.truncated
    dones[last] = True  # a logged episode ends at its last step, whatever its flags say
    timeouts = dones & ~data.terminated
    return DemoTransitions(
        observations=data.obs.astype(np.float32),
        next_observations=next_obs.astype(np.float32),
        actions=actions,
        rewards=data.rewards.astype(np.float32),
        dones=dones.astype(np.float32),
        timeouts=timeouts.astype(np.float32),
        successes=data.success.astype(np.float32),
        episodes=data.num_episodes,
        shards=data.shards,
    )
