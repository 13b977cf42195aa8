"""tdrp's own SB3 policies: PPO's behind `--squash` (the Gaussian's mean held in reach) and SAC's
behind `--critic-layer-norm` (LayerNorm in the Q networks).

A squashed policy acts with tanh(u), u ~ N(mean, std). Nothing in SB3's PPO stops the mean from
drifting far past tanh's saturation (measured on generated mazes: 60-90% of a rollout's actions at
|a| = 1 in float32). There the action no longer changes with the mean, but the log-probability of
the stored action, recovered as atanh of a clamped 1, does, by up to 94 nats within one update
(measured): PPO's ratio exp(log p - log p_old) overflows float32 and the weights become NaN (three
of fourteen squashed bench runs, all with the learned reward, at 211k-272k steps). SB3's own SAC
avoids this by clipping the mean to [-2, 2] when it uses gSDE (its `clip_mean`); this policy does
the same for PPO.

It also holds BiPaRS's shaping weight z_phi (`ShapingWeight`, rl/bipars.py trains it): a BiPaRS
policy observes (s, z_phi(s)), so whoever runs one (rollout.py) must evaluate z_phi too, from the
weight file that belongs to the policy (`policy_file.bipars_weight_file`).

SAC trained with demonstrations in its batches (`--demos`) fits Q on actions the policy itself never
takes; an unnormalised critic can extrapolate them without bound. RLPD (Ball et al. 2023) puts a
LayerNorm after every hidden layer of the critics against this; `LayerNormCriticPolicy` does so.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import Distribution, StateDependentNoiseDistribution
from stable_baselines3.common.policies import ActorCriticPolicy, ContinuousCritic
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from stable_baselines3.sac.policies import SACPolicy
from torch import nn

from tdrp_cli.artifacts import read_torch_file
from tdrp_cli.errors import ModelFileError

BIPARS_FORMAT = "tdrp.bipars"
BIPARS_VERSION = 1
BIPARS_KIND = "BiPaRS state"
Z_MAX = 2.0  # z = Z_MAX * tanh(u)
Z_START = 1.0  # the weight everywhere at the start: the given shaping, as it is
HIDDEN = (64, 64)  # z_phi and V_true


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


class LayerNormCritic(ContinuousCritic):
    """SB3's twin Q networks with a LayerNorm after each hidden linear layer (before its activation)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)  # SACPolicy passes its critic's settings by name
        inputs = kwargs["features_dim"] + get_action_dim(self.action_space)
        activation = kwargs.get("activation_fn", nn.ReLU)
        self.q_networks = []
        for idx in range(self.n_critics):
            layers = create_mlp(inputs, 1, kwargs["net_arch"], activation, post_linear_modules=[nn.LayerNorm])
            q_net = nn.Sequential(*layers)
            self.add_module(f"qf{idx}", q_net)  # replaces SB3's, name for name
            self.q_networks.append(q_net)


class LayerNormCriticPolicy(SACPolicy):
    """SACPolicy whose critics (and their targets) are `LayerNormCritic`s; the actor is SB3's."""

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> ContinuousCritic:
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return LayerNormCritic(**critic_kwargs).to(self.device)


# tdrp's policy classes a saved zip may name (policy_file.py rebuilds them without unpickling)
OWN_POLICIES = (ClippedMeanPolicy, LayerNormCriticPolicy)


def mlp(obs_dim: int, hidden: tuple[int, ...] = HIDDEN) -> nn.Sequential:
    """tanh MLP to one output whose last layer starts at zero."""
    layers, width = [], obs_dim
    for size in hidden:
        layers += [nn.Linear(width, size), nn.Tanh()]
        width = size
    last = nn.Linear(width, 1)
    nn.init.zeros_(last.weight)
    nn.init.zeros_(last.bias)
    return nn.Sequential(*layers, last)


class ShapingWeight(nn.Module):
    """z_phi(s) = Z_MAX * tanh(u_phi(s)) over the raw state, Z_START everywhere at first."""

    def __init__(self, obs_dim: int):
        super().__init__()
        self.net = mlp(obs_dim)
        nn.init.constant_(self.net[-1].bias, math.atanh(Z_START / Z_MAX))

    def forward(self, states: th.Tensor) -> th.Tensor:
        return Z_MAX * th.tanh(self.net(states).squeeze(-1))


class FrozenWeight:
    """z_phi in numpy, with the weights of one moment: what the envs step with (a rollout's few
    states per step cost less in numpy than in torch's dispatch; see reward/inference.py)."""

    def __init__(self, weight: ShapingWeight):
        with th.no_grad():
            linear = [m for m in weight.net if isinstance(m, nn.Linear)]
            self.layers = [(m.weight.numpy().T.copy(), m.bias.numpy().copy()) for m in linear]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        h = np.asarray(obs, np.float32)
        for k, (w, b) in enumerate(self.layers):
            h = h @ w + b
            if k < len(self.layers) - 1:
                h = np.tanh(h)
        return (Z_MAX * np.tanh(h[:, 0])).astype(np.float32)


def weighted_space(space: spaces.Box) -> spaces.Box:
    """The observation space of a BiPaRS policy: the env's, with z in [-Z_MAX, Z_MAX] appended."""
    low = np.append(space.low, -Z_MAX).astype(np.float32)
    high = np.append(space.high, Z_MAX).astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


def read_bipars_state(path: Path) -> dict:
    """A BiPaRS weight file, `torch.load(weights_only=True)` with every failure one line."""
    return read_torch_file(path, BIPARS_KIND, BIPARS_FORMAT, BIPARS_VERSION)


def check_bipars_state(payload: dict, obs_dim: int, path: Path | None = None) -> None:
    """A BiPaRS state's z_phi is of `obs_dim`-d states and this tdrp's layers."""
    where = f"{path}: " if path is not None else ""
    if payload.get("obs_dim") != obs_dim or payload.get("hidden") != list(HIDDEN):
        raise ModelFileError(f"{where}a z_phi of {payload.get('obs_dim')}-d states, this run's are {obs_dim}-d")


def load_shaping_weight(path: Path, obs_dim: int) -> ShapingWeight:
    """z_phi of `obs_dim`-d states, from a BiPaRS weight file (bipars.pt or a checkpoint's)."""
    payload = read_bipars_state(path)
    check_bipars_state(payload, obs_dim, path)
    weight = ShapingWeight(obs_dim)
    try:
        weight.load_state_dict(payload["weight"])
    except (KeyError, RuntimeError, ValueError, TypeError, AttributeError) as exc:
        raise ModelFileError(f"{path}: not a readable {BIPARS_KIND} ({str(exc).splitlines()[0][:120]})") from None
    return weight
