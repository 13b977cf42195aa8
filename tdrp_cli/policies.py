"""The PPO policy behind `--squash`: SB3's actor-critic with the Gaussian's mean held in reach.

A squashed policy acts with tanh(u), u ~ N(mean, std). Nothing in SB3's PPO stops the mean from
drifting far past tanh's saturation (measured on generated mazes: 60-90% of a rollout's actions at
|a| = 1 in float32). There the action no longer changes with the mean, but the log-probability of
the stored action, recovered as atanh of a clamped 1, does, by up to 94 nats within one update
(measured): PPO's ratio exp(log p - log p_old) overflows float32 and the weights become NaN (three
of fourteen squashed bench runs, all with the learned reward, at 211k-272k steps). SB3's own SAC
avoids this by clipping the mean to [-2, 2] when it uses gSDE (its `clip_mean`); this policy does
the same for PPO.
"""

from __future__ import annotations

import torch as th
from stable_baselines3.common.distributions import Distribution, StateDependentNoiseDistribution
from stable_baselines3.common.policies import ActorCriticPolicy


class ClippedMeanPolicy(ActorCriticPolicy):
    """ActorCriticPolicy with gSDE whose Gaussian mean is clipped to [-clip_mean, clip_mean].

    The clip is a function, not a layer, so the weights are ActorCriticPolicy's, name for name: a
    policy of one loads into the other (`--init-policy`), and only the acting differs."""

    def __init__(self, *args, clip_mean: float = 2.0, **kwargs) -> None:
        self.clip_mean = float(clip_mean)
        super().__init__(*args, **kwargs)
        if not isinstance(self.action_dist, StateDependentNoiseDistribution):
            raise ValueError("ClippedMeanPolicy needs use_sde=True (the squashed Gaussian)")

    def _get_constructor_parameters(self) -> dict:
        return {**super()._get_constructor_parameters(), "clip_mean": self.clip_mean}

    def _get_action_dist_from_latent(self, latent_pi: th.Tensor) -> Distribution:
        mean_actions = th.clamp(self.action_net(latent_pi), -self.clip_mean, self.clip_mean)
        return self.action_dist.proba_distribution(mean_actions, self.log_std, latent_pi)
