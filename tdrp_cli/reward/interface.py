"""What `train` shapes with: any reward built on a distance to the goal.

Two implementations: `RewardModel` (an encoder and its goal centres, from a file) and the maze's
true shortest-path distance (`tdrp_cli.eval.true_distance`, a ceiling for benchmarks). The
shaping formula itself is `shaped_rewards`, here once for both.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

from tdrp_cli.errors import OptionError

FORMS = ("paper", "potential")


def check_shaping_options(lam: float | None, form: str, gamma: float) -> None:
    """`--lambda` (None: from a preset), `--form` and `--gamma` of a reward model, before any file
    is read (`shape` checks them first; `RewardModel.from_goals` again)."""
    if lam is not None and not (isinstance(lam, (int, float)) and math.isfinite(lam) and lam >= 0):
        raise OptionError(f"--lambda must be >= 0 and finite, got {lam}")
    if form not in FORMS:
        raise OptionError(f"--form {form!r}: expected one of {', '.join(FORMS)}")
    if not (isinstance(gamma, (int, float)) and math.isfinite(gamma) and 0 < gamma <= 1):
        raise OptionError(f"--gamma must be in (0, 1], got {gamma}")


def shaped_rewards(
    form: str, lam: float, gamma: float, rewards: np.ndarray, distance_before: np.ndarray, distance_after: np.ndarray
) -> np.ndarray:
    """`paper`: r - lambda * d(s'); `potential`: r + gamma * Phi(s') - Phi(s), Phi = -lambda * d
    (Ng et al. 1999: leaves the optimal policy unchanged only for the learner's own gamma)."""
    if form == "paper":
        return rewards - lam * distance_after
    return rewards - lam * (gamma * distance_after - distance_before)


def check_fits(reward, obs_dim: int, env_spec: str, where: object) -> None:
    """The reward takes the env's observations: the same width (`where` names the reward's file)."""
    if reward.obs_dim != obs_dim:
        raise OptionError(
            f"{where}: the reward model takes {reward.obs_dim}-d observations (made on "
            f"{reward.env_spec}), {env_spec} gives {obs_dim}-d ones"
        )


@runtime_checkable
class Reward(Protocol):
    """A batched shaped reward: distances of states, then the formula on raw rewards."""

    obs_dim: int
    env_spec: str
    form: str  # paper | potential
    gamma: float  # the discount the potential form assumes

    def distance(self, obs: np.ndarray) -> np.ndarray:
        """(N,) distance to the goal of a (N, obs_dim) batch."""
        ...

    def shape(self, rewards: np.ndarray, distance_before: np.ndarray, distance_after: np.ndarray) -> np.ndarray:
        """Shaped rewards from the raw ones and the distances of s (before) and s' (after)."""
        ...

    def describe(self) -> dict:
        """What a run's config.json records about this reward."""
        ...


def check_discount(reward: Reward, learner_gamma: float, where: str) -> None:
    """Potential-based shaping keeps the optimal policy only with the learner's discount: refuse a
    mismatch instead of losing the guarantee silently."""
    if reward.form == "potential" and abs(reward.gamma - learner_gamma) > 1e-12:
        raise OptionError(
            f"{where}: potential shaping made for gamma {reward.gamma:g}, the learner's gamma is {learner_gamma:g}; "
            f"remake it with `tdrp shape --gamma {learner_gamma:g}` or train with --gamma {reward.gamma:g}"
        )
