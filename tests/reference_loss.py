"""A plain implementation of the paper's Eq. 2, one anchor at a time, to check the banded one."""

from __future__ import annotations

import torch


def reference_loss(encoder, episodes: list[torch.Tensor], step: int) -> torch.Tensor:
    """Mean over anchors s_t (t < T) of sum_{k=1..step} ||phi(s_t) - phi(s_{t+k})|| +
    sum_{k=step+1..2*step} max(0, 1 - ||phi(s_t) - phi(s_{t+k})||), within each episode."""
    total, anchors = torch.zeros(()), 0
    for states in episodes:
        last = len(states) - 1
        for t in range(last):
            samples = states[t + 1 : min(t + 2 * step, last) + 1]
            z = encoder(torch.cat([states[t : t + 1], samples]))  # one forward pass per anchor
            for k, z_other in enumerate(z[1:], start=1):
                d = torch.linalg.vector_norm(z[0] - z_other)
                total = total + (d if k <= step else torch.clamp(1.0 - d, min=0.0))
            anchors += 1
    return total / max(anchors, 1)
