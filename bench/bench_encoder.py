"""Encoder benchmarks, measured side by side in one run:

1. loss throughput in (anchor, sample) pairs per second, forward and backward, the banded form
   against a plain per-anchor implementation of Eq. 2 on the same data (goal >= 50x);
2. seconds per epoch of `fit-encoder` training on 1M states at step 50 (goal <= 30 s on 2 cores),
   and the peak memory of the process;
3. the default encoder (qrl) against data size (27k, 100k, 1M states): seconds per gradient step,
   measured, and the whole fit's time at the default 200 epochs, with and without the default bound
   on gradient steps (goal: <= 15 minutes for 1M states on 2 cores), projected from the measured
   step time (a whole 1M fit is too long for `make bench`).
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np
import torch

from tdrp_cli.encoder.fit import EpisodeStates, FitConfig, Trainer
from tdrp_cli.encoder.model import Encoder, EncoderConfig
from tdrp_cli.encoder.objectives.tdrp import mean_loss
from tests.reference_loss import reference_loss  # tests/ is a namespace package from the project root


def synthetic_states(states: int, obs_dim: int, episode_len: int, seed: int = 0) -> EpisodeStates:
    """Random-walk trajectories (smooth, like real observations) of `episode_len` states each."""
    rng = np.random.default_rng(seed)
    flat = np.empty((states, obs_dim), np.float32)
    position = np.zeros(obs_dim, np.float32)
    for first in range(0, states, 65536):  # in pieces, so no temporary outgrows the data itself
        piece = rng.standard_normal((min(65536, states - first), obs_dim), dtype=np.float32) * 0.05
        np.cumsum(piece, axis=0, out=flat[first : first + len(piece)])
        flat[first : first + len(piece)] += position
        position = flat[first + len(piece) - 1].copy()
    sizes = np.full(states // episode_len, episode_len, np.int64)
    starts = np.arange(len(sizes), dtype=np.int64) * episode_len
    return EpisodeStates(flat[: sizes.sum()], starts, sizes, np.arange(len(sizes)))


def pairs_in(episodes: EpisodeStates, step: int) -> int:
    """(anchor, sample) pairs Eq. 2 sums over."""
    total = 0
    for size in episodes.sizes.tolist():
        t = np.arange(size - 1)
        total += int(np.minimum(2 * step, size - 1 - t).sum())
    return total


def bench_loss(step: int, obs_dim: int) -> None:
    torch.manual_seed(0)
    encoder = Encoder(EncoderConfig(obs_dim))
    small = synthetic_states(2 * 300, obs_dim, 300, seed=1)  # the plain form is slow: two episodes
    anchors = FitConfig(method="tdrp", step=step).anchors_per_window(300)

    def banded() -> None:
        encoder.zero_grad()
        mean_loss(encoder, small, step, anchors).backward()

    def plain() -> None:
        encoder.zero_grad()
        episodes = [torch.from_numpy(small.episode(i)) for i in range(len(small))]
        reference_loss(encoder, episodes, step).backward()

    pairs = pairs_in(small, step)
    banded()
    start = time.perf_counter()
    for _ in range(5):
        banded()
    banded_s = (time.perf_counter() - start) / 5
    start = time.perf_counter()
    plain()
    plain_s = time.perf_counter() - start
    print(f"loss, step {step}, {obs_dim}-d obs, MLP 256-256-32, forward + backward, {pairs:,} pairs")
    print(f"  plain Eq. 2 (per anchor)  {pairs / plain_s:12,.0f} pairs/s")
    print(
        f"  banded                    {pairs / banded_s:12,.0f} pairs/s   speed-up {plain_s / banded_s:.0f}x"
        " (goal >= 50x)"
    )


def bench_epoch(states: int, step: int, obs_dim: int, episode_len: int) -> None:
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    data = synthetic_states(states, obs_dim, episode_len)
    trainer = Trainer(FitConfig(method="tdrp", step=step, epochs=1), data, None)
    start = time.perf_counter()
    trainer.train_epoch()
    seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(
        f"epoch, {len(data.states):,} states ({obs_dim}-d, episodes of {episode_len}), step {step}, "
        f"batch 4096 anchors, {torch.get_num_threads()} threads"
    )
    print(f"  {seconds:.1f} s per epoch (goal <= 30 s)   {pairs_in(data, step) / seconds:,.0f} pairs/s")
    print(
        f"  peak RSS {peak / 1024:.0f} MB: {(peak - before) / 1024:.0f} MB more than before the data was made "
        f"(the data itself {data.states.nbytes / 1e6:.0f} MB)"
    )


def bench_qrl_scale(sizes: list[int], obs_dim: int, episode_len: int, probe: int = 100) -> None:
    from tdrp_cli.encoder.objectives import method

    qrl = method("qrl")
    print(
        f"qrl fit cost against data size ({obs_dim}-d, episodes of {episode_len}, batch {qrl.batch}, "
        f"{torch.get_num_threads()} threads; bound {qrl.max_updates:,} gradient steps)"
    )
    for states in sizes:
        data = synthetic_states(states, obs_dim, episode_len)
        data = EpisodeStates(data.states, data.starts, data.sizes, data.source, np.ones(len(data.sizes), bool))
        started = time.perf_counter()
        trainer = Trainer(FitConfig(method="qrl", step=25, epochs=1), data, None)
        setup = time.perf_counter() - started
        trainer.train_epoch(budget=10)  # warm-up
        started = time.perf_counter()
        trainer.train_epoch(budget=probe)
        per_step = (time.perf_counter() - started) / probe
        per_epoch = trainer.objective.objective.updates_per_epoch()
        full, bounded = qrl.epochs * per_epoch, min(qrl.epochs * per_epoch, qrl.max_updates)
        print(
            f"  {len(data.states):>9,} states: {per_step * 1000:.1f} ms per step, {per_epoch:,} steps per epoch; "
            f"200 epochs {full:,} steps = {full * per_step / 60:.1f} min, bounded {bounded:,} steps = "
            f"{(bounded * per_step + setup) / 60:.1f} min (goal <= 15 min at 1M)"
        )


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_encoder", description=__doc__)
    parser.add_argument("--states", type=int, default=1_000_000)
    parser.add_argument("--step", type=int, default=50)
    parser.add_argument("--obs-dim", type=int, default=64)
    parser.add_argument("--parts", default="loss,epoch,qrl", help="loss, epoch, qrl (comma-separated).")
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    if "loss" in parts:
        bench_loss(args.step, args.obs_dim)
    if "epoch" in parts:
        bench_epoch(args.states, args.step, args.obs_dim, 500)
    if "qrl" in parts:
        bench_qrl_scale([27_000, 100_000, args.states], args.obs_dim, 500)


if __name__ == "__main__":
    main()
