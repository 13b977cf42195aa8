"""`--method vae`: a variational autoencoder of the (normalised) observations, a baseline.

The saved encoder is the posterior mean: phi's MLP ends in the mean, and the log-variance head
and the decoder live only here, so the file is the paper's format and the embedding used
downstream is deterministic. Nothing in the loss knows about time: the comparison asks whether
a compressed reconstruction alone gives a distance that counts transitions.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from tdrp_cli.encoder.episodes import EpisodeStates, uniform_batches
from tdrp_cli.encoder.model import ACTIVATIONS, Encoder

if TYPE_CHECKING:
    from tdrp_cli.encoder.fit import FitConfig

BETA = 1.0  # weight of the KL term: the plain VAE (Kingma & Welling), not a beta-VAE variant


def decoder_mlp(dim: int, hidden: tuple[int, ...], obs_dim: int, activation: str) -> nn.Sequential:
    """The encoder's layers mirrored: dim -> hidden[::-1] -> obs_dim."""
    layers: list[nn.Module] = []
    width = dim
    for size in reversed(hidden):
        layers += [nn.Linear(width, size), ACTIVATIONS[activation].torch()]
        width = size
    layers.append(nn.Linear(width, obs_dim))
    return nn.Sequential(*layers)


class VaeObjective:
    """Reconstruction + BETA * KL on states drawn uniformly; an epoch is ceil(states / batch) steps."""

    def __init__(self, encoder: Encoder, batch: int, train: EpisodeStates):
        config = encoder.config
        self.batch = batch
        self.log_var = nn.Linear(encoder.net[-1].in_features, config.dim)  # beside the mean layer
        self.decoder = decoder_mlp(config.dim, config.hidden, config.obs_dim, config.activation)
        self.set_data(train)

    def set_data(self, train: EpisodeStates) -> None:
        self.states = torch.from_numpy(train.states)

    def parameters(self) -> list[nn.Parameter]:
        return [*self.log_var.parameters(), *self.decoder.parameters()]

    def terms(self, encoder: Encoder, obs: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(reconstruction, KL) of each state: squared error summed over dims, KL to N(0, I)."""
        x = encoder.normalise(obs)
        h = encoder.net[:-1](x)
        mean, log_var = encoder.net[-1](h), self.log_var(h)
        z = mean + torch.exp(0.5 * log_var) * noise
        reconstruction = (self.decoder(z) - x).square().sum(dim=1)
        kl = 0.5 * (mean.square() + log_var.exp() - 1.0 - log_var).sum(dim=1)
        return reconstruction, kl

    def _noise(self, rng: np.random.Generator, n: int) -> torch.Tensor:
        return torch.from_numpy(rng.standard_normal((n, self.log_var.out_features), dtype=np.float32))

    def epoch(
        self, model: nn.Module, rng: np.random.Generator, same_length: Callable[[int], int]
    ) -> Iterator[tuple[torch.Tensor, int]]:
        for index in uniform_batches(len(self.states), self.batch, rng, same_length):
            reconstruction, kl = self.terms(model, self.states[index], self._noise(rng, self.batch))
            yield (reconstruction + BETA * kl).sum(), self.batch

    @torch.no_grad()
    def parts(self, encoder: Encoder, states: np.ndarray) -> dict[str, float]:
        """Mean reconstruction and KL over `states`, with fixed noise (comparable across epochs)."""
        obs = torch.from_numpy(np.ascontiguousarray(states, dtype=np.float32))
        reconstruction, kl = self.terms(encoder, obs, self._noise(np.random.default_rng(0), len(obs)))
        return {"reconstruction": float(reconstruction.mean()), "kl": float(kl.mean())}

    def validation(self, encoder: Encoder, val) -> float:
        parts = self.parts(encoder, val.states)
        return parts["reconstruction"] + BETA * parts["kl"]


def build(
    config: FitConfig, train: EpisodeStates, encoder: Encoder, world: int, all_max: Callable[[int], int]
) -> VaeObjective:
    return VaeObjective(encoder, config.batch, train)
