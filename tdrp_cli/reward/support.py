"""The logged data's support, as a guard on a learned distance.

A learned distance is constrained only where the data has transitions; off the data it
extrapolates, and a policy that maximises the shaped reward finds wherever the extrapolation
falls. On robosuite Door, SAC parked the gripper 85 cm from the handle, where no demo goes, at
49% of its start's distance (bench/ROBOSUITE.md). The guard rates a state no better than the
logged state nearest to it, plus a slope for how far off the data it is:

    D(s) = max(d(s), d(b(s))) + slope * ||n(s) - n(b(s))||

with b(s) the nearest logged state in the encoder's normalised observation space n (the columns
it ignores left out), so on the data D = d, and off it the way back to the data is downhill.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from tdrp_cli.data.reader import Dataset
from tdrp_cli.encoder.model import Encoder
from tdrp_cli.errors import OptionError

# the most logged states a guard keeps (evenly strided over the data, every episode's end kept):
# each distance queries its nearest neighbour, SAC 512 of them per gradient step, and the query's
# cost grows with the states kept (bench/bench_reward.py: at 20,000, 33 ms per SAC batch on Door's
# object state, 146 ms on its whole observation, beside a 56 ms gradient step)
MAX_SUPPORT_STATES = 5_000


@dataclass(frozen=True)
class Support:
    """Logged states (raw observations) and the slope, in distance units per normalised unit,
    at which a state off them is rated worse than the nearest of them."""

    states: torch.Tensor  # (N, obs_dim) float32
    slope: float

    def __post_init__(self) -> None:
        if not (isinstance(self.slope, (int, float)) and np.isfinite(self.slope) and self.slope >= 0):
            raise OptionError(f"support slope {self.slope!r}: must be a finite number >= 0")

    def describe(self) -> dict:
        return {"states": int(self.states.shape[0]), "slope": float(self.slope)}


def support_states(data: Dataset, limit: int = MAX_SUPPORT_STATES) -> np.ndarray:
    """Every state of `data` (s_0..s_T of each episode), or `limit` of them evenly strided with
    every final state kept (where the goal is, the guard needs the data's lowest distances)."""
    if data.num_episodes == 0:
        raise OptionError(f"{data.shards[0] if data.shards else 'support data'}: no episodes")
    finals = data.final_obs.astype(np.float32)
    steps = data.obs.astype(np.float32)
    room = max(limit - len(finals), 0)
    if len(steps) > room:
        steps = steps[np.linspace(0, len(steps) - 1, room).astype(np.int64)] if room else steps[:0]
    return np.concatenate([steps, finals])[: max(limit, len(finals))]


def on_data_slope(distance, encoder: Encoder, data: Dataset) -> float:
    """The median, over consecutive logged states, of |d(s') - d(s)| / ||n(s') - n(s)||: how much
    the distance changes per normalised unit along the data. Off the data the guard charges as
    much as moving along it earns, so leaving the data never pays."""
    changes, moves = [], []
    for e in range(data.num_episodes):
        states = data.episode_states(e)
        if len(states) < 2:
            continue
        changes.append(np.abs(np.diff(distance(states))))
        moves.append(np.linalg.norm(np.diff(normalised(encoder, states), axis=0), axis=1))
    if not changes:
        raise OptionError(f"{data.shards[0]}: no episode has two states to measure the distance's slope on")
    change, move = np.concatenate(changes), np.concatenate(moves)
    moved = move > 1e-9
    return float(np.median(change[moved] / move[moved])) if moved.any() else 0.0


def normalised(encoder: Encoder, obs: np.ndarray) -> np.ndarray:
    """The encoder's normalised observations, only the columns it reads."""
    with torch.no_grad():
        n = encoder.normalise(torch.as_tensor(np.asarray(obs), dtype=torch.float32)).numpy()
    return n[:, encoder.obs_keep.numpy() > 0]


class SupportGuard:
    """D from d for a batch of states: a nearest-neighbour index over the logged states, their
    distances computed once (the encoder is frozen between reward models)."""

    def __init__(self, support: Support, encoder: Encoder, distance) -> None:
        from sklearn.neighbors import NearestNeighbors  # here: its import would cost every command's start-up

        states = support.states.float().numpy()
        self.encoder = encoder
        self.slope = float(support.slope)
        self.index = NearestNeighbors(n_neighbors=1).fit(normalised(encoder, states))
        self.logged = distance(states)

    def __call__(self, obs: np.ndarray, distance: np.ndarray) -> np.ndarray:
        if len(obs) == 0:
            return distance
        off, nearest = self.index.kneighbors(normalised(self.encoder, obs))
        return np.maximum(distance, self.logged[nearest[:, 0]]) + self.slope * off[:, 0]
