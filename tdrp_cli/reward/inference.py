"""The encoder's forward pass in numpy, for the reward wrapper's small batches.

Shaping runs once per vector step on a handful of observations; there torch's per-op dispatch
costs more than the arithmetic (measured: 131 us a call in torch, 37 us in numpy, for 8 maze
observations through 256-256-32). The weights are frozen when the reward model is made; the
normaliser is folded into the first layer.
"""

from __future__ import annotations

import numpy as np
import torch

from tdrp_cli.encoder.model import ACTIVATIONS, Encoder


class FrozenDistance:
    """min_k ||phi(s) - c_k|| with phi's weights copied out of torch."""

    def __init__(self, encoder: Encoder, centres: torch.Tensor):
        with torch.no_grad():
            # Encoder.normalise folded into the first layer, in its order: divided by std, then masked
            mean, std, keep = encoder.obs_mean.double(), encoder.obs_std.double(), encoder.obs_keep.double()
            layers = [m for m in encoder.net.modules() if isinstance(m, torch.nn.Linear)]
            if not layers:  # the identity encoder: phi(s) = (s - mean) / std, masked
                weights = [(torch.diag(1.0 / std * keep), -mean / std * keep)]
            else:
                first = layers[0].weight.double() / std * keep
                weights = [(first, layers[0].bias.double() - first @ mean)]
                weights += [(layer.weight.double(), layer.bias.double()) for layer in layers[1:]]
            self.layers = [(w.T.float().numpy().copy(), b.float().numpy().copy()) for w, b in weights]
            self.centres = centres.float().numpy().copy()
        self.centre_norms = (self.centres**2).sum(axis=1)
        self.activation = ACTIVATIONS[encoder.config.activation].numpy

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        h = np.asarray(obs, dtype=np.float32)
        for k, (weight, bias) in enumerate(self.layers):
            h = h @ weight + bias
            if k < len(self.layers) - 1:
                h = self.activation(h)
        # centred per row would cost more than it saves here: embeddings are O(10), distances O(1)
        squared = (h**2).sum(axis=1, keepdims=True) + self.centre_norms - 2.0 * h @ self.centres.T
        return np.sqrt(np.maximum(squared.min(axis=1), 0.0)).astype(np.float64)
