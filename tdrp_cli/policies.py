"""What `collect` can roll out: random actions, a scripted expert, or a trained SB3 PPO policy."""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from tdrp_cli.errors import PolicyError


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


class PPOPolicy:
    """A stable-baselines3 PPO zip, acting deterministically (its mean action)."""

    def __init__(self, path: Path, env):
        from tdrp_cli.rl.policy_io import load_ppo

        self.model = load_ppo(path, env)
        self.name = str(path)

    def reset(self, seed: int) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        action, _ = self.model.predict(obs, deterministic=True)
        return action


def make_policy(kind: str, env) -> Policy:
    """`random`, `expert`, or a path to an SB3 PPO zip."""
    if kind == "random":
        return RandomPolicy(env)
    if kind == "expert":
        from tdrp_cli.envs import make_expert

        return make_expert(env)
    if kind.endswith(".zip"):
        return PPOPolicy(Path(kind), env)
    raise PolicyError(f"unknown policy {kind!r}: expected random, expert or a PPO .zip file")
