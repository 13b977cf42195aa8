"""What the support guard (`shape --support`) costs a reward model's distance, side by side.

Per shape of problem (the maze's 8-d observation, Door's 64-d one read whole, and Door's with only
its 14 object-state columns read, as `--ignore-columns 'robot?_proprio-state*'` leaves it), the
time of one `RewardModel.distance` call without and with a guard of MAX_SUPPORT_STATES logged
states, at the batch PPO's wrapper passes (8 envs) and the one SAC's relabelling passes (512: a
batch of 256 transitions, s and s'). The encoder is the default 256-256-32 MLP with random
weights; the logged states are 50 random walks (trajectories: a k-d tree's cost depends on how the
points lie: on i.i.d. Gaussian points in 14 dimensions it cost 4 times what it costs on walks),
the queries states near them. Then the guard's own search for the nearest logged state
(support.NearestLogged, brute force in one BLAS product) beside scikit-learn's k-d tree, on the
same points and queries (the guard searched with the tree before, up to 15 columns).
Last, what SAC's shaping of a sampled batch costs (a batch of 256 from a replay buffer of
BUFFER_ROWS transitions, shaped by the model at sampling time): every distance computed afresh for
each sample, beside the distance cache (rl/replay.py) in its steady state: every row drawn
before, and one row new since the last sample (an env step adds one). Interleaved rounds, best
of each, this process's CPU time. Runs in `make bench`.
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np
import torch

from tdrp_cli.encoder.model import Encoder, EncoderConfig
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.reward.support import MAX_SUPPORT_STATES, NearestLogged, Support, normaliser, tube_radius

clock = time.process_time
# (name, obs dim, columns the encoder reads)
SHAPES = (("maze", 8, 8), ("Door, whole observation", 64, 64), ("Door, object state", 64, 14))
BATCHES = (8, 512)
BUFFER_ROWS = 100_000
SAC_BATCH = 256


def models(obs_dim: int, read: int, states: int) -> tuple[RewardModel, RewardModel]:
    """An unguarded reward model and the same guarded by `states` random logged states."""
    torch.manual_seed(0)
    encoder = Encoder(EncoderConfig(obs_dim=obs_dim, ignored=tuple(range(read, obs_dim))))
    plain = RewardModel(encoder, torch.randn(8, encoder.config.out_dim), lam=0.1)
    logged = torch.from_numpy(walks(states, obs_dim))
    support = Support(logged, 0.5, tube_radius(encoder, logged.numpy()))
    guarded = RewardModel(encoder, plain.centres, lam=0.1, support=support)
    return plain, guarded


WALKS = 50


def walks(states: int, obs_dim: int, seed: int = 0) -> np.ndarray:
    """`states` states on WALKS random walks of small steps, laid end to end."""
    rng = np.random.default_rng(seed)
    steps = 0.05 * rng.standard_normal((WALKS, -(-states // WALKS), obs_dim))
    return np.cumsum(steps, axis=1).reshape(-1, obs_dim)[:states].astype(np.float32)


def per_call(call, obs: np.ndarray, calls: int) -> float:
    started = clock()
    for _ in range(calls):
        call(obs)
    return (clock() - started) / calls


def best_of(calls: dict, obs: np.ndarray, rounds: int) -> dict[str, float]:
    """Each call's best time per call over interleaved rounds."""
    repeats = max(2000 // len(obs), 5)
    best = dict.fromkeys(calls, np.inf)
    for _ in range(rounds):
        for name, call in calls.items():
            best[name] = min(best[name], per_call(call, obs, repeats))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_reward", description=__doc__)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--states", type=int, default=MAX_SUPPORT_STATES)
    args = parser.parse_args()
    print(f"reward model distance per call, unguarded and guarded by {args.states:,} logged states (CPU time)")
    print(f"{'observation':28s}{'batch':>6s}{'unguarded':>12s}{'guarded':>12s}{'ratio':>8s}")
    rng = np.random.default_rng(0)
    searches = []
    for name, obs_dim, read in SHAPES:
        plain, guarded = models(obs_dim, read, args.states)
        logged = guarded.support.states.numpy()
        for batch in BATCHES:
            obs = (logged[rng.integers(0, len(logged), batch)] + 0.05 * rng.standard_normal((batch, obs_dim))).astype(
                np.float32
            )
            best = best_of({"plain": plain.distance, "guarded": guarded.distance}, obs, args.rounds)
            print(
                f"{name:28s}{batch:6d}{best['plain'] * 1e6:10.0f}us{best['guarded'] * 1e6:10.0f}us"
                f"{best['guarded'] / best['plain']:7.1f}x"
            )
            searches.append((name, batch, normaliser(plain.encoder), logged, obs))
    print("\nnearest logged state per call, the guard's search and scikit-learn's k-d tree (CPU time)")
    print(f"{'observation':28s}{'batch':>6s}{'guard':>12s}{'k-d tree':>12s}{'ratio':>8s}")
    from sklearn.neighbors import KDTree

    for name, batch, normalise, logged, obs in searches:
        points, queries = normalise(logged), normalise(obs)
        best = best_of({"guard": NearestLogged(points), "tree": KDTree(points).query}, queries, args.rounds)
        print(
            f"{name:28s}{batch:6d}{best['guard'] * 1e6:10.0f}us{best['tree'] * 1e6:10.0f}us"
            f"{best['tree'] / best['guard']:7.1f}x"
        )

    print(f"\nSAC's sampled batch of {SAC_BATCH} shaped, per sample: every distance afresh and the cache (CPU time)")
    print(f"{'observation':28s}{'model':>10s}{'afresh':>12s}{'cached':>12s}{'ratio':>8s}")
    for name, obs_dim, read in SHAPES:
        for kind, model in zip(("plain", "guarded"), models(obs_dim, read, args.states), strict=True):
            best = sampled_batch_times(model, obs_dim, args.rounds)
            print(
                f"{name:28s}{kind:>10s}{best['afresh'] * 1e6:10.0f}us{best['cached'] * 1e6:10.0f}us"
                f"{best['afresh'] / best['cached']:7.1f}x"
            )


