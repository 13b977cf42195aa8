"""Load an SB3 zip (PPO or SAC) without unpickling anything.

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

from tdrp_cli.artifacts import load_failure
from tdrp_cli.errors import PolicyError

_CONSTANT = re.compile(r"ConstantSchedule\(val=([-+0-9.eE]+)\)")
# Rollout state SB3 saves mid-training; predicting needs none of it and `learn` rebuilds it.
RUNTIME_STATE = ("_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer", "ep_success_buffer")
FINAL_POLICIES = ("policy.zip", "best.zip")  # a run's own policies, which share its final z_phi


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


def algo_of(path: Path) -> str:
    """`ppo` or `sac`: which learner wrote an SB3 zip (from its readable policy class text)."""
    from stable_baselines3.sac.policies import SACPolicy

    policy = _data(path).get("policy_class", {})
    text = f"{policy.get('__module__', '')} {policy.get('__init__', '')}"
    own = _own_policy(policy)
    if "SACPolicy." in text or (own is not None and issubclass(own, SACPolicy)):
        return "sac"
    if "ActorCriticPolicy." in text or own is not None:
        return "ppo"
    raise PolicyError(f"{path}: a policy of neither PPO nor SAC; tdrp loads those two")


def bipars_weight_file(policy: Path) -> Path:
    """The BiPaRS weight file that belongs to a policy zip: a run's `policy.zip` and `best.zip`
    share the run's `bipars.pt`; any other zip (a checkpoint `ppo_N_steps.zip`) has its own
    `ppo_N_steps.bipars.pt` beside it. The one place this name is spelled (rl/run_dir.py uses it)."""
    policy = Path(policy)
    if policy.name in FINAL_POLICIES:
        return policy.parent / "bipars.pt"
    return policy.with_name(f"{policy.stem}.bipars.pt")


def observation_shape(path: Path) -> tuple[int, ...]:
    """The observation shape a policy zip was trained on (from its readable space text)."""
    return tuple(_data(path).get("observation_space", {}).get("_shape") or ())


def _own_policy(entry: dict[str, Any]) -> type | None:
    """One of tdrp's own policy classes (tdrp_cli/policies.py), known by its module and by the
    methods it defines (SB3 writes each as '<function Class.method at ...>'); None for any other."""
    if entry.get("__module__") != "tdrp_cli.policies":
        return None
    from tdrp_cli.policies import OWN_POLICIES

    defined = [v for v in entry.values() if isinstance(v, str) and v.startswith("<function ")]
    for policy_class in OWN_POLICIES:
        if any(text.startswith(f"<function {policy_class.__name__}.") for text in defined):
            return policy_class
    return None


def _is_replay_buffer(entry: dict[str, Any]) -> bool:
    """SB3's ReplayBuffer, or tdrp's subclass of it that shapes sampled batches."""
    module = entry.get("__module__")
    text = " ".join(str(v) for v in entry.values() if isinstance(v, str) and v.startswith("<function"))
    return (module == "stable_baselines3.common.buffers" and "ReplayBuffer." in text) or (
        module == "tdrp_cli.rl.replay" and "ShapedReplayBuffer." in text
    )


def _replacement(key: str, entry: dict[str, Any], env, path: Path) -> Any:
    """The safe stand-in for one pickled field of an SB3 zip."""
    from stable_baselines3.common.buffers import ReplayBuffer, RolloutBuffer
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit
    from stable_baselines3.sac.policies import SACPolicy

    if key == "observation_space":
        return _check_space(entry, env.observation_space, key, path)
    if key == "action_space":
        return _check_space(entry, env.action_space, key, path)
    init = str(entry.get("__init__", ""))
    if key == "policy_class" and (own := _own_policy(entry)) is not None:
        return own
    if key == "policy_class" and "ActorCriticPolicy." in init:
        return ActorCriticPolicy
    if key == "policy_class" and "SACPolicy." in init:
        return SACPolicy
    if key == "rollout_buffer_class" and "RolloutBuffer." in init:
        return RolloutBuffer
    if key == "replay_buffer_class" and _is_replay_buffer(entry):
        return ReplayBuffer  # acting needs none; a resumed run sets its own (rl/replay.py)
    if key == "train_freq":
        return TrainFreq(1, TrainFrequencyUnit.STEP)  # acting needs none; a resumed run sets its own
    if key in RUNTIME_STATE:
        return None
    if key in ("lr_schedule", "clip_range", "clip_range_vf", "learning_rate"):
        return _constant_schedule(entry, key, path)
    raise PolicyError(f"{path}: field {key!r} is pickled ({entry.get(':type:')}); refusing to unpickle it")


def _data(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise PolicyError(f"{path}: no such policy file")
    try:
        with zipfile.ZipFile(path) as archive:
            return json.loads(archive.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PolicyError(f"{path}: not a stable-baselines3 zip ({exc})") from None


def load_policy(path: Path, env, algo: str | None = None, custom: dict[str, Any] | None = None) -> Any:
    """`PPO.load` or `SAC.load` (`algo`, default: whichever wrote the zip) with every pickled field
    replaced (and `custom` on top); raises `PolicyError` on anything unknown."""
    from stable_baselines3 import PPO, SAC

    data = _data(path)
    found = algo_of(path)
    if algo is not None and found != algo:
        raise PolicyError(f"{path}: a {found.upper()} policy, this run trains {algo.upper()}")
    replaced = {
        key: _replacement(key, entry, env, path)
        for key, entry in data.items()
        if isinstance(entry, dict) and ":serialized:" in entry
    }
    learner = {"ppo": PPO, "sac": SAC}[found]
    try:
        return learner.load(path, custom_objects={**replaced, **(custom or {})}, device="cpu")
    except Exception as exc:  # shape mismatches in the state dict, a blocked pickle, a foreign zip, ...
        raise PolicyError(f"{path}: cannot load as a {found.upper()} policy ({load_failure(exc)})") from None
