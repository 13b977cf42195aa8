"""`gym:<id>[?k=v...]`: any registered Gymnasium env, options passed to `gymnasium.make`."""

from __future__ import annotations

import gymnasium as gym

from tdrp_cli.envs._imports import gymnasium_robotics
from tdrp_cli.envs.spec import EnvSpec, parse_literal
from tdrp_cli.errors import EnvSpecError


def make_gym_env(spec: EnvSpec) -> gym.Env:
    kwargs = {key: parse_literal(value) for key, value in spec.options.items()}
    gymnasium_robotics()  # registers the robotics ids too
    try:
        return gym.make(spec.name, **kwargs)
    except gym.error.Error as exc:
        raise EnvSpecError(f"gym:{spec.name}: {exc}") from None
    except TypeError as exc:
        raise EnvSpecError(f"{spec}: bad option ({exc})") from None
