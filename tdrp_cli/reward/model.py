"""The reward model: r' = R(s,a) - lambda * min_k ||phi(s') - c_k|| (`paper`), or potential-based
shaping r' = R(s,a) + gamma * Phi(s') - Phi(s), Phi(s) = -lambda * min_k ||phi(s) - c_k||
(`potential`, Ng et al. 1999). s' is the state the action led to.

One `torch.save` of tensors and primitives: the encoder, the centres, lambda, the form, and the
obs dim and env spec it was made for.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tdrp_cli import __version__
from tdrp_cli.artifacts import atomic_torch_save, read_torch_file
from tdrp_cli.encoder.io import encoder_fingerprint, encoder_from_payload
from tdrp_cli.encoder.model import Encoder
from tdrp_cli.errors import ModelFileError, OptionError
from tdrp_cli.goals import GoalSet
from tdrp_cli.reward.inference import FrozenDistance
from tdrp_cli.reward.interface import FORMS, shaped_rewards
from tdrp_cli.reward.presets import default_preset, preset_lambda

REWARD_FORMAT = "tdrp.reward"
REWARD_VERSION = 1


@dataclass
class RewardModel:
    encoder: Encoder
    centres: torch.Tensor  # (k, d)
    lam: float
    form: str = "paper"
    gamma: float = 0.99
    mode: str = "goal"
    env_spec: str = ""
    preset: str = ""
    goal_states: torch.Tensor | None = None  # raw goal states, for online TDRP to re-encode
    step: int = 0  # the encoder's training step (online TDRP keeps it)

    def __post_init__(self) -> None:
        if self.form not in FORMS:
            raise OptionError(f"--form {self.form!r}: expected one of {', '.join(FORMS)}")
        if not self.lam >= 0:
            raise OptionError(f"--lambda must be >= 0, got {self.lam}")
        self.encoder.eval()
        self._distance = FrozenDistance(self.encoder, self.centres)

    @property
    def obs_dim(self) -> int:
        return self.encoder.config.obs_dim

    def distance(self, obs: np.ndarray) -> np.ndarray:
        """min_k ||phi(s) - c_k|| for a (N, obs_dim) batch, in one forward pass."""
        return self._distance(obs)

    @classmethod
    def from_goals(
        cls,
        encoder: Encoder,
        goals: GoalSet,
        lam: float | None = None,
        preset: str | None = None,
        form: str = "paper",
        gamma: float = 0.99,
        env_spec: str | None = None,
        step: int = 0,
    ) -> RewardModel:
        """The one way a reward model is assembled (`shape`, online updates, benchmarks): lambda
        given, or from `preset` (default: the one the env spec implies; see reward/presets.py)."""
        if lam is not None and preset is not None:
            raise OptionError("give --lambda or --preset, not both")
        env_spec = goals.env_spec if env_spec is None else env_spec
        if lam is None:
            preset = preset or default_preset(env_spec)
            if preset is None:
                raise OptionError(f"no preset for {env_spec}; give --lambda")
            lam = preset_lambda(preset, goals.start_distance)
        if not 0 < gamma <= 1:
            raise OptionError(f"--gamma must be in (0, 1], got {gamma}")
        states = torch.from_numpy(goals.goal_states) if goals.goal_states is not None else None
        centres = torch.from_numpy(goals.centres)
        return cls(encoder, centres, float(lam), form, gamma, goals.mode, env_spec, preset or "", states, step)

    def shape(self, rewards: np.ndarray, distance_before: np.ndarray, distance_after: np.ndarray) -> np.ndarray:
        """Shaped rewards from the raw ones and the distances of s (before) and s' (after)."""
        return shaped_rewards(self.form, self.lam, self.gamma, rewards, distance_before, distance_after)

    def describe(self) -> dict:
        return {
            "kind": "reward model",
            "lambda": self.lam,
            "form": self.form,
            "mode": self.mode,
            "gamma": self.gamma,
            "env_spec": self.env_spec,
        }

    def shaped_return(self, states: np.ndarray, rewards: np.ndarray) -> float:
        """Sum of shaped rewards along s_0..s_T with raw rewards r_0..r_{T-1}."""
        distance = self.distance(states)
        return float(self.shape(rewards.astype(np.float64), distance[:-1], distance[1:]).sum())

    def save(self, path: Path, extra: dict[str, Any] | None = None) -> None:
        atomic_torch_save(
            {
                "format": REWARD_FORMAT,
                "version": REWARD_VERSION,
                "encoder": {
                    "config": self.encoder.config.to_dict(),
                    "state_dict": {k: v.detach().clone() for k, v in self.encoder.state_dict().items()},
                },
                "encoder_fingerprint": encoder_fingerprint(self.encoder),
                "centres": self.centres.detach().clone(),
                "lambda": float(self.lam),
                "form": self.form,
                "gamma": float(self.gamma),
                "mode": self.mode,
                "obs_dim": self.obs_dim,
                "env_spec": self.env_spec,
                "preset": self.preset,
                "goal_states": self.goal_states,
                "step": self.step,
                "tool_version": __version__,
                **(extra or {}),
            },
            path,
        )

    @classmethod
    def load(cls, path: str | Path) -> RewardModel:
        path = Path(path)
        payload = read_torch_file(path, "tdrp reward model", REWARD_FORMAT, REWARD_VERSION)
        try:
            encoder = encoder_from_payload(payload["encoder"], path)
            return cls(
                encoder,
                payload["centres"].float(),
                float(payload["lambda"]),
                payload["form"],
                float(payload["gamma"]),
                payload["mode"],
                payload["env_spec"],
                payload.get("preset", ""),
                payload.get("goal_states"),
                int(payload.get("step", 0)),
            )
        except (KeyError, AttributeError, TypeError) as exc:
            raise ModelFileError(f"{path}: malformed reward model ({exc})") from None
