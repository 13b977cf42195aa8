"""The reward model: r' = R(s,a) - lambda * min_k ||phi(s') - c_k|| (`paper`), or potential-based
shaping r' = R(s,a) + gamma * Phi(s') - Phi(s), Phi(s) = -lambda * min_k ||phi(s) - c_k||
(`potential`, Ng et al. 1999), or the paper's with an episode the env ends at a failure charged
lambda * d(s') / (1 - gamma) at its end (`absorbing`; reward/interface.py). s' is the state the
action led to. With a support (the logged states, reward/support.py), d is guarded: well off the
data no state rates better than the nearest logged one.

One `torch.save` of tensors and primitives: the encoder, the centres, lambda, the form, the obs
dim and env spec it was made for, and the support's states, slope and tube where it has one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tdrp_cli import __version__
from tdrp_cli.artifacts import FileFields, atomic_torch_save, read_torch_file
from tdrp_cli.encoder.io import encoder_fingerprint, encoder_from_payload
from tdrp_cli.encoder.model import Encoder
from tdrp_cli.errors import OptionError
from tdrp_cli.goals import MODES, GoalSet
from tdrp_cli.reward.inference import FrozenDistance
from tdrp_cli.reward.interface import FORMS, FormulaShaping, check_shaping_options
from tdrp_cli.reward.presets import default_preset, preset_lambda
from tdrp_cli.reward.support import Support, SupportGuard

REWARD_FORMAT = "tdrp.reward"
REWARD_VERSION = 1
KIND = "reward model"


@dataclass
class RewardModel(FormulaShaping):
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
    support: Support | None = None  # the logged states d is guarded by (reward/support.py)

    def __post_init__(self) -> None:
        for ok, problem in self._rules():
            if not ok:
                raise OptionError(f"reward model: {problem}")
        self.encoder.eval()
        self._distance = FrozenDistance(self.encoder, self.centres)
        self._guard = SupportGuard(self.support, self.encoder, self._distance) if self.support else None

    def _rules(self) -> list[tuple[bool, str]]:
        config, centres, states = self.encoder.config, self.centres, self.goal_states
        return [
            (self.form in FORMS, f"form {self.form!r}: expected one of {', '.join(FORMS)}"),
            (self.mode in MODES, f"mode {self.mode!r}: expected one of {', '.join(MODES)}"),
            (_finite_number(self.lam) and self.lam >= 0, f"lambda {self.lam!r}: must be a finite number >= 0"),
            (_finite_number(self.gamma) and 0 < self.gamma <= 1, f"gamma {self.gamma!r}: must be in (0, 1]"),
            (self.form != "absorbing" or self.gamma < 1, "the absorbing form needs gamma < 1"),
            (
                _finite_matrix(centres, config.out_dim),
                f"centres must be a finite k x {config.out_dim} tensor (the encoder's output width), k >= 1",
            ),
            (
                states is None or _finite_matrix(states, config.obs_dim),
                f"goal states must be a finite N x {config.obs_dim} tensor (the encoder's input width)",
            ),
            (
                self.support is None or _finite_matrix(self.support.states, config.obs_dim),
                f"support states must be a finite N x {config.obs_dim} tensor (the encoder's input width)",
            ),
        ]

    @property
    def obs_dim(self) -> int:
        return self.encoder.config.obs_dim

    def distance(self, obs: np.ndarray) -> np.ndarray:
        """min_k ||phi(s) - c_k|| for a (N, obs_dim) batch, in one forward pass, guarded by the
        support where the model has one."""
        distance = self._distance(obs)
        return self._guard(obs, distance) if self._guard else distance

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
        support: Support | None = None,
    ) -> RewardModel:
        """The one way a reward model is assembled (`shape`, online updates, benchmarks): lambda
        given, or from `preset` (default: the one the env spec implies; see reward/presets.py)."""
        if lam is not None and preset is not None:
            raise OptionError("give --lambda or --preset, not both")
        check_shaping_options(lam, form, gamma)
        env_spec = goals.env_spec if env_spec is None else env_spec
        if lam is None:
            preset = preset or default_preset(env_spec)
            if preset is None:
                raise OptionError(f"no preset for {env_spec}; give --lambda")
            lam = preset_lambda(preset, goals.start_distance)
        states = torch.from_numpy(goals.goal_states) if goals.goal_states is not None else None
        centres = torch.from_numpy(goals.centres)
        return cls(encoder, centres, float(lam), form, gamma, goals.mode, env_spec, preset or "", states, step, support)

    def describe(self) -> dict:
        return {
            "kind": "reward model",
            "lambda": self.lam,
            "form": self.form,
            "mode": self.mode,
            "gamma": self.gamma,
            "env_spec": self.env_spec,
            **({"support": self.support.describe()} if self.support else {}),
        }

    def shaped_return(self, states: np.ndarray, rewards: np.ndarray, failed: np.ndarray | None = None) -> float:
        """Sum of shaped rewards along s_0..s_T with raw rewards r_0..r_{T-1} (`failed`: which of
        those transitions ended the episode at a failure)."""
        distance = self.distance(states)
        return float(self.shape(rewards.astype(np.float64), distance[:-1], distance[1:], failed).sum())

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
                "support_states": None if self.support is None else self.support.states.detach().clone(),
                "support_slope": None if self.support is None else float(self.support.slope),
                "support_tube": None if self.support is None else float(self.support.tube),
                "tool_version": __version__,
                **(extra or {}),
            },
            path,
        )

    @classmethod
    def load(cls, path: str | Path) -> RewardModel:
        """Every field checked (type, shape, range, finite): a bad one is one line naming it."""
        path = Path(path)
        fields = FileFields(read_torch_file(path, "tdrp reward model", REWARD_FORMAT, REWARD_VERSION), path, KIND)
        encoder = encoder_from_payload(fields.nested("encoder").payload, path, KIND, "encoder.")
        obs_dim = fields.integer("obs_dim", minimum=1, default=encoder.config.obs_dim)
        if obs_dim != encoder.config.obs_dim:
            raise fields.fail("obs_dim", f"is {obs_dim}, its encoder takes {encoder.config.obs_dim}-d observations")
        states = fields.tensor("support_states", (None, obs_dim), optional=True)
        support = None
        if states is not None:
            support = Support(
                states.float(), fields.number("support_slope", minimum=0), fields.number("support_tube", minimum=0)
            )
        return cls(
            encoder,
            fields.tensor("centres", (None, encoder.config.out_dim)).float(),
            fields.number("lambda", minimum=0),
            fields.text("form", FORMS),
            fields.number("gamma", above=0, maximum=1),
            fields.text("mode", MODES),
            fields.text("env_spec"),
            fields.text("preset", default=""),
            fields.tensor("goal_states", (None, obs_dim), optional=True),
            fields.integer("step", minimum=0, default=0),
            support,
        )


def _finite_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _finite_matrix(value: object, width: int) -> bool:
    """A (k >= 1, width) floating-point tensor of finite values."""
    return (
        isinstance(value, torch.Tensor)
        and value.is_floating_point()
        and value.dim() == 2
        and value.shape[0] >= 1
        and value.shape[1] == width
        and bool(torch.isfinite(value).all())
    )
