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

FORMS = ("paper", "potential", "absorbing")
DISCOUNTED_FORMS = ("potential", "absorbing")  # forms whose formula holds only for the learner's gamma


def check_shaping_options(lam: float | None, form: str, gamma: float) -> None:
    """`--lambda` (None: from a preset), `--form` and `--gamma` of a reward model, before any file
    is read (`shape` checks them first; `RewardModel.from_goals` again)."""
    if lam is not None and not (isinstance(lam, (int, float)) and math.isfinite(lam) and lam >= 0):
        raise OptionError(f"--lambda must be >= 0 and finite, got {lam}")
    if form not in FORMS:
        raise OptionError(f"--form {form!r}: expected one of {', '.join(FORMS)}")
    if not (isinstance(gamma, (int, float)) and math.isfinite(gamma) and 0 < gamma <= 1):
        raise OptionError(f"--gamma must be in (0, 1], got {gamma}")
    if form == "absorbing" and gamma >= 1:
        raise OptionError("--form absorbing charges a failure lambda * d / (1 - gamma): --gamma must be < 1")


def failure_ends(dones: np.ndarray, timeouts: np.ndarray, successes: np.ndarray) -> np.ndarray:
    """Transitions that end their episode at a failure: ended by the env, not by the time limit,
    without a success (robosuite's Wipe at a broken contact rule; CartPole's pole falling)."""
    return np.asarray(dones, bool) & ~np.asarray(timeouts, bool) & ~np.asarray(successes, bool)


def shaped_rewards(
    form: str,
    lam: float,
    gamma: float,
    rewards: np.ndarray,
    distance_before: np.ndarray,
    distance_after: np.ndarray,
    failed: np.ndarray | None = None,
) -> np.ndarray:
    """`paper`: r - lambda * d(s'); `potential`: r + gamma * Phi(s') - Phi(s), Phi = -lambda * d
    (Ng et al. 1999: leaves the optimal policy unchanged only for the learner's own gamma);
    `absorbing`: the paper's, where a transition that ends its episode at a failure (`failed`,
    `failure_ends`) pays r - lambda * d(s') / (1 - gamma): its end state absorbing, charged its
    distance at every step for ever (Kostrikov et al. 2019's absorbing states), so that ending an
    episode is never cheaper than staying where it ended. A success ends at the goal, charged nothing
    after it."""
    if form == "potential":
        return rewards - lam * (gamma * distance_after - distance_before)
    shaped = rewards - lam * distance_after
    if form == "absorbing" and failed is not None:
        shaped = np.where(failed, rewards - lam * distance_after / (1.0 - gamma), shaped)
    return shaped


class FormulaShaping:
    """`shape` for a reward whose formula is `shaped_rewards` in its own form, lambda and gamma
    (the reward model, the true distance, BiPaRS's raw distance): written once for all of them."""

    form: str
    lam: float
    gamma: float

    def shape(
        self,
        rewards: np.ndarray,
        distance_before: np.ndarray,
        distance_after: np.ndarray,
        failed: np.ndarray | None = None,
    ) -> np.ndarray:
        """Shaped rewards from the raw ones, the distances of s (before) and s' (after), and which
        transitions end their episode at a failure (`failure_ends`; None: none)."""
        return shaped_rewards(self.form, self.lam, self.gamma, rewards, distance_before, distance_after, failed)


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
    form: str  # FORMS
    gamma: float  # the discount the potential and absorbing forms assume

    def distance(self, obs: np.ndarray) -> np.ndarray:
        """(N,) distance to the goal of a (N, obs_dim) batch."""
        ...

    def shape(
        self,
        rewards: np.ndarray,
        distance_before: np.ndarray,
        distance_after: np.ndarray,
        failed: np.ndarray | None = None,
    ) -> np.ndarray:
        """Shaped rewards from the raw ones, the distances of s (before) and s' (after), and which
        transitions end their episode at a failure (`failure_ends`; None: none)."""
        ...

    def describe(self) -> dict:
        """What a run's config.json records about this reward."""
        ...


def check_discount(reward: Reward, learner_gamma: float, where: str) -> None:
    """Potential-based shaping keeps the optimal policy only with the learner's discount, and the
    absorbing form's charge is the learner's discounted sum: refuse a mismatch instead of losing
    either silently."""
    if reward.form in DISCOUNTED_FORMS and abs(reward.gamma - learner_gamma) > 1e-12:
        raise OptionError(
            f"{where}: {reward.form} shaping made for gamma {reward.gamma:g}, "
            f"the learner's gamma is {learner_gamma:g}; "
            f"remake it with `tdrp shape --gamma {learner_gamma:g}` or train with --gamma {reward.gamma:g}"
        )
