"""The paper's Eq. 2, computed in a banded form.

Per anchor s_t of an episode s_0..s_T: the sum over positives s_{t+1..t+step} of
||phi(s_t) - phi(s+)||, plus the sum over negatives s_{t+step+1..t+2*step} of
max(0, 1 - ||phi(s_t) - phi(s-)||), only within the episode; the loss is the mean over anchors
that have at least one positive (every t < T).

Rather than one forward pass per (anchor, sample) pair, a window of consecutive states is encoded
once and the 2*step offsets of every anchor are read off it as a band.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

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
