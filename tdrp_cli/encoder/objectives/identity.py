"""`--method identity`: the normalised observations themselves, a baseline that trains nothing.

It still writes an encoder file (the identity encoder with the data's normaliser), so goals,
shaping and evaluation compare it with the trained methods through the same code.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np
    import torch

    from tdrp_cli.encoder.episodes import EpisodeStates
    from tdrp_cli.encoder.fit import FitConfig
    from tdrp_cli.encoder.model import Encoder


class Untrained:
    """No loss, no steps; only the normaliser comes from the data."""

    def set_data(self, train: EpisodeStates) -> None:
        pass

    def parameters(self) -> list[torch.nn.Parameter]:
        return []

    def epoch(
        self, model: torch.nn.Module, rng: np.random.Generator, same_length: Callable[[int], int]
    ) -> Iterator[tuple[torch.Tensor, int]]:
        return iter(())

    def validation(self, encoder: torch.nn.Module, val: EpisodeStates) -> float:
        return float("nan")


def build(
    config: FitConfig, train: EpisodeStates, encoder: Encoder, world: int, all_max: Callable[[int], int]
) -> Untrained:
    return Untrained()
