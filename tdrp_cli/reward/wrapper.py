"""Apply a reward model inside a stable-baselines3 VecEnv: one forward pass for all envs per step.

The raw reward and the shaped one stay visible in `infos` (`raw_reward`, `shaped_reward`), and at
each episode's end `infos[i]["tdrp_episode"]` holds its raw and shaped return and its success:
whether any of its steps succeeded, as `evaluate` counts it (an env that does not end episodes at
a success, robosuite's own, may leave the goal again before the horizon).
The state an action led to is the real one at an episode's end (`terminal_observation`), not
the next episode's first state.

The paper's form, r - lambda * d(s'), charges every step, so in an env that ends an episode at a
failure (robosuite's Wipe at a broken contact rule) ending it early pays: a policy can learn to end
every episode at once. Where most of the first episodes end so, the wrapper says it once
(`FailureEndsWarning`), naming the two forms made for it: `absorbing` (the paper's, with a failure's
end state charged for ever) and `potential` (whose sum over an episode depends only on where it
ends). A failure is `failure_ends`: the env ended the episode, not the time limit, without a success.
"""

from __future__ import annotations

import warnings

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from tdrp_cli.errors import OptionError, TdrpWarning
from tdrp_cli.reward.interface import Reward, failure_ends

FAILURE_WINDOW = 50  # episodes judged for the warning: the first ones, before a policy has learned much


class FailureEndsWarning(TdrpWarning):
    """Most early episodes end at a failure while the paper's form charges every step."""


class ShapedReward(VecEnvWrapper):
    """With `model=None` it only keeps the statistics, so shaped and raw runs log alike.

    `relabelled=True` hands the learner the raw reward (the shaped one still goes to `infos` and
    the statistics): for an off-policy learner whose replay buffer shapes each sampled batch with
    the current model (rl/replay.py), so no transition is stored shaped by a stale model.
    """

    def __init__(self, venv: VecEnv, model: Reward | None = None, relabelled: bool = False):
        super().__init__(venv)
        self.relabelled = relabelled
        obs_dim = int(np.prod(venv.observation_space.shape))
        if model is not None and model.obs_dim != obs_dim:
            raise OptionError(
                f"the reward model takes {model.obs_dim}-d observations (made on {model.env_spec}), "
                f"this env gives {obs_dim}-d ones"
            )
        self.model = model
        self._distance = np.zeros(self.num_envs)
        self._raw = np.zeros(self.num_envs)
        self._shaped = np.zeros(self.num_envs)
        self._length = np.zeros(self.num_envs, dtype=np.int64)
        self._succeeded = np.zeros(self.num_envs, dtype=bool)
        self._last_obs: np.ndarray | None = None
        self._judged = 0  # episodes of the first FAILURE_WINDOW seen so far
        self._failures = 0  # of them, those that ended at a failure

    def reset(self) -> np.ndarray:
        obs = self.venv.reset()
        if self.model is not None:
            self._distance = self.model.distance(obs)
        self._raw[:], self._shaped[:], self._length[:], self._succeeded[:] = 0.0, 0.0, 0, False
        self._last_obs = obs
        return obs

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        rewards = rewards.astype(np.float64)
        shaped = rewards.copy()
        timeouts = [info.get("TimeLimit.truncated", False) for info in infos]
        if self.model is not None:
            failed = failure_ends(dones, timeouts, [info.get("success", False) for info in infos])
            reached = obs.copy()
            for i in np.flatnonzero(dones):
                reached[i] = infos[i]["terminal_observation"]
            # one batch: the states reached, then the first states of the episodes that restart
            restart = np.flatnonzero(dones)
            distance = self.model.distance(np.concatenate([reached, obs[restart]]))
            after = distance[: self.num_envs]
            shaped = self.model.shape(rewards, self._distance, after, failed)
            self._distance = after
            self._distance[restart] = distance[self.num_envs :]
        self._raw += rewards
        self._shaped += shaped
        self._length += 1
        for i, info in enumerate(infos):
            info["raw_reward"] = float(rewards[i])
            info["shaped_reward"] = float(shaped[i])
            self._succeeded[i] |= bool(info.get("success", False))
            if dones[i]:
                self._judge_end(failed=bool(failure_ends(True, timeouts[i], self._succeeded[i])))
                info["tdrp_episode"] = {
                    "raw_return": float(self._raw[i]),
                    "shaped_return": float(self._shaped[i]),
                    "length": int(self._length[i]),
                    "success": bool(self._succeeded[i]),
                }
                self._raw[i] = self._shaped[i] = 0.0
                self._length[i] = 0
                self._succeeded[i] = False
        self._last_obs = obs
        return obs, (rewards if self.relabelled else shaped).astype(np.float32), dones, infos

    def _judge_end(self, failed: bool) -> None:
        """At the FAILURE_WINDOW-th episode, warn once if most of them ended at a failure (ended
        by the env, not by the time limit, without a success) under the paper's form."""
        if self._judged >= FAILURE_WINDOW:
            return
        self._judged += 1
        self._failures += int(failed)
        model = self.model
        if self._judged < FAILURE_WINDOW or model is None or model.form != "paper":
            return
        if self._failures * 2 > FAILURE_WINDOW:
            warnings.warn(
                f"{self._failures} of {FAILURE_WINDOW} episodes ended at a failure (the env ended them "
                "without a success); the paper's form r - lambda * d(s') charges every step, so ending an episode "
                "early pays: make the reward model with `tdrp shape --form absorbing` (or `--form potential`)",
                FailureEndsWarning,
                stacklevel=2,
            )

    def set_model(self, model: Reward | None) -> None:
        """Swap the reward model (online TDRP refits it while PPO trains)."""
        self.model = model
        if model is not None and self._last_obs is not None:
            self._distance = model.distance(self._last_obs)
