"""Online TDRP (the paper's Algorithm 1): the encoder keeps training on the policy's own recent
episodes while PPO trains, successful final states join the goal set, and the centres are
re-clustered; the shaped reward is swapped in place in the VecEnv wrapper.

Works with an initial reward model (its encoder, lambda and raw goal states are the start) or
without one (a fresh encoder; no shaping until the first success).

`method` is the objective of those updates: `tdrp` (the paper's loss, as in Algorithm 1) or
`qrl`. With qrl the policy's own episodes correct the distance where the policy goes and the
logged data does not: a state the policy keeps visiting without reaching the goal is pushed up
until its transitions stop it, so a false minimum the policy found stops being one. qrl needs
successful episodes in its data, so it trains on logged episodes (`data`) beside the policy's,
and waits for a first success if there are none.
"""

from __future__ import annotations

import copy
import math
import warnings
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from tdrp_cli.data.reader import episode_offsets, load_dataset
from tdrp_cli.encoder.finite import check_finite_weights
from tdrp_cli.encoder.fit import EpisodeStates, FitConfig, Trainer
from tdrp_cli.encoder.objectives import DEFAULT_STEP, method
from tdrp_cli.errors import DatasetError, OptionError, TdrpWarning, TrainingError
from tdrp_cli.goals import cluster_goals
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.reward.presets import START_SHAPING, start_scaled_lambda
from tdrp_cli.reward.wrapper import ShapedReward
from tdrp_cli.rl.run_dir import RunDir


@dataclass(frozen=True)
class OnlineOptions:
    step: int = DEFAULT_STEP  # the encoder's step when it starts fresh
    update_every: int = 4  # learning-curve rows between encoder updates (a PPO rollout is one row)
    epochs: int = 1  # passes over the recent episodes per update
    buffer: int = 400  # recent episodes kept
    goal_states: int = 2000  # newest successful final states kept
    clusters: int = 10
    lam: float | None = None  # default: the initial model's, else lambda * d(s_0) = 0.5
    form: str = "paper"
    method: str = "tdrp"  # tdrp (Algorithm 1) or qrl
    data: tuple[str, ...] = ()  # logged episodes trained on beside the policy's
    drop_nonfinite: bool = False  # leave out the logged episodes holding NaN or inf instead of refusing them

    def __post_init__(self) -> None:
        if self.method not in ONLINE_METHODS:
            raise OptionError(f"--online-method must be one of {', '.join(ONLINE_METHODS)}, not {self.method!r}")
        if self.drop_nonfinite and not self.data:
            raise OptionError("--drop-nonfinite: only with --online-data (the only data train reads)")
        object.__setattr__(self, "data", tuple(str(p) for p in self.data))

    @classmethod
    def from_dict(cls, values: dict) -> OnlineOptions:
        return cls(**{k: v for k, v in values.items() if v is not None})


ONLINE_METHODS = ("tdrp", "qrl")


def logged_episodes(paths: tuple[str, ...], obs_dim: int, nonfinite: str = "error") -> EpisodeStates | None:
    """The `--online-data` episodes, checked against the env before any run file is written
    (`nonfinite`: refuse episodes holding NaN or inf, or "drop" them; see `load_dataset`)."""
    if not paths:
        return None
    data = load_dataset(list(paths), nonfinite=nonfinite)
    if data.obs.shape[1] != obs_dim:
        raise DatasetError(f"{paths[0]}: {data.obs.shape[1]}-d observations, the env gives {obs_dim}-d ones")
    return EpisodeStates.from_dataset(data, np.flatnonzero(data.episode_lengths >= 1))


