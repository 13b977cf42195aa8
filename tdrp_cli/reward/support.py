"""The logged data's support, as a guard on a learned distance.

A learned distance is constrained only where the data has transitions; off the data it
extrapolates, and a policy that maximises the shaped reward finds wherever the extrapolation
falls. On robosuite Door, SAC parked the gripper 85 cm from the handle, where no demo goes, at
49% of its start's distance (bench/ROBOSUITE.md). The guard leaves the distance as it is within
the data's tube and, outside it, rates a state no better than the logged state nearest to it,
plus a slope for how far off the data it is:

    D(s) = d(s) + w(r) * max(d(b) - d(s), 0) + slope * max(r - tube, 0),  w(r) = clip(r / tube - 1, 0, 1)

with b the logged state nearest to s in the encoder's normalised observation space (the columns
it ignores left out), r its distance from s, and `tube` the logged states' own spacing (the 90th
percentile of each one's distance to the nearest other). Within the tube D = d, so the data's
gradient is kept whole; beyond twice its radius the floor d(b) holds in full and the way back to
the data is downhill. (A floor applied everywhere, tube 0, makes every logged state a dimple: the
nearest one's distance is flat over its neighbourhood while the slope rises away from it: on
four generated mazes steepest descent at rest then reached the goal from 4% of the free space.)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from tdrp_cli.data.reader import Dataset
from tdrp_cli.encoder.model import Encoder
from tdrp_cli.errors import OptionError

# the most logged states a guard keeps (evenly strided over the data, every episode's end kept):
# each distance queries its nearest neighbour, SAC 512 of them per gradient step, and the query's
# cost grows with the states kept (on Door's 18,662 demo states: 33 ms per SAC batch on its object
# state, 146 ms on its whole observation, beside a 56 ms gradient step; bench/bench_reward.py)
MAX_SUPPORT_STATES = 5_000


# the quantile of the logged states' spacing (each one's distance to the nearest other) taken as
# the tube's radius: most of the data lies within it of another logged state
TUBE_QUANTILE = 90


@dataclass(frozen=True)
class Support:
    """Logged states (raw observations); the tube's radius, in normalised units, within which
    the distance is left as it is; and the slope, in distance units per normalised unit, at which
    a state beyond it is rated worse than the nearest logged state."""

    states: torch.Tensor  # (N, obs_dim) float32
    slope: float
    tube: float

    def __post_init__(self) -> None:
        for name in ("slope", "tube"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise OptionError(f"support {name} {value!r}: must be a finite number >= 0")

    def describe(self) -> dict:
        return {"states": int(self.states.shape[0]), "slope": float(self.slope), "tube": float(self.tube)}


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
    changes, moves, normalise = [], [], normaliser(encoder)
    for e in range(data.num_episodes):
        states = data.episode_states(e)
        if len(states) < 2:
            continue
        changes.append(np.abs(np.diff(distance(states))))
        moves.append(np.linalg.norm(np.diff(normalise(states), axis=0), axis=1))
    if not changes:
        raise OptionError(f"{data.shards[0]}: no episode has two states to measure the distance's slope on")
    change, move = np.concatenate(changes), np.concatenate(moves)
    moved = move > 1e-9
    return float(np.median(change[moved] / move[moved])) if moved.any() else 0.0


def tube_radius(encoder: Encoder, states: np.ndarray) -> float:
    """The TUBE_QUANTILE-th percentile of each logged state's distance to the nearest other one
    (normalised; duplicates count as one state)."""
    from sklearn.neighbors import NearestNeighbors  # here: its import would cost every command's start-up

    points = np.unique(normaliser(encoder)(states), axis=0)
    if len(points) < 2:
        return 0.0
    spacing = NearestNeighbors(n_neighbors=2).fit(points).kneighbors(points)[0][:, 1]
    return float(np.percentile(spacing, TUBE_QUANTILE))


def normaliser(encoder: Encoder) -> Callable[[np.ndarray], np.ndarray]:
    """Encoder.normalise in numpy, only the columns the encoder reads: the same arithmetic, without
    torch's dispatch, which costs more than it for the few states of a PPO step."""
    read = encoder.obs_keep.numpy() > 0
    columns, mean, std = np.flatnonzero(read), encoder.obs_mean.numpy()[read], encoder.obs_std.numpy()[read]
    return lambda obs: (np.asarray(obs, dtype=np.float32)[:, columns] - mean) / std


# up to this many columns read, a k-d tree finds the nearest logged state; beyond, brute force (as
# scikit-learn's own rule has it). The tree is queried directly: NearestNeighbors' checks cost about
# 1 ms a call, more than the 8 states of a PPO step take (bench/bench_reward.py)
TREE_COLUMNS = 15


class SupportGuard:
    """D from d for a batch of states: a nearest-neighbour index over the logged states, their
    distances computed once (the encoder is frozen between reward models)."""

    def __init__(self, support: Support, encoder: Encoder, distance) -> None:
        from sklearn.neighbors import KDTree, NearestNeighbors  # here: its import costs every command's start-up

        states = support.states.float().numpy()
        self.normalise = normaliser(encoder)
        points = self.normalise(states)
        self.slope, self.tube = float(support.slope), float(support.tube)
        if points.shape[1] <= TREE_COLUMNS:
            self.query = KDTree(points).query
        else:
            self.query = NearestNeighbors(n_neighbors=1, algorithm="brute").fit(points).kneighbors
        self.logged = distance(states)

    def __call__(self, obs: np.ndarray, distance: np.ndarray) -> np.ndarray:
        if len(obs) == 0:
            return distance
        off, nearest = self.query(self.normalise(obs))
        off = off[:, 0]
        # how much of the floor holds: none within the tube, all beyond twice its radius
        held = np.clip(off / self.tube - 1.0, 0.0, 1.0) if self.tube > 0 else (off > 0).astype(np.float64)
        floor = np.maximum(self.logged[nearest[:, 0]] - distance, 0.0)
        return distance + held * floor + self.slope * np.maximum(off - self.tube, 0.0)
