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
from tdrp_cli.encoder.io import atomic_torch_save, encoder_fingerprint, encoder_from_payload, read_torch_file
from tdrp_cli.encoder.model import Encoder
from tdrp_cli.errors import ModelFileError, OptionError
from tdrp_cli.reward.inference import FrozenDistance

REWARD_FORMAT = "tdrp.reward"
REWARD_VERSION = 1
FORMS = ("paper", "potential")
# The paper's Table 2 (robosuite); lambda for the maze is chosen relative to the distance scale.
PRESETS = {"Door": 0.05, "Wipe": 0.01, "NutAssemblySquare": 0.005, "TwoArmPegInHole": 0.0002}
MAZE_START_SHAPING = 0.5  # maze preset: lambda * (mean distance of the start states) = 0.5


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

    def shape(self, rewards: np.ndarray, distance_before: np.ndarray, distance_after: np.ndarray) -> np.ndarray:
        """Shaped rewards from the raw ones and the distances of s (before) and s' (after)."""
        if self.form == "paper":
            return rewards - self.lam * distance_after
        return rewards - self.lam * (self.gamma * distance_after - distance_before)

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


def preset_lambda(preset: str, start_distance: float) -> float:
    """lambda of a preset: the paper's Table 2 for robosuite tasks; for the maze, the value that
    makes the shaping of a start state lambda * d(s_0) = 0.5, whatever the encoder's scale."""
    if preset in PRESETS:
        return PRESETS[preset]
    if preset == "maze":
        return MAZE_START_SHAPING / max(start_distance, 1e-6)
    raise OptionError(f"unknown preset {preset!r}: expected maze or one of {', '.join(PRESETS)}")
