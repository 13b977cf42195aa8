"""Writes one MCAP shard: metadata first, then each finished episode as one flushed chunk.

The file is `NAME.mcap.active` until `close()` renames it, so a reader never mistakes an
unfinished shard for a finished one; a recorder killed mid-run loses only its open episode.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from tdrp_cli import __version__
from tdrp_cli.artifacts import write_failure
from tdrp_cli.data.schema import (
    EPISODE_TOPIC,
    EPISODE_TYPE,
    METADATA_NAME,
    STEP_TOPIC,
    STEP_TYPE,
    DatasetMeta,
    StepLayout,
    message_classes,
    schema_data,
)

CHUNK_SIZE = 1 << 20
ACTIVE_SUFFIX = ".active"


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode: T steps (s_t, a_t, r_t, flags after a_t) and the final state s_T."""

    episode: int
    seed: int
    obs: np.ndarray  # (T, obs_dim)
    actions: np.ndarray  # (T, action_dim)
    rewards: np.ndarray  # (T,)
    terminated: np.ndarray  # (T,) bool
    truncated: np.ndarray  # (T,) bool
    success: np.ndarray  # (T,) bool
    final_obs: np.ndarray  # (obs_dim,)

    def __post_init__(self) -> None:
        n = len(self.obs)
        if n == 0:
            raise ValueError("an episode needs at least one step")
        for name in ("actions", "rewards", "terminated", "truncated", "success"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"episode {self.episode}: {name} has {len(getattr(self, name))} rows, obs {n}")
        if self.final_obs.shape != self.obs.shape[1:]:
            raise ValueError(f"episode {self.episode}: final_obs shape {self.final_obs.shape}")

    @property
    def length(self) -> int:
        return len(self.obs)

    @property
    def episode_return(self) -> float:
        return float(np.sum(self.rewards, dtype=np.float64))


def active_path(path: Path) -> Path:
    return path.with_name(path.name + ACTIVE_SUFFIX)


class TrajectoryWriter:
    """Lifecycle: open (header, schema, channels, metadata), `write_episode` per episode, `close`."""

    def __init__(self, path: str | Path, meta: DatasetMeta):
        self.path = Path(path)
        self.meta = meta
        self.layout = StepLayout(meta.obs_dim, meta.action_dim)
        self._episode_cls = message_classes()[1]
        self._dt_ns = max(1, int(round(meta.control_dt * 1e9)))
        self._next_time = 0
        self.episodes = 0
        self.steps = 0
        self._stream = open(active_path(self.path), "wb")  # noqa: SIM115 (closed by close/abandon)
        with self._failing_writes():
            self._writer = Writer(self._stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
            self._writer.start(profile="", library=f"tdrp-cli/{__version__}")
            self._writer.add_metadata(METADATA_NAME, meta.to_record())
            schema = schema_data()
            step_schema = self._writer.register_schema(STEP_TYPE, "protobuf", schema)
            episode_schema = self._writer.register_schema(EPISODE_TYPE, "protobuf", schema)
            self._step_channel = self._writer.register_channel(STEP_TOPIC, "protobuf", step_schema)
            self._episode_channel = self._writer.register_channel(EPISODE_TOPIC, "protobuf", episode_schema)
            self._writer.flush()
            self._stream.flush()

    @contextlib.contextmanager
    def _failing_writes(self):
        """A failed write (full disk, size limit) as one error naming the file and what it kept:
        the finished episodes stay in the `.active` file for `tdrp recover`; an `.active` file
        with none is removed. The final name is never touched, so a previous shard survives."""
        try:
            yield
        except OSError as exc:
            with contextlib.suppress(OSError):
                self._stream.close()
            active = active_path(self.path)
            if self.episodes == 0:
                active.unlink(missing_ok=True)
                kept = "no episode was finished, and nothing is left"
            else:
                kept = f"its {self.episodes} finished episode(s) are kept: tdrp recover {active} -o {self.path}"
            raise write_failure(active, exc, kept) from None

    def write_episode(self, ep: EpisodeRecord) -> None:
        """Append one episode and flush it to disk as its own chunk."""
        if ep.obs.shape[1] != self.meta.obs_dim or ep.actions.reshape(ep.length, -1).shape[1] != self.meta.action_dim:
            raise ValueError(f"episode {ep.episode} does not match the dataset's obs/action dims")
        records = self.layout.empty(ep.length)
        records["episode"] = ep.episode
        records["t"] = np.arange(ep.length, dtype=np.uint32)
        records["obs"] = ep.obs
        records["action"] = ep.actions.reshape(ep.length, -1)
        records["reward"] = ep.rewards
        records["terminated"] = ep.terminated
        records["truncated"] = ep.truncated
        records["success"] = ep.success
        start = max(time.time_ns(), self._next_time)
        raw = records.tobytes()
        size = self.layout.size
        add = self._writer.add_message
        channel, dt = self._step_channel, self._dt_ns
        with self._failing_writes():  # a full chunk is written as the messages come
            for t in range(ep.length):
                stamp = start + t * dt
                add(channel, stamp, raw[t * size : (t + 1) * size], stamp, sequence=self.steps + t)
        end = start + ep.length * dt
        summary = self._episode_cls(
            episode=ep.episode,
            length=ep.length,
            episode_return=ep.episode_return,
            success=bool(np.any(ep.success)),
            terminated=bool(ep.terminated[-1]),
            truncated=bool(ep.truncated[-1]),
            seed=ep.seed,
            final_obs=ep.final_obs.astype(np.float32).tolist(),
        )
        with self._failing_writes():
            add(self._episode_channel, end, summary.SerializeToString(), end, sequence=self.episodes)
            self._writer.flush()
            self._stream.flush()  # on disk before it counts as kept
        self._next_time = end + dt
        self.episodes += 1
        self.steps += ep.length

    def close(self) -> Path:
        """Write the summary and footer, then rename the shard to its final name."""
        if self._stream.closed:
            return self.path
        with self._failing_writes():
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
            self._stream.close()
            os.replace(active_path(self.path), self.path)
        return self.path

    def abandon(self) -> None:
        """Close without a footer: the `.active` file stays for `tdrp recover`."""
        if not self._stream.closed:
            self._stream.close()

    def __enter__(self) -> TrajectoryWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None or issubclass(exc_type, KeyboardInterrupt):
            self.close()
        else:
            self.abandon()
