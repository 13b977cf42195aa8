"""`tdrp evaluate`: a policy's success rate, mean raw return and mean length, acting deterministically."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tdrp_cli.envs import make_env
from tdrp_cli.errors import OptionError
from tdrp_cli.rollout import TrainedPolicy, episode_seed, rollout


@dataclass(frozen=True)
class Evaluation:
    episodes: int
    success_rate: float
    mean_return: float
    mean_length: float


def evaluate_policy(
    env_spec: str,
    policy_path: Path,
    episodes: int = 20,
    seed: int = 10_000,
    on_episode: Callable[[bool], None] | None = None,
    on_start: Callable[[], None] | None = None,
) -> Evaluation:
    """Roll out `episodes` episodes; episode i is seeded from (seed, i), as `collect` does.

    `on_start` runs once the env and the policy are known to be good.
    """
    if episodes < 1:
        raise OptionError(f"--episodes must be >= 1, got {episodes}")
    env = make_env(env_spec)
    policy = TrainedPolicy(policy_path, env)
    if on_start is not None:
        on_start()
    success, returns, lengths = [], [], []
    for i in range(episodes):
        record = rollout(env, policy, i, episode_seed(seed, i))
        success.append(bool(record.success.any()))
        returns.append(record.episode_return)
        lengths.append(record.length)
        if on_episode is not None:
            on_episode(success[-1])
    env.close()
    return Evaluation(episodes, float(np.mean(success)), float(np.mean(returns)), float(np.mean(lengths)))
