"""The loop that runs a policy in an env, one episode at a time, and the policies it can run:
random actions, a scripted expert, or a trained SB3 policy. `collect` records what it returns and
`evaluate` scores it, so both see the same episodes for the same seeds."""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from tdrp_cli.data.writer import EpisodeRecord
from tdrp_cli.errors import PolicyError
from tdrp_cli.interrupt import StopFlag


class Policy(Protocol):
    """A policy that `collect` steps: reseeded at each episode start, one action per obs."""

    name: str

    def reset(self, seed: int) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray: ...


class RandomPolicy:
    """Uniform samples from the action space, seeded per episode."""

    name = "random"

    def __init__(self, env):
        self.space = env.action_space

    def reset(self, seed: int) -> None:
        self.space.seed(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.space.sample()


class NoisyPolicy:
    """Another policy's actions plus Gaussian noise (`std` in units of the action bounds'
    half-width), clipped to the bounds, seeded per episode: demos that deviate and recover (as in
    DART), so the data holds states beside the expert's path, such as pressed against a wall."""

    def __init__(self, inner: Policy, env, std: float):
        self.inner, self.std = inner, std
        self.low, self.high = env.action_space.low, env.action_space.high
        self.name = f"{inner.name}+noise{std:g}"
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)
        self.rng = np.random.default_rng([seed, NOISE_STREAM])

    def act(self, obs: np.ndarray) -> np.ndarray:
        action = np.asarray(self.inner.act(obs), np.float32)
        noise = self.rng.normal(0.0, self.std, action.shape) * (self.high - self.low) / 2
        return np.clip(action + noise, self.low, self.high).astype(np.float32)


NOISE_STREAM = 7  # the noise's own stream of an episode's seed, apart from the policy's and the env's


class TrainedPolicy:
    """A stable-baselines3 zip (PPO or SAC), acting deterministically (its mean action), or with
    `stochastic=True` sampling its actions as training did (`noise_period`), seeded per episode.

    The two can disagree by far: a squashed maze policy whose training episodes succeeded 96% of
    the time pressed into a wall with its mean action (0% deterministic) and got off it only
    because training redraws gSDE's noise every rollout (100% so sampled; 10% with one draw per
    episode), so `evaluate --stochastic` measures the policy training measured.

    A `--shaping bipars` policy observes (s, z_phi(s)): if its observations are one dim more than
    the env's, z_phi is loaded from the weight file that belongs to it (`bipars_weight_file`) and
    z_phi(s) appended to each observation before it acts (the env's own observation is what the
    rollout records)."""

    def __init__(self, path: Path, env, stochastic: bool = False):
        from tdrp_cli.policy_file import bipars_weight_file, load_policy, observation_shape

        self.name = str(path)
        self.stochastic = stochastic
        self.weight = None
        env_shape = tuple(env.observation_space.shape)
        stored = observation_shape(path)
        if len(env_shape) == 1 and stored == (env_shape[0] + 1,):
            from types import SimpleNamespace

            from tdrp_cli.policies import FrozenWeight, load_shaping_weight, weighted_space

            weights = bipars_weight_file(path)
            if not weights.is_file():
                raise PolicyError(
                    f"{path}: a BiPaRS policy ({stored[0]}-d observations: the env's {env_shape[0]} and z_phi), "
                    f"but its weight file {weights} is missing"
                )
            self.weight = FrozenWeight(load_shaping_weight(weights, env_shape[0]))
            space = weighted_space(env.observation_space)
            env = SimpleNamespace(observation_space=space, action_space=env.action_space)
        self.model = load_policy(path, env)
        self._redraw_every = noise_period(self.model)
        self.reset(0)  # an episode's own torch generator state and step count (stochastic only)

    def reset(self, seed: int) -> None:
        if self.stochastic:
            import torch

            self._rng_state = torch.Generator().manual_seed(seed).get_state()
            self._steps = 0

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.weight is not None:
            obs = np.asarray(obs, np.float32)
            obs = np.append(obs, self.weight(obs[None])[0]).astype(np.float32)
        if not self.stochastic:
            return self.model.predict(obs, deterministic=True)[0]
        import torch

        # SB3 samples from torch's global generator: the episode's own state stands in for it, so
        # an episode's actions depend on its seed alone and the caller's generator is untouched
        with torch.random.fork_rng(devices=[]):
            torch.set_rng_state(self._rng_state)
            if self._redraw_every is not None and self._steps % self._redraw_every == 0:
                self.model.policy.reset_noise()
            action, _ = self.model.predict(obs, deterministic=False)
            self._rng_state = torch.get_rng_state()
        self._steps += 1
        return action


def noise_period(model) -> int | None:
    """Every how many steps a gSDE policy's exploration matrix is redrawn, as training redraws it:
    every `sde_sample_freq` steps if set, else at each rollout's start (PPO: every `n_steps`; SAC:
    every `train_freq`, which tdrp's presets and SB3's default set to one step). None without gSDE,
    whose noise is drawn anew at every step."""
    if not model.use_sde:
        return None
    if model.sde_sample_freq > 0:
        return int(model.sde_sample_freq)
    return int(getattr(model, "n_steps", 1))


def make_policy(kind: str, env, action_noise: float = 0.0) -> Policy:
    """`random`, `expert`, or a path to an SB3 (PPO or SAC) zip; with `action_noise`, that policy
    with Gaussian noise on its actions (`NoisyPolicy`)."""
    policy = _policy(kind, env)
    return NoisyPolicy(policy, env, action_noise) if action_noise else policy


def _policy(kind: str, env) -> Policy:
    if kind == "random":
        return RandomPolicy(env)
    if kind == "expert":
        from tdrp_cli.envs import make_expert

        return make_expert(env)
    if kind.endswith(".zip"):
        return TrainedPolicy(Path(kind), env)
    raise PolicyError(f"unknown policy {kind!r}: expected random, expert or an SB3 (PPO or SAC) .zip file")


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of episode `episode`: independent streams per (seed, episode)."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1, np.uint32)[0])


def rollout(env, policy, episode: int, seed: int, stop: StopFlag | None = None) -> EpisodeRecord | None:
    """Run one episode to its end; None if stopped midway."""
    obs, _ = env.reset(seed=seed)
    policy.reset(seed)
    rows: list[tuple] = []
    while True:
        if stop is not None and stop.stopped:
            return None
        action = policy.act(obs)
        next_obs, reward, terminated, truncated, info = env.step(action)
        rows.append((obs, np.asarray(action, np.float32).reshape(-1), reward, terminated, truncated, info["success"]))
        obs = next_obs
        if terminated or truncated:
            break
    observations, actions, rewards, terms, truncs, succ = zip(*rows, strict=True)
    return EpisodeRecord(
        episode=episode,
        seed=seed,
        obs=np.stack(observations),
        actions=np.stack(actions),
        rewards=np.asarray(rewards, dtype=np.float32),
        terminated=np.asarray(terms, dtype=bool),
        truncated=np.asarray(truncs, dtype=bool),
        success=np.asarray(succ, dtype=bool),
        final_obs=np.asarray(obs, dtype=np.float32),
    )