def sampled_batch_times(model: RewardModel, obs_dim: int, rounds: int, samples: int = 40) -> dict[str, float]:
    """Best time per `sample` over interleaved rounds, with the cache forgotten before each sample
    (afresh) and with one row forgotten before each (cached: a new transition per env step)."""
    from gymnasium import spaces

    from tdrp_cli.rl.replay import ShapedReplayBuffer

    space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    buffer = ShapedReplayBuffer(BUFFER_ROWS, space, spaces.Box(-1, 1, (7,), np.float32), device="cpu")
    states = walks(BUFFER_ROWS + 1, obs_dim, seed=1)
    buffer.observations[:, 0], buffer.next_observations[:, 0] = states[:-1], states[1:]
    buffer.full, buffer.reward_source = True, lambda: model
    np.random.seed(0)
    rows = itertools.count()

    def afresh() -> None:
        buffer.distance_cache.forget()
        buffer.sample(SAC_BATCH)

    def cached() -> None:
        row = next(rows) % BUFFER_ROWS
        buffer.distance_cache.forget(slice(row, row + 1))
        buffer.sample(SAC_BATCH)

    best = {"afresh": np.inf, "cached": np.inf}
    for _ in range(rounds):
        for kind, call in (("afresh", afresh), ("cached", cached)):
            if kind == "cached":  # steady state: every stored row drawn before (each is, batch * ln(T/t) times by T)
                buffer.distance_cache.distances(model, np.arange(BUFFER_ROWS), states[:-1], states[1:])
            started = clock()
            for _ in range(samples):
                call()
            best[kind] = min(best[kind], (clock() - started) / samples)
    return best


if __name__ == "__main__":
    main()
