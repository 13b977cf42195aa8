"""`--method tdrp`: the paper's Eq. 2, computed in a banded form.

Per anchor s_t of an episode s_0..s_T: the sum over positives s_{t+1..t+step} of
||phi(s_t) - phi(s+)||, plus the sum over negatives s_{t+step+1..t+2*step} of
max(0, 1 - ||phi(s_t) - phi(s-)||), only within the episode; the loss is the mean over anchors
that have at least one positive (every t < T).

Rather than one forward pass per (anchor, sample) pair, a window of consecutive states is encoded
once and the 2*step offsets of every anchor are read off it as a band.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from tdrp_cli.encoder.episodes import EpisodeStates

if TYPE_CHECKING:
    from tdrp_cli.encoder.fit import FitConfig
    from tdrp_cli.encoder.model import Encoder

MARGIN = 1.0


def _bands(anchors: int, width: int, step: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """(L, W) masks of each anchor's positives (offset 1..step) and negatives (step+1..2*step)."""
    offset = torch.arange(width, device=device)[None, :] - torch.arange(anchors, device=device)[:, None]
    return (offset >= 1) & (offset <= step), (offset > step) & (offset <= 2 * step)


def banded_loss(z: torch.Tensor, valid: torch.Tensor, anchors: int, step: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 2 over windows.

    z: (B, W, d) embeddings of W consecutive states per window, W = anchors + 2*step;
    valid: (B, W) bool, False outside the episode. Anchors are the first `anchors` states.
    Returns (sum of per-anchor losses, number of anchors that count).

    Distances come from one batched matrix product per window (||a||^2 + ||b||^2 - 2 a.b, the
    window centred first so that the subtraction loses no precision), so the cost is a few
    (L, W) matrices instead of an (L, 2*step, d) tensor of differences.
    """
    width = z.shape[1]
    centred = z - z.mean(dim=1, keepdim=True)
    squares = (centred * centred).sum(dim=-1)  # (B, W)
    gram = torch.bmm(centred[:, :anchors], centred.transpose(1, 2))  # (B, L, W)
    dist = torch.sqrt((squares[:, :anchors, None] + squares[:, None, :] - 2 * gram).clamp(min=1e-12))
    positive, negative = _bands(anchors, width, step, z.device)
    pair_valid = valid[:, :anchors, None] & valid[:, None, :]
    positive = positive[None] & pair_valid
    negative = negative[None] & pair_valid
    zero = torch.zeros((), dtype=z.dtype, device=z.device)
    per_pair = torch.where(positive, dist, zero) + torch.where(negative, torch.clamp(MARGIN - dist, min=0.0), zero)
    counts = positive[:, :, :].any(dim=-1)  # an anchor counts when it has a positive in its episode
    return per_pair.sum(), counts.sum()


@dataclass(frozen=True)
class WindowPlan:
    """One pass over the data: windows whose anchors cover every state exactly once."""

    starts: np.ndarray  # (M,) global index of each window's first state (may precede its episode)
    firsts: np.ndarray  # (M,) first state of that window's episode
    ends: np.ndarray  # (M,) one past the last state of that window's episode

    def __len__(self) -> int:
        return len(self.starts)

    def take(self, order: np.ndarray) -> WindowPlan:
        return WindowPlan(self.starts[order], self.firsts[order], self.ends[order])

    def index(self, width: int) -> tuple[np.ndarray, np.ndarray]:
        """(M, width) state indices of the windows and their validity (inside the episode)."""
        index = self.starts[:, None] + np.arange(width)[None, :]
        valid = (index >= self.firsts[:, None]) & (index < self.ends[:, None])
        return np.clip(index, self.firsts[:, None], self.ends[:, None] - 1), valid


def plan_windows(
    episode_starts: np.ndarray, episode_sizes: np.ndarray, anchors: int, rng: np.random.Generator | None = None
) -> WindowPlan:
    """Cut each episode (of `sizes` states) into runs of `anchors` anchors. With `rng`, each
    episode gets a random phase, so successive epochs pair states across different windows."""
    starts, firsts, ends = [], [], []
    for first, size in zip(episode_starts.tolist(), episode_sizes.tolist(), strict=True):
        phase = int(rng.integers(anchors)) if rng is not None else 0
        cuts = first + np.arange(-phase, size - 1, anchors)
        starts.append(cuts)
        firsts.append(np.full(len(cuts), first))
        ends.append(np.full(len(cuts), first + size))
    if not starts:
        empty = np.zeros(0, np.int64)
        return WindowPlan(empty, empty, empty)
    return WindowPlan(*(np.concatenate(x).astype(np.int64) for x in (starts, firsts, ends)))


def window_loss(
    encoder: torch.nn.Module, states: torch.Tensor, plan: WindowPlan, anchors: int, step: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Encode each window of `plan` once and return (sum of Eq. 2 over its anchors, anchors)."""
    width = anchors + 2 * step
    index, valid = plan.index(width)
    z = encoder(states[torch.from_numpy(index)].reshape(-1, states.shape[1])).reshape(len(plan), width, -1)
    return banded_loss(z, torch.from_numpy(valid), anchors, step)


def mean_loss(
    encoder: torch.nn.Module, episodes: EpisodeStates, step: int, anchors: int, windows_per_batch: int = 16
) -> torch.Tensor:
    """Eq. 2 averaged over every anchor of `episodes`, in the banded form (differentiable)."""
    plan = plan_windows(episodes.starts, episodes.sizes, anchors)
    states = torch.from_numpy(episodes.states)
    total, count = torch.zeros(()), torch.zeros((), dtype=torch.long)
    for first in range(0, len(plan), windows_per_batch):
        batch = plan.take(np.arange(first, min(first + windows_per_batch, len(plan))))
        loss_sum, counted = window_loss(encoder, states, batch, anchors, step)
        total, count = total + loss_sum, count + counted
    return total / count.clamp(min=1)


class TdrpObjective:
    """The paper's Eq. 2: an epoch makes every state an anchor once, in windows of its episode."""

    def __init__(self, config: FitConfig, train: EpisodeStates, all_max: Callable[[int], int]):
        self.config, self.all_max = config, all_max
        self.set_data(train)

    def set_data(self, train: EpisodeStates) -> None:
        self.train = train
        self.anchors = self.config.anchors_per_window(self.all_max(int(train.sizes.max())))
        self.windows_per_batch = max(1, self.config.batch // self.anchors)
        self.states = torch.from_numpy(train.states)

    def parameters(self) -> list[torch.nn.Parameter]:
        return []

    def epoch(
        self, model: torch.nn.Module, rng: np.random.Generator, same_length: Callable[[int], int]
    ) -> Iterator[tuple[torch.Tensor, int]]:
        plan = plan_windows(self.train.starts, self.train.sizes, self.anchors, rng)
        plan = plan.take(rng.permutation(len(plan))[: same_length(len(plan))])
        for first in range(0, len(plan), self.windows_per_batch):
            batch = plan.take(np.arange(first, min(first + self.windows_per_batch, len(plan))))
            loss_sum, anchors = window_loss(model, self.states, batch, self.anchors, self.config.step)
            if int(anchors):
                yield loss_sum, int(anchors)

    @torch.no_grad()
    def validation(self, encoder: torch.nn.Module, val: EpisodeStates) -> float:
        return float(mean_loss(encoder, val, self.config.step, self.anchors, self.windows_per_batch))


def build(
    config: FitConfig, train: EpisodeStates, encoder: Encoder, world: int, all_max: Callable[[int], int]
) -> TdrpObjective:
    return TdrpObjective(config, train, all_max)