class OnlineTDRP(BaseCallback):
    def __init__(
        self,
        env: ShapedReward,
        initial: RewardModel | None,
        options: dict | None = None,
        seed: int = 0,
        logged: EpisodeStates | None = None,
        stats=None,
    ):
        """`stats`: the run's EpisodeStats; updates come every `update_every` of its rows (each
        PPO rollout is a row; SAC's rows come every thousand steps). None: every rollout counts."""
        super().__init__()
        self.stats = stats
        self.env = env
        self.options = OnlineOptions.from_dict(options or {})
        self.seed = seed
        self.initial = initial
        self.logged = logged
        self.episodes: deque[np.ndarray] = deque(maxlen=self.options.buffer)
        self.successes: deque[bool] = deque(maxlen=self.options.buffer)
        self.goals: deque[np.ndarray] = deque(maxlen=self.options.goal_states)
        if initial is not None and initial.goal_states is not None:
            self.goals.extend(initial.goal_states.numpy())
        self.trainer: Trainer | None = None
        self.rollouts = 0
        self.updates = 0
        self.diverged = 0  # updates undone because the loss or the weights went non-finite
        self._reference: float | None = None  # lambda * d(s_0) of the initial model
        self._open: list[list[np.ndarray]] = []

    def _on_training_start(self) -> None:
        obs = self.model._last_obs  # the first states of the episodes PPO is about to run
        self._open = [[np.array(o, np.float32)] for o in obs]

    def _on_step(self) -> bool:
        new_obs, dones, infos = self.locals["new_obs"], self.locals["dones"], self.locals["infos"]
        for i, done in enumerate(dones):
            if done:
                final = np.asarray(infos[i]["terminal_observation"], np.float32)
                self.episodes.append(np.stack([*self._open[i], final]))
                self.successes.append(bool(infos[i].get("success")))
                if infos[i].get("success"):
                    self.goals.append(final)
                self._open[i] = [np.array(new_obs[i], np.float32)]
            else:
                self._open[i].append(np.array(new_obs[i], np.float32))
        return True

    def _on_rollout_end(self) -> None:
        if self.stats is not None and not self.stats.reported:
            return
        self.rollouts += 1
        if self.rollouts % self.options.update_every or not self.episodes:
            return
        data = self._packed()
        if method(self.options.method).needs_success and not data.success.any():
            return  # qrl's goal is the successful final states: nothing to measure against yet
        if not self._update_encoder(data):
            return
        if self.goals:
            self.env.set_model(self._reward_model())
        self.updates += 1
        self.logger.record("tdrp/online_updates", self.updates)
        self.logger.record("tdrp/goal_states", len(self.goals))

    def _packed(self) -> EpisodeStates:
        """The policy's recent episodes, after the logged ones (already packed) if there are any."""
        states, sizes = list(self.episodes), np.array([len(e) for e in self.episodes], np.int64)
        success = np.array(self.successes, bool)
        if self.logged is not None:
            states = [self.logged.states, *states]
            sizes = np.concatenate([self.logged.sizes, sizes])
            success = np.concatenate([self.logged.success, success])
        starts = episode_offsets(sizes)
        return EpisodeStates(np.concatenate(states), starts, sizes, np.arange(len(sizes)), success)

    def _update_encoder(self, data: EpisodeStates) -> bool:
        """Some epochs of the encoder on `data`; False (and undone) if they went non-finite."""
        if self.trainer is None:
            encoder = copy.deepcopy(self.initial.encoder) if self.initial is not None else None
            step = self.initial.step if self.initial is not None and self.initial.step else self.options.step
            config = FitConfig(
                method=self.options.method,  # tdrp: Algorithm 1, the paper's loss on the policy's own episodes
                step=step,
                epochs=self.options.epochs,
                seed=self.seed,
                dim=encoder.config.dim if encoder else 32,
                hidden=encoder.config.hidden if encoder else (256, 256),
            )
            self.trainer = Trainer(config, data, None, encoder)
        else:
            self.trainer.set_data(data)
        before = copy.deepcopy((self.trainer.encoder.state_dict(), self.trainer.optimizer.state_dict()))
        for _ in range(self.options.epochs):
            loss = self.trainer.train_epoch()
        try:
            if not math.isfinite(loss):
                raise TrainingError(f"the loss became {loss}")
            check_finite_weights(self.trainer.encoder, self.options.method, self.options.epochs)
        except TrainingError as exc:  # the policy's run goes on: the update is undone, the reward kept
            self.trainer.encoder.load_state_dict(before[0])
            self.trainer.optimizer.load_state_dict(before[1])
            self.diverged += 1
            self.logger.record("tdrp/online_diverged", self.diverged)
            warnings.warn(
                f"online encoder update {self.updates + 1} diverged ({str(exc).split(';')[0]}); it is undone and "
                "the reward model stays as it was",
                TdrpWarning,
                stacklevel=2,
            )
            return False
        self.logger.record("tdrp/online_encoder_loss", loss)
        return True

    def _reward_model(self) -> RewardModel:
        encoder = copy.deepcopy(self.trainer.encoder).eval()  # PPO's rollouts use a frozen copy
        starts = np.stack([e[0] for e in self.episodes])
        env_spec = self.initial.env_spec if self.initial else ""
        goals = cluster_goals(
            encoder, np.stack(list(self.goals)), starts, "final", self.options.clusters, self.seed, env_spec
        )
        lam = self.options.lam
        if lam is None:
            # keep the shaping's scale as the encoder's distances drift: lambda * d(s_0) stays at its
            # initial value (the initial model's, else the maze preset's)
            if self.initial is not None and self._reference is None:
                self._reference = self.initial.lam * float(np.mean(self.initial.distance(starts)))
            target = self._reference if self._reference is not None else START_SHAPING
            lam = start_scaled_lambda(goals.start_distance, target)
        form = self.initial.form if self.initial is not None else self.options.form
        gamma = self.initial.gamma if self.initial is not None else float(self.model.gamma)
        # the initial model's support guards every refitted one (its logged states' distances re-encoded)
        support = self.initial.support if self.initial is not None else None
        model = RewardModel.from_goals(
            encoder, goals, lam, None, form, gamma, env_spec, self.trainer.config.step, support
        )
        model.preset = "online"
        return model

    def _on_training_end(self) -> None:
        """Keep the reward model the run ended with: `tdrp train --reward-model` can reuse it."""
        if self.env.model is not None and self.env.model is not self.initial:
            self.env.model.save(RunDir(Path(self.model.logger.dir)).online_reward)
