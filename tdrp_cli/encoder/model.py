"""The encoder network: observation normalisation (from the training data) then an MLP."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import nn


class Activation(NamedTuple):
    """One activation, as a torch module for training and as numpy for the reward's inference
    (tdrp_cli.reward.inference): side by side, so the two cannot drift apart."""

    torch: type[nn.Module]
    numpy: Callable[[np.ndarray], np.ndarray]


def _numpy_silu(h: np.ndarray) -> np.ndarray:
    from scipy.special import expit  # here: scipy's import costs every command's start-up, most never need it

    return h * expit(h)


ACTIVATIONS = {
    "relu": Activation(nn.ReLU, lambda h: np.maximum(h, 0.0)),
    "silu": Activation(nn.SiLU, _numpy_silu),
    "elu": Activation(nn.ELU, lambda h: np.where(h > 0, h, np.expm1(np.minimum(h, 0.0)))),
    "tanh": Activation(nn.Tanh, np.tanh),
}


@dataclass(frozen=True)
class EncoderConfig:
    """The shape of phi. `kind="identity"` is the raw-observation baseline (normalised obs)."""

    obs_dim: int
    dim: int = 32
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "silu"
    kind: str = "mlp"
    # observation columns phi does not read: those that never change within a training episode
    # (fit-encoder --ignore-episode-constants); they can only tell episodes apart
    ignored: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in ("mlp", "identity"):
            raise ValueError(f"unknown encoder kind {self.kind!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {self.activation!r}; expected one of {', '.join(ACTIVATIONS)}")
        if self.obs_dim < 1 or self.dim < 1 or any(h < 1 for h in self.hidden):
            raise ValueError("obs_dim, dim and hidden sizes must be >= 1")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        ignored = tuple(sorted({int(i) for i in self.ignored}))
        if any(not 0 <= i < self.obs_dim for i in ignored) or len(ignored) == self.obs_dim:
            raise ValueError(f"ignored columns {list(ignored)} must be some, not all, of 0..{self.obs_dim - 1}")
        object.__setattr__(self, "ignored", ignored)

    @property
    def out_dim(self) -> int:
        return self.obs_dim if self.kind == "identity" else self.dim

    def to_dict(self) -> dict:
        """As saved in files and hashed into fingerprints; `ignored` only where some column is, so
        an encoder that ignores none is recorded, and fingerprinted, as before the field existed."""
        record = {**asdict(self), "hidden": list(self.hidden), "ignored": list(self.ignored)}
        return record if self.ignored else {k: v for k, v in record.items() if k != "ignored"}


class Encoder(nn.Module):
    """phi(s) = MLP((s - mean) / std), the ignored columns zeroed. The normaliser lives in buffers,
    so it is saved with it; which columns are ignored is part of the config."""

    def __init__(self, config: EncoderConfig):
        super().__init__()
        self.config = config
        self.register_buffer("obs_mean", torch.zeros(config.obs_dim))
        self.register_buffer("obs_std", torch.ones(config.obs_dim))
        keep = torch.ones(config.obs_dim)
        keep[list(config.ignored)] = 0.0
        self.register_buffer("obs_keep", keep, persistent=False)  # from the config, never saved
        if config.kind == "identity":
            self.net: nn.Module = nn.Identity()
        else:
            layers: list[nn.Module] = []
            width = config.obs_dim
            for hidden in config.hidden:
                layers += [nn.Linear(width, hidden), ACTIVATIONS[config.activation].torch()]
                width = hidden
            layers.append(nn.Linear(width, config.dim))
            self.net = nn.Sequential(*layers)

    def set_normaliser(self, mean: np.ndarray, std: np.ndarray) -> None:
        """Per-dimension mean and std of the training observations; constant dims keep std 1."""
        std = np.where(std < 1e-6, 1.0, std)
        self.obs_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.obs_std.copy_(torch.as_tensor(std, dtype=torch.float32))

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        """(s - mean) / std, then the ignored columns zeroed. Divided, then masked (times 1.0 is
        exact), so an encoder that ignores nothing computes bit for bit what it did before the
        mask existed: goal centres, and the bench caches keyed by them, stay the same."""
        return (obs - self.obs_mean) / self.obs_std * self.obs_keep

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.normalise(obs))

    @torch.no_grad()
    def encode(self, obs: np.ndarray, batch: int = 65536) -> np.ndarray:
        """phi of a (N, obs_dim) array, in batches, as float32 numpy."""
        self.eval()
        out = [
            self(torch.as_tensor(obs[i : i + batch], dtype=torch.float32)).numpy() for i in range(0, len(obs), batch)
        ]
        return np.concatenate(out) if out else np.zeros((0, self.config.out_dim), np.float32)
