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


def band_offsets(step: int) -> torch.Tensor:
    return torch.arange(1, 2 * step + 1)


def banded_loss(z: torch.Tensor, valid: torch.Tensor, anchors: int, step: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 2 over windows.

    z: (B, W, d) embeddings of W consecutive states per window, W = anchors + 2*step;
    valid: (B, W) bool, False past the episode's end. Anchors are the first `anchors` states.
    Returns (sum of per-anchor losses, number of anchors that count).
    """
    offsets = band_offsets(step).to(z.device)
    index = torch.arange(anchors, device=z.device)[:, None] + offsets[None, :]  # (L, 2*step)
    anchor_z = z[:, :anchors, None, :]  # (B, L, 1, d)
    # slices rather than a gather: the backward of a gather is a scatter-add, whose order (and so
    # the trained weights) varies from run to run on several threads
    other_z = torch.stack([z[:, k : k + anchors] for k in range(1, 2 * step + 1)], dim=2)  # (B, L, 2*step, d)
    dist = torch.linalg.vector_norm(anchor_z - other_z, dim=-1)  # (B, L, 2*step)
    pair_valid = valid[:, index] & valid[:, :anchors, None]
    positive = (offsets <= step)[None, None, :] & pair_valid
    negative = (offsets > step)[None, None, :] & pair_valid
    per_pair = torch.where(positive, dist, torch.zeros_like(dist))
    per_pair = per_pair + torch.where(negative, torch.clamp(MARGIN - dist, min=0.0), torch.zeros_like(dist))
    counts = positive[..., 0]  # an anchor counts when its first positive exists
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
