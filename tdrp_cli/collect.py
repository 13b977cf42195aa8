"""Record rollouts (tdrp_cli.rollout) to MCAP shards, one per worker process.

Episode i is reset with a seed derived from (seed, i) alone, so the same seed and policy give the
same episodes whatever the number of workers. SIGINT stops at the next step: the open episode is
dropped, every finished one is kept and the shard is closed cleanly.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue
import signal
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from tdrp_cli import __version__
from tdrp_cli.artifacts import check_parent
from tdrp_cli.data.schema import DatasetMeta
from tdrp_cli.data.writer import TrajectoryWriter, active_path
from tdrp_cli.envs import make_env, parse_env_spec
from tdrp_cli.envs.spec import MAX_PROCESSES, MAX_STEPS
from tdrp_cli.errors import OptionError
from tdrp_cli.interrupt import StopFlag, ignore_stop_signals
from tdrp_cli.rollout import episode_seed, make_policy, rollout

MAX_ACTION_NOISE = 2.0  # beyond this the bounds' clipping, not the policy, decides the action


@dataclass(frozen=True)
class CollectConfig:
    env: str
    output: Path
    policy: str = "random"
    episodes: int = 10
    seed: int = 0
    max_steps: int | None = None
    num_envs: int = 1
    force: bool = False
    action_noise: float = 0.0  # Gaussian noise on the policy's actions, in half-widths of the bounds

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise OptionError(f"--episodes must be >= 1, got {self.episodes}")
        if not 1 <= self.num_envs <= MAX_PROCESSES:
            raise OptionError(f"--num-envs must be in 1..{MAX_PROCESSES} (one process each), got {self.num_envs}")
        if self.max_steps is not None and not 1 <= self.max_steps <= MAX_STEPS:
            raise OptionError(f"--max-steps must be in 1..{MAX_STEPS}, got {self.max_steps}")
        if self.seed < 0:
            raise OptionError(f"--seed must be >= 0, got {self.seed}")
        if not 0 <= self.action_noise <= MAX_ACTION_NOISE:
            raise OptionError(f"--action-noise must be in 0..{MAX_ACTION_NOISE:g}, got {self.action_noise}")

    @property
    def env_spec(self) -> str:
        spec = parse_env_spec(self.env)
        if self.max_steps is not None:
            spec = spec.with_options(max_steps=str(self.max_steps))
        return str(spec)

    def shard_paths(self) -> list[Path]:
        """OUT itself for one worker; OUT/shard-KKK.mcap for K workers."""
        if self.num_envs == 1:
            return [self.output]
        return [self.output / f"shard-{k:03d}.mcap" for k in range(self.num_envs)]

    def episode_ids(self, shard: int) -> range:
        """A contiguous block of episode ids per shard, so shards in name order are id order."""
        bounds = np.linspace(0, self.episodes, self.num_envs + 1).round().astype(int)
        return range(int(bounds[shard]), int(bounds[shard + 1]))


@dataclass(frozen=True)
class EpisodeDone:
    """Sent to the progress callback after each recorded episode."""

    shard: int
    episode: int
    length: int
    success: bool
    episode_return: float


@dataclass(frozen=True)
class CollectSummary:
    episodes: int
    steps: int
    successes: int
    mean_return: float
    mean_length: float
    seconds: float
    shards: tuple[Path, ...]
    interrupted: bool

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes if self.episodes else 0.0


def dataset_meta(config: CollectConfig, env, policy_name: str, dataset_id: str, shard: int) -> DatasetMeta:
    """The shard's metadata; maze data also carries its layout and path ratio (ground truth travels
    with the data, whatever the spec named: a built-in, a generated layout or a file)."""
    maze = {}
    if env.family == "maze":
        from tdrp_cli.envs.maze import maze_layout_of

        layout = maze_layout_of(env)
        maze = {"maze_name": layout.name, "maze_rows": list(layout.rows), "maze_ratio": layout.path_ratio}
    return DatasetMeta(
        env_spec=config.env_spec,
        obs_dim=int(env.observation_space.shape[0]),
        action_dim=int(np.prod(env.action_space.shape)),
        obs_names=env.obs_names,
        action_names=env.action_names,
        control_dt=float(env.control_dt),
        policy=policy_name,
        seed=config.seed,
        dataset_id=dataset_id,
        shard=shard,
        shards=config.num_envs,
        first_episode=config.episode_ids(shard).start,
        tool_version=__version__,
        created=datetime.now(UTC).isoformat(timespec="seconds"),
        **maze,
    )


def _record_shard(
    config: CollectConfig, shard: int, dataset_id: str, stop: StopFlag, env=None, policy=None
) -> Iterator[EpisodeDone]:
    if env is None:
        env = make_env(config.env_spec)
        policy = make_policy(config.policy, env, config.action_noise)
    path = config.shard_paths()[shard]
    with TrajectoryWriter(path, dataset_meta(config, env, policy.name, dataset_id, shard)) as writer:
        for episode in config.episode_ids(shard):
            record = rollout(env, policy, episode, episode_seed(config.seed, episode), stop)
            if record is None:
                break
            writer.write_episode(record)
            yield EpisodeDone(shard, episode, record.length, bool(record.success.any()), record.episode_return)
    env.close()


def _worker(config: CollectConfig, shard: int, dataset_id: str, events: mp.Queue) -> None:
    """One worker process: records its shard, reports each episode, and ("done", shard) last."""
    stop = StopFlag()
    stop.install()  # the parent forwards its stop; a signal to the whole group stops this shard too
    try:
        for done in _record_shard(config, shard, dataset_id, stop):
            events.put(done)
        events.put(("done", shard, None))
    except Exception as exc:  # shipped to the parent, which raises it
        events.put(("error", shard, exc))


def _check_output(config: CollectConfig) -> None:
    if config.num_envs > 1 and config.output.exists() and not config.output.is_dir():
        raise OptionError(f"{config.output}: exists and is not a directory (--num-envs > 1 writes one)")
    if config.num_envs == 1 and config.output.is_dir():
        raise OptionError(f"{config.output}: is a directory; give a file name, or --num-envs > 1")
    check_parent(config.output)
    for path in config.shard_paths():
        for candidate in (path, active_path(path)):
            if candidate.exists() and not config.force:
                raise OptionError(f"{candidate}: already exists; pass --force to overwrite it")
    if config.num_envs > 1:
        config.output.mkdir(exist_ok=True)


def validate(config: CollectConfig):
    """Fail on a bad env spec, policy or output path before anything is written.

    Returns the env and policy it built, for the first shard to reuse.
    """
    env = make_env(config.env_spec)
    policy = make_policy(config.policy, env, config.action_noise)
    _check_output(config)
    return env, policy


def collect(
    config: CollectConfig,
    on_episode: Callable[[EpisodeDone], None] | None = None,
    on_start: Callable[[], None] | None = None,
) -> CollectSummary:
    """Record `config.episodes` episodes; returns what was written (even after SIGINT).

    `on_start` runs once the config is known to be good, before the first episode.
    """
    env, policy = validate(config)
    if on_start is not None:
        on_start()
    dataset_id = uuid.uuid4().hex
    started = time.perf_counter()
    done: list[EpisodeDone] = []

    def record(event: EpisodeDone) -> None:
        done.append(event)
        if on_episode is not None:
            on_episode(event)

    stop = StopFlag()
    if config.num_envs == 1:
        with stop.held():
            for event in _record_shard(config, 0, dataset_id, stop, env, policy):
                record(event)
    else:
        env.close()
        _collect_parallel(config, dataset_id, stop, record)
    lengths = [d.length for d in done]
    return CollectSummary(
        episodes=len(done),
        steps=sum(lengths),
        successes=sum(d.success for d in done),
        mean_return=float(np.mean([d.episode_return for d in done])) if done else 0.0,
        mean_length=float(np.mean(lengths)) if done else 0.0,
        seconds=time.perf_counter() - started,
        shards=tuple(config.shard_paths()),
        interrupted=stop.stopped,
    )


def _collect_parallel(config: CollectConfig, dataset_id: str, stop: StopFlag, record) -> None:
    """K spawned workers, one shard each; their episode events feed `record` here."""
    context = mp.get_context("spawn")
    events = context.Queue()
    workers = [
        context.Process(target=_worker, args=(config, k, dataset_id, events), daemon=True)
        for k in range(config.num_envs)
    ]
    with stop.held():
        ignore_stop_signals()  # the spawned workers start with both ignored, until they hold their own flag
        for worker in workers:
            worker.start()
        stop.install()
        failure = _gather(workers, events, stop, record)
    if failure is not None:
        raise failure


def _gather(workers, events, stop: StopFlag, record) -> Exception | None:
    """The workers' events until every shard is done; the first failure, if any."""
    failure: Exception | None = None
    running, forwarded = set(range(len(workers))), False
    try:
        while running:
            if stop.stopped and not forwarded:
                _forward_interrupt(workers)  # `kill -INT` reaches only the parent
                forwarded = True
            try:
                event = events.get(timeout=0.1)
            except queue.Empty:
                dead = {k for k in running if workers[k].exitcode not in (None, 0)}
                if dead and failure is None:
                    k = min(dead)
                    failure = RuntimeError(f"collect worker {k} died (exit code {workers[k].exitcode})")
                running -= dead
                continue
            if isinstance(event, EpisodeDone):
                record(event)
                continue
            kind, shard, exc = event
            running.discard(shard)
            if kind == "error" and failure is None:
                failure, stop.stopped = exc, True
    finally:
        for worker in workers:
            worker.join()
    return failure


def _forward_interrupt(workers) -> None:
    for worker in workers:
        if worker.is_alive():
            with contextlib.suppress(ProcessLookupError):
                os.kill(worker.pid, signal.SIGINT)
