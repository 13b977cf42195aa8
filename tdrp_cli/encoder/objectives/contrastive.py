"""`--method contrastive`: CURL-style InfoNCE on noise-augmented states, a baseline.

Two views of each state in a batch (Gaussian noise, per dimension NOISE_SCALE times the size
of one logged transition) must pick each other out among the batch's other states, scored by a
bilinear similarity z_a^T W z_p with a learned W (Laskin et al. 2020). The embedding becomes
invariant at the scale of a few transitions and tells apart states further off, but, as with the
VAE, nothing in the loss counts transitions.

Unlike CURL the key encoder is phi itself, with gradients through both views: a momentum encoder
stabilises keys that move with an RL agent's updates, which a fixed dataset does not need. W
lives only here; the saved encoder is phi alone, in the paper's file format.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tdrp_cli.encoder.episodes import EpisodeStates, uniform_batches
from tdrp_cli.errors import DatasetError

if TYPE_CHECKING:
    from tdrp_cli.encoder.fit import FitConfig
    from tdrp_cli.encoder.model import Encoder

NOISE_SCALE = 3.0  # views differ by about this many transitions, per dimension
VALIDATION_BATCHES = 4


class ContrastiveObjective:
    """InfoNCE over batches of states drawn uniformly; an epoch is ceil(states / batch) steps."""

    def __init__(self, dim: int, batch: int, train: EpisodeStates):
        self.batch = batch
        self.W = nn.Parameter(torch.eye(dim))  # starts as the dot product
        self.set_data(train)

    def set_data(self, train: EpisodeStates) -> None:
        self.states = torch.from_numpy(train.states)
        starts = train.transition_starts()
        if len(starts) == 0:
            raise DatasetError("--method contrastive needs episodes of at least one transition")
        self.noise_scale = NOISE_SCALE * train.transition_scale(starts)

    def parameters(self) -> list[nn.Parameter]:
        return [self.W]

    def loss_sum(self, model: nn.Module, states: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        """Cross-entropy of each anchor's own positive among the batch's, summed over the batch."""
        noise = torch.from_numpy(rng.standard_normal((2, *states.shape), dtype=np.float32)) * self.noise_scale
        z_a, z_p = model(torch.cat([states + noise[0], states + noise[1]])).chunk(2)
        return F.cross_entropy(z_a @ self.W @ z_p.T, torch.arange(len(states)), reduction="sum")

    def epoch(
        self, model: nn.Module, rng: np.random.Generator, same_length: Callable[[int], int]
    ) -> Iterator[tuple[torch.Tensor, int]]:
        for index in uniform_batches(len(self.states), self.batch, rng, same_length):
            yield self.loss_sum(model, self.states[index], rng), self.batch

    @torch.no_grad()
    def validation(self, encoder: nn.Module, val) -> float:
        """Mean InfoNCE on a fixed sample of held-out batches of the training batch size."""
        states = torch.from_numpy(val.states)
        rng = np.random.default_rng(0)
        total = 0.0
        for _ in range(VALIDATION_BATCHES):
            index = torch.from_numpy(rng.integers(len(states), size=self.batch))
            total += float(self.loss_sum(encoder, states[index], rng)) / self.batch
        return total / VALIDATION_BATCHES


def build(
    config: FitConfig, train: EpisodeStates, encoder: Encoder, world: int, all_max: Callable[[int], int]
) -> ContrastiveObjective:
    return ContrastiveObjective(encoder.config.out_dim, config.batch, train)
