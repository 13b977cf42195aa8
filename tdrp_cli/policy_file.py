"""Load an SB3 PPO zip without unpickling anything.

An SB3 zip stores some fields (spaces, schedules, the policy class) as pickled blobs, and
unpickling a file can run code. Every such field is replaced here by an object built from the env
or from the readable text SB3 keeps beside the blob; the weights load with `weights_only=True`.
"""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path
from typing import Any

from tdrp_cli.errors import PolicyError

_CONSTANT = re.compile(r"ConstantSchedule\(val=([-+0-9.eE]+)\)")
# Rollout state SB3 saves mid-training; predicting needs none of it and `learn` rebuilds it.
RUNTIME_STATE = ("_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer", "ep_success_buffer")


def _constant_schedule(entry: dict[str, Any], key: str, path: Path):
    from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule

    match = _CONSTANT.search(str(entry.get("value_schedule", "")))
    if not match:
        raise PolicyError(f"{path}: {key} is not a constant schedule; tdrp loads only constant ones safely")
    return FloatSchedule(ConstantSchedule(float(match.group(1))))


def _check_space(entry: dict[str, Any], space, key: str, path: Path):
    stored = tuple(entry.get("_shape") or ())
    if stored != tuple(space.shape):
        raise PolicyError(f"{path}: policy {key} has shape {stored}, the env's is {tuple(space.shape)}")
    return space


def _replacement(key: str, entry: dict[str, Any], env, path: Path) -> Any:
    """The safe stand-in for one pickled field of an SB3 zip."""
    from stable_baselines3.common.buffers import RolloutBuffer
    from stable_baselines3.common.policies import ActorCriticPolicy

    if key == "observation_space":
        return _check_space(entry, env.observation_space, key, path)
    if key == "action_space":
        return _check_space(entry, env.action_space, key, path)
    if key == "policy_class" and "ActorCriticPolicy." in str(entry.get("__init__", "")):
        return ActorCriticPolicy
    if key == "rollout_buffer_class" and "RolloutBuffer." in str(entry.get("__init__", "")):
        return RolloutBuffer
    if key in RUNTIME_STATE:
        return None
    if key in ("lr_schedule", "clip_range", "clip_range_vf", "learning_rate"):
        return _constant_schedule(entry, key, path)
    raise PolicyError(f"{path}: field {key!r} is pickled ({entry.get(':type:')}); refusing to unpickle it")


def load_ppo(path: Path, env) -> Any:
    """`PPO.load` with every pickled field replaced; raises `PolicyError` on anything unknown."""
    from stable_baselines3 import PPO

    if not path.is_file():
        raise PolicyError(f"{path}: no such policy file")
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PolicyError(f"{path}: not a stable-baselines3 zip ({exc})") from None
    custom = {
        key: _replacement(key, entry, env, path)
        for key, entry in data.items()
        if isinstance(entry, dict) and ":serialized:" in entry
    }
    try:
        return PPO.load(path, custom_objects=custom, device="cpu")
    except Exception as exc:  # shape mismatches in the state dict, a non-PPO zip, ...
        raise PolicyError(f"{path}: cannot load as a PPO policy ({exc})") from None
