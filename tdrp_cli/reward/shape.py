"""`tdrp shape`: pair an encoder with its goal set into a reward model, and explain one."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from tdrp_cli.data.reader import Dataset, env_name, load_dataset
from tdrp_cli.encoder.io import encoder_fingerprint, load_encoder
from tdrp_cli.errors import ModelFileError, OptionError
from tdrp_cli.goals import GoalSet
from tdrp_cli.reward.interface import failure_ends
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.reward.support import Support, on_data_slope, support_states, tube_radius


@dataclass(frozen=True)
class Shaped:
    """What `tdrp shape` made: the model, and the shaping it gives at the data's start states,
    lambda * d(s_0), the scale to judge a lambda by: the paper's Table 2 values are its own
    encoder's, and with the default encoder they put it anywhere from 0.0017 to 0.35 over the
    paper's four tasks (README)."""

    model: RewardModel
    start_shaping: float


def make_reward_model(
    encoder_path: Path,
    goals_path: Path,
    lam: float | None = None,
    preset: str | None = None,
    form: str = "paper",
    gamma: float = 0.99,
    support: Sequence[Path] = (),
    support_slope: float | None = None,
) -> Shaped:
    """`tdrp shape`: the encoder and goals files, checked to belong together, made one model;
    with `support` data, its distance guarded by those logged states (reward/support.py), at
    `support_slope` (None: the distance's own slope along that data)."""
    if support_slope is not None and not support:
        raise OptionError("--support-slope needs --support DATA")
    if support_slope is not None and not (np.isfinite(support_slope) and support_slope >= 0):
        raise OptionError(f"--support-slope must be >= 0 and finite, got {support_slope}")
    encoder, header = load_encoder(encoder_path)
    goals = GoalSet.load(goals_path)
    if goals.encoder_fingerprint != encoder_fingerprint(encoder):
        raise ModelFileError(f"{goals_path}: its centres were made with another encoder than {encoder_path}")
    widths = [
        ("centres", goals.centres.shape[1], encoder.config.out_dim, "embeddings"),
        (
            "goal states",
            None if goals.goal_states is None else goals.goal_states.shape[1],
            encoder.config.obs_dim,
            "observations",
        ),
    ]
    for what, width, expected, of in widths:
        if width is not None and width != expected:
            raise ModelFileError(f"{goals_path}: {width}-d {what}, but {encoder_path} works on {expected}-d {of}")
    env_spec = header.get("data", {}).get("env_spec", goals.env_spec)
    step = int(header.get("train", {}).get("step", 0))
    model = RewardModel.from_goals(encoder, goals, lam, preset, form, gamma, env_spec, step)
    start_shaping = model.lam * goals.start_distance  # unguarded: a guard by the goals' own data leaves them be
    if not support:
        return Shaped(model, start_shaping)
    data = load_dataset(support)
    names = header.get("data", {}).get("obs_names")
    check_width(data, model)
    problems = [
        (
            names is not None and list(data.meta.obs_names) != list(names),
            f"observation names differ from {encoder_path}'s data's",
        ),
        (
            bool(env_spec) and env_name(data.meta.env_spec) != env_name(env_spec),
            f"recorded on {data.meta.env_spec}, {encoder_path} on {env_spec}",
        ),
    ]
    for bad, problem in problems:
        if bad:
            raise OptionError(f"{data.shards[0]}: {problem}")
    return Shaped(guarded(model, data, support_slope), start_shaping)


def check_width(data: Dataset, model: RewardModel) -> None:
    """`data` holds observations of the width `model` takes (the file named if not)."""
    if data.obs.shape[1] != model.obs_dim:
        raise OptionError(
            f"{data.shards[0]}: {data.obs.shape[1]}-d observations, the reward model takes {model.obs_dim}"
        )


def guarded(model: RewardModel, data: Dataset, slope: float | None = None) -> RewardModel:
    """`model` with its distance guarded by the states of `data` (the support), at `slope` (None:
    the unguarded distance's median slope along that data)."""
    check_width(data, model)
    if slope is None:
        slope = on_data_slope(model.distance, model.encoder, data)
    states = support_states(data)
    tube = tube_radius(model.encoder, states)
    return replace(model, support=Support(torch.from_numpy(states), float(slope), tube))


@dataclass(frozen=True)
class ExplainedEpisode:
    episode: int
    length: int
    success: bool
    raw_return: float
    shaped_return: float
    start_distance: float
    final_distance: float


def explain(model: RewardModel, data: Dataset, episodes: int = 5) -> list[ExplainedEpisode]:
    """Raw and shaped return of the first `episodes` episodes of `data`."""
    if episodes < 1:
        raise OptionError(f"--episodes must be >= 1, got {episodes}")
    check_width(data, model)
    out = []
    for e in range(min(episodes, data.num_episodes)):
        states, rows = data.episode_states(e), data.episode_slice(e)
        rewards = data.rewards[rows]
        failed = failure_ends(data.terminated[rows], data.truncated[rows], data.success[rows])
        distance = model.distance(states)
        out.append(
            ExplainedEpisode(
                int(data.episode_ids[e]),
                len(rewards),
                bool(data.episode_success[e]),
                float(np.sum(rewards, dtype=np.float64)),
                model.shaped_return(states, rewards, failed),
                float(distance[0]),
                float(distance[-1]),
            )
        )
    return out
