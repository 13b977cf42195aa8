"""Logged episodes packed for training: s_0..s_T of each, concatenated, and what the sampled
objectives draw from them: uniform batches of states (qrl, vae, contrastive), the states that
have a successor, the size of one logged transition, and windows of consecutive states (mlr,
dreamer). The logged actions ride along, row for row, where the data has them (mlr and dreamer
read them)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import torch

from tdrp_cli.data.reader import Dataset, episode_offsets


@dataclass(frozen=True)
class EpisodeStates:
    """s_0..s_T of every episode, concatenated (each episode's steps, then its final obs).

    `actions`, where known, is aligned with `states` row for row: row i holds the action taken in
    state i (a_t for s_t, t < T). The final state s_T of each episode has no action: its row is
    zeros, not an action, and an objective must read only the rows `transition_starts()` gives
    (the states that have a successor). None where the caller has no actions (online training,
    hand-built data): the objectives then use states alone."""

    states: np.ndarray  # (sum(T+1), obs_dim)
    starts: np.ndarray  # (E,)
    sizes: np.ndarray  # (E,) T+1 states each
    source: np.ndarray  # (E,) episode index in the dataset
    success: np.ndarray | None = None  # (E,) bool, where known
    actions: np.ndarray | None = None  # (sum(T+1), action_dim) float32; each episode's last row zeros

    def __post_init__(self) -> None:
        if self.actions is not None and (self.actions.ndim != 2 or len(self.actions) != len(self.states)):
            raise ValueError(f"actions {self.actions.shape} must have one row per state ({len(self.states)})")

    @classmethod
    def from_dataset(cls, data: Dataset, episodes: np.ndarray) -> EpisodeStates:
        sizes = data.episode_lengths[episodes] + 1
        states = np.empty((int(sizes.sum()), data.obs.shape[1]), np.float32)
        actions = np.empty((len(states), data.actions.shape[1]), np.float32)
        starts = episode_offsets(sizes)
        for at, e in zip(starts.tolist(), episodes.tolist(), strict=True):
            n = int(data.episode_lengths[e])
            states[at : at + n] = data.obs[data.episode_slice(e)]
            states[at + n] = data.final_obs[e]
            actions[at : at + n] = data.actions[data.episode_slice(e)]
            actions[at + n] = 0.0  # s_T: no action taken
        success = data.episode_success[episodes].astype(bool)
        return cls(states, starts, sizes.astype(np.int64), episodes, success, actions)

    def __len__(self) -> int:
        return len(self.sizes)

    def episode(self, i: int) -> np.ndarray:
        return self.states[self.starts[i] : self.starts[i] + self.sizes[i]]

    def varying_columns(self) -> np.ndarray:
        """(obs_dim,) bool: whether the column changes within some episode."""
        if not len(self.states):
            return np.zeros(self.states.shape[1], bool)
        starts = self.starts.astype(np.int64)
        spread = np.maximum.reduceat(self.states, starts, axis=0) - np.minimum.reduceat(self.states, starts, axis=0)
        return (spread > 0).any(axis=0)

    def episode_end(self) -> np.ndarray:
        """(N,) one past the last state of each state's episode."""
        return np.repeat(self.starts + self.sizes, self.sizes)

    def transition_starts(self) -> np.ndarray:
        """Index of every state that has a successor in its episode (s_t with t < T)."""
        return np.flatnonzero(np.arange(len(self.states)) < self.episode_end() - 1)

    def transition_scale(self, starts: np.ndarray) -> torch.Tensor:
        """Per dimension, the std of one logged transition s_{t+1} - s_t over `starts`
        (from `transition_starts`, which must not be empty)."""
        moves = self.states[starts + 1] - self.states[starts]
        return torch.from_numpy(moves.std(axis=0)).float()


class Windows:
    """Every window of at most `length` consecutive states inside one episode: its first state
    (index in the concatenated states) and its length (`length`, or the whole episode if shorter),
    so short episodes neither fail a fit nor drop out of it.

    `rows` pads a batch to `length` (`trim=False`: a model with one position per step, as mlr's
    positional table) or to the batch's longest window (`trim=True`: a recurrent model, as
    dreamer's, which need not run the padding)."""

    def __init__(self, data: EpisodeStates, length: int, trim: bool = False):
        lengths = np.minimum(data.sizes, length)
        counts = data.sizes - lengths + 1
        episode = np.repeat(np.arange(len(data)), counts)
        offset = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
        self.starts = torch.from_numpy(data.starts[episode] + offset)
        self.lengths = torch.from_numpy(lengths[episode])
        self.length, self.trim = length, trim

    def __len__(self) -> int:
        return len(self.starts)

    def rows(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, L) state indices of the windows `index` and whether each step holds a state (the
        padding, after a window's last state, repeats its first and is marked False)."""
        width = int(self.lengths[index].max()) if self.trim else self.length
        position = torch.arange(width)
        valid = position < self.lengths[index, None]
        return self.starts[index, None] + position * valid, valid


def uniform_batches(
    count: int, batch: int, rng: np.random.Generator, same_length: Callable[[int], int]
) -> Iterator[torch.Tensor]:
    """An epoch of a sampled objective: ceil(count / batch) batches of indices drawn uniformly
    from `count` states (as many on every rank as `same_length` allows)."""
    for _ in range(same_length(max(1, int(np.ceil(count / batch))))):
        yield torch.from_numpy(rng.integers(count, size=batch))
