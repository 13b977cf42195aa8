"""`tdrp evaluate`: a policy's success rate, mean raw return and mean length, acting deterministically
(or sampling as training did, `stochastic`); with a reward model, also where its episodes end in
that model's distance (where a policy stalls)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tdrp_cli.envs import make_env
from tdrp_cli.errors import OptionError
from tdrp_cli.reward.interface import check_fits
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.rollout import TrainedPolicy, episode_seed, rollout


@dataclass(frozen=True)
class Evaluation:
    episodes: int
    stochastic: bool
    success_rate: float
    mean_return: float
    mean_length: float
    # with a reward model: its distance to the goal set at each episode's start, end and nearest
    # approach, and the failed episodes' end as a fraction of their start (a stall: well below 1)
    start_distance: float | None = None
    final_distance: float | None = None
    least_distance: float | None = None
    failed_end_fraction: float | None = None


def _distances(reward, records: list) -> dict:
    """Where the episodes went in `reward`'s distance (means over episodes)."""
    trips = [reward.distance(np.vstack([r.obs, r.final_obs[None]])) for r in records]
    failed = [t for t, r in zip(trips, records, strict=True) if not r.success.any()]
    return {
        "start_distance": float(np.mean([t[0] for t in trips])),
        "final_distance": float(np.mean([t[-1] for t in trips])),
        "least_distance": float(np.mean([t.min() for t in trips])),
        "failed_end_fraction": float(np.mean([t[-1] / max(t[0], 1e-9) for t in failed])) if failed else None,
    }


def evaluate_policy(
    env_spec: str,
    policy_path: Path,
    episodes: int = 20,
    seed: int = 10_000,
    on_episode: Callable[[bool], None] | None = None,
    on_start: Callable[[], None] | None = None,
    reward_model: Path | None = None,
    stochastic: bool = False,
) -> Evaluation:
    """Roll out `episodes` episodes; episode i is seeded from (seed, i), as `collect` does.

    `on_start` runs once the env, the policy (and the reward model) are known to be good.
    """
    if episodes < 1:
        raise OptionError(f"--episodes must be >= 1, got {episodes}")
    reward = RewardModel.load(reward_model) if reward_model is not None else None
    env = make_env(env_spec)
    if reward is not None:
        check_fits(reward, env.observation_space.shape[0], env_spec, reward_model)
    policy = TrainedPolicy(policy_path, env, stochastic)
    if on_start is not None:
        on_start()
    records = []
    for i in range(episodes):
        records.append(rollout(env, policy, i, episode_seed(seed, i)))
        if on_episode is not None:
            on_episode(bool(records[-1].success.any()))
    env.close()
    return Evaluation(
        episodes,
        stochastic,
        float(np.mean([r.success.any() for r in records])),
        float(np.mean([r.episode_return for r in records])),
        float(np.mean([r.length for r in records])),
        **(_distances(reward, records) if reward is not None else {}),
    )
