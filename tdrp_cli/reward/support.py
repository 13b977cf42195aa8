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
from threadpoolctl import threadpool_limits

from tdrp_cli.data.reader import Dataset
from tdrp_cli.encoder.model import Encoder
from tdrp_cli.errors import OptionError

# the most logged states a guard keeps (evenly strided over the data, every episode's end kept):
# each distance searches for its nearest logged state, SAC 512 of them per gradient step, at a cost
# that grows with the states kept (Door's demos, a batch of 512: 1.4 ms on its object state and
# 4.1 ms on its whole observation from 5,000 states, 8.4 and 18 ms from all 18,784, beside a
# gradient step of about 21 ms)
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
    # on one BLAS thread: the differences of nearby float32 distances carry the rounding of the
    # distance's products, which differs with the thread count (Lift's demos: 0.28268 on one,
    # 0.28266 on two), and the same `shape --support` would write different reward models
    with threadpool_limits(limits=1):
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


# queries per block of the nearest-neighbour search: its (block, states) matrix stays within 20 MB
# at MAX_SUPPORT_STATES, whatever the batch (`shape --explain` passes a whole dataset)
QUERY_BLOCK = 1024


class NearestLogged:
    """The logged point nearest to each query, by brute force: one BLAS product per block scores
    every logged point by q.p - ||p||^2 / 2 (the squared distance's order, negated, less the
    query's own norm; the norms ride in the product as a last row against a column of ones). At
    SAC's 512 states a batch on Door's 14 object-state columns, scikit-learn's k-d tree took 8
    times as long on the demos' states, and its brute force pays about 1 ms of checks a call, more
    than a PPO step's 8 states cost here (bench/bench_reward.py). The scores are float32, about
    the points' mean (on Door's demos, uncentred, a query on a logged state picked a neighbour
    0.0017 away, 1 query in 20,000; centred, every pick was the k-d tree's), and the distance to
    the point picked is float64."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = np.asarray(points, dtype=np.float64)
        self.centre = self.points.mean(axis=0) if len(points) else np.zeros(self.points.shape[1])
        centred = (self.points - self.centre).astype(np.float32)
        half_norms = 0.5 * np.einsum("ij,ij->i", centred, centred)
        self.scorer = np.ascontiguousarray(np.vstack([centred.T, -half_norms[None, :]]))

    def __call__(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance to the nearest logged point, its index) per query."""
        queries = np.asarray(queries, dtype=np.float64)
        centred = (queries - self.centre).astype(np.float32)
        ones = np.ones((len(queries), 1), dtype=np.float32)
        index = np.empty(len(queries), dtype=np.int64)
        for start in range(0, len(queries), QUERY_BLOCK):
            chunk = centred[start : start + QUERY_BLOCK]
            index[start : start + len(chunk)] = (np.hstack([chunk, ones[: len(chunk)]]) @ self.scorer).argmax(axis=1)
        off = np.linalg.norm(queries - self.points[index], axis=1)
        return off, index


class SupportGuard:
    """D from d for a batch of states: the logged states' normalised points to search, their
    distances computed once (the encoder is frozen between reward models)."""

    def __init__(self, support: Support, encoder: Encoder, distance) -> None:
        states = support.states.float().numpy()
        self.normalise = normaliser(encoder)
        self.nearest = NearestLogged(self.normalise(states))
        self.slope, self.tube = float(support.slope), float(support.tube)
        self.logged = distance(states)

    def __call__(self, obs: np.ndarray, distance: np.ndarray) -> np.ndarray:
        if len(obs) == 0:
            return distance
        off, nearest = self.nearest(self.normalise(obs))
        # how much of the floor holds: none within the tube, all beyond twice its radius
        held = np.clip(off / self.tube - 1.0, 0.0, 1.0) if self.tube > 0 else (off > 0).astype(np.float64)
        floor = np.maximum(self.logged[nearest] - distance, 0.0)
        return distance + held * floor + self.slope * np.maximum(off - self.tube, 0.0)
