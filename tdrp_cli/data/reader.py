"""Reads tdrp shards into contiguous numpy arrays, a whole chunk at a time.

A chunk is decompressed once and its Step records are taken with one `np.frombuffer` (they share a
byte layout, see `schema.py`); anything that does not match the layout (a foreign writer, a
future field) falls back to a plain protobuf decode of that one message.
"""

from __future__ import annotations

import glob
import io
import struct
import warnings
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from tdrp_cli.data.schema import (
    EPISODE_TOPIC,
    EPISODE_TYPE,
    FORMAT_VERSION,
    METADATA_NAME,
    RECORD_PREFIX,
    STEP_TOPIC,
    STEP_TYPE,
    DatasetMeta,
    StepLayout,
    message_classes,
)
from tdrp_cli.data.writer import ACTIVE_SUFFIX
from tdrp_cli.errors import DatasetError, NonFiniteDataError, TdrpWarning, TruncatedDatasetError

_MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel, sequence, log_time, publish_time


def episode_offsets(lengths: np.ndarray) -> np.ndarray:
    """(E,) int64 index of the first row of each of E episodes laid end to end."""
    lengths = np.asarray(lengths, dtype=np.int64)
    return np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64) if len(lengths) else lengths


@dataclass(frozen=True)
class EpisodeSummary:
    """The `/tdrp/episode` message: written once an episode has ended."""

    episode: int
    length: int
    episode_return: float
    success: bool
    terminated: bool
    truncated: bool
    seed: int
    final_obs: np.ndarray


@dataclass(frozen=True)
class Episode:
    """One episode's steps, for streaming over data larger than memory."""

    summary: EpisodeSummary
    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    success: np.ndarray


@dataclass(frozen=True)
class Dataset:
    """Every step of every episode, concatenated; episode e is rows starts[e]:starts[e]+lengths[e]."""

    obs: np.ndarray  # (N, obs_dim) float32
    actions: np.ndarray  # (N, action_dim) float32
    rewards: np.ndarray  # (N,) float32
    terminated: np.ndarray  # (N,) bool
    truncated: np.ndarray  # (N,) bool
    success: np.ndarray  # (N,) bool
    episode_starts: np.ndarray  # (E,) int64
    episode_lengths: np.ndarray  # (E,) int64
    episode_ids: np.ndarray  # (E,) uint64
    episode_seeds: np.ndarray  # (E,) uint64
    episode_success: np.ndarray  # (E,) bool
    episode_returns: np.ndarray  # (E,) float64
    final_obs: np.ndarray  # (E, obs_dim) float32, s_T of each episode (no Step holds it)
    shards: tuple[Path, ...]
    metas: tuple[DatasetMeta, ...]

    @property
    def meta(self) -> DatasetMeta:
        return self.metas[0]

    @property
    def num_steps(self) -> int:
        return len(self.rewards)

    @property
    def num_episodes(self) -> int:
        return len(self.episode_lengths)

    def episode_slice(self, e: int) -> slice:
        start = int(self.episode_starts[e])
        return slice(start, start + int(self.episode_lengths[e]))

    def subset(self, episodes: np.ndarray) -> Dataset:
        """A dataset of just these episodes (in this order)."""
        episodes = np.asarray(episodes, dtype=np.int64)
        rows = (
            np.concatenate(
                [np.arange(self.episode_starts[e], self.episode_starts[e] + self.episode_lengths[e]) for e in episodes]
            )
            if len(episodes)
            else np.zeros(0, np.int64)
        )
        lengths = self.episode_lengths[episodes]
        return Dataset(
            obs=self.obs[rows],
            actions=self.actions[rows],
            rewards=self.rewards[rows],
            terminated=self.terminated[rows],
            truncated=self.truncated[rows],
            success=self.success[rows],
            episode_starts=episode_offsets(lengths),
            episode_lengths=lengths,
            episode_ids=self.episode_ids[episodes],
            episode_seeds=self.episode_seeds[episodes],
            episode_success=self.episode_success[episodes],
            episode_returns=self.episode_returns[episodes],
            final_obs=self.final_obs[episodes],
            shards=self.shards,
            metas=self.metas,
        )

    def episode_states(self, e: int) -> np.ndarray:
        """s_0..s_T of episode e: its T step observations followed by the final one."""
        return np.concatenate([self.obs[self.episode_slice(e)], self.final_obs[e : e + 1]])


def resolve_paths(paths: Sequence[str | Path]) -> list[Path]:
    """Files, directories (their `*.mcap`) and globs -> the shard files, in sorted order."""
    found: list[Path] = []
    for item in paths:
        path = Path(item)
        if path.is_dir():
            unfinished = sorted(path.glob(f"*.mcap{ACTIVE_SUFFIX}"))
            if unfinished:
                raise TruncatedDatasetError(f"{unfinished[0]}: unfinished shard (truncated); run tdrp recover")
            shards = sorted(path.glob("*.mcap"))
            if not shards:
                raise DatasetError(f"{path}: directory holds no .mcap shards")
            found.extend(shards)
        elif path.exists():
            found.append(path)
        elif glob.has_magic(str(item)):
            matches = sorted(Path(p) for p in glob.glob(str(item)))
            if not matches:
                raise DatasetError(f"{item}: pattern matches no file")
            found.extend(matches)
        else:
            raise DatasetError(f"{path}: no such file or directory")
    if not found:
        raise DatasetError("no dataset given")
    return _once(found)


def _once(paths: list[Path]) -> list[Path]:
    """Each file once, in the order first given: a file named twice (itself, through a directory,
    a glob or a link) would count its episodes twice."""
    seen: dict[Path, Path] = {}
    for path in paths:
        key = path.resolve()
        if key in seen:
            again = f"{path} (the same file as {seen[key]})" if path != seen[key] else str(path)
            warnings.warn(f"{again}: given twice; read once", TdrpWarning, stacklevel=3)
        else:
            seen[key] = path
    return list(seen.values())


def _summary(path: Path, reader: SeekingReader) -> Summary | None:
    """The summary section of a finished file; None for an unfinished or unindexed one. Read once
    per version of the file: a load asks for it three times (metadata, step count, decoding)."""
    try:
        stat = path.stat()
    except OSError:
        return None
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns, stat.st_ino)  # the same file, unchanged
    if key not in _SUMMARIES:
        try:
            found = reader.get_summary()
        except (McapError, struct.error, ValueError, OSError):
            found = None
        if len(_SUMMARIES) >= _SUMMARIES_KEPT:
            _SUMMARIES.pop(next(iter(_SUMMARIES)))
        _SUMMARIES[key] = found
    return _SUMMARIES[key]


_SUMMARIES: dict[tuple, Summary | None] = {}  # oldest first; load_dataset starts it empty
_SUMMARIES_KEPT = 256


def step_count(path: Path) -> int | None:
    """Steps in a finished shard, from its statistics record, without reading the data."""
    return _message_count(path, STEP_TOPIC)


def episode_count(path: Path) -> int | None:
    """Episodes in a finished shard, from its statistics record, without reading the data."""
    return _message_count(path, EPISODE_TOPIC)


def _message_count(path: Path, topic: str) -> int | None:
    try:
        with open(path, "rb") as stream:
            summary = _summary(path, SeekingReader(stream))
    except (OSError, McapError):
        return None
    if summary is None or summary.statistics is None:
        return None
    channels = [cid for cid, channel in summary.channels.items() if channel.topic == topic]
    return sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in channels)


def _decompress(chunk: Chunk, path: Path) -> bytes:
    try:
        data = _inflate(chunk, path)
    except DatasetError:
        raise
    except Exception:  # zstd's and lz4's errors on damaged bytes have no common base but Exception
        raise DatasetError(f"{path}: corrupt chunk (it does not decompress); run tdrp recover") from None
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise DatasetError(f"{path}: corrupt chunk (CRC mismatch); run tdrp recover")
    return data


def _inflate(chunk: Chunk, path: Path) -> bytes:
    if chunk.compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    if chunk.compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(chunk.data)
    if chunk.compression == "":
        return chunk.data
    raise DatasetError(f"{path}: unsupported chunk compression {chunk.compression!r}")


class ShardDecoder:
    """Decodes the records of one shard; call `items()` to get its steps and episode summaries."""

    def __init__(self, path: Path):
        self.path = path
        self.meta: DatasetMeta | None = None
        self.layout: StepLayout | None = None
        self._record_dtype: np.dtype | None = None
        self._schemas: dict[int, Schema] = {}
        self._topics: dict[int, str] = {}
        self._step_cls, self._episode_cls = message_classes()

    def _fail(self, problem: str) -> DatasetError:
        return DatasetError(f"{self.path}: {problem}")

    def read_meta(self) -> DatasetMeta:
        """The shard's metadata, reading no further than its first data."""
        items = self.items()
        try:
            next(items, None)
        finally:
            items.close()
        return self.meta

    def items(self) -> Iterator[np.ndarray | EpisodeSummary]:
        """Yields step record arrays (the layout's dtype) and `EpisodeSummary`s, in file order."""
        try:
            size = self.path.stat().st_size
        except OSError as exc:
            raise self._fail(f"cannot read ({exc.strerror})") from None
        if size == 0:
            raise self._fail("empty file, not a tdrp dataset")
        try:
            with open(self.path, "rb") as stream:
                reader = SeekingReader(stream)  # checks the magic
                summary = _summary(self.path, reader)
                if summary is not None and summary.chunk_indexes:
                    yield from self._indexed(stream, reader, summary)
                else:
                    stream.seek(0)
                    yield from self._sequential(stream)
        except InvalidMagic:
            raise self._fail("not an MCAP file") from None
        except (EndOfFile, struct.error):
            raise TruncatedDatasetError(f"{self.path}: truncated; run tdrp recover") from None
        except (McapError, ValueError, IndexError, UnicodeDecodeError) as exc:
            raise self._fail(f"malformed MCAP ({exc})") from None
        if self.meta is None:
            raise self._fail(f"not a tdrp dataset (no {METADATA_NAME} metadata)")

    def _indexed(self, stream, reader: SeekingReader, summary: Summary) -> Iterator[np.ndarray | EpisodeSummary]:
        """A finished file: metadata, schemas and channels from the summary, then each chunk by
        its index (the per-chunk message indexes are never parsed)."""
        for record in reader.iter_metadata():
            self._record_plain(record)
        for schema in summary.schemas.values():
            self._add_schema(schema)
        for channel in summary.channels.values():
            self._add_channel(channel)
        for index in sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset):
            stream.seek(index.chunk_start_offset + RECORD_PREFIX)
            try:
                chunk = Chunk.read(ReadDataStream(stream))
            except (OverflowError, MemoryError):  # a damaged length field asks for more than any file holds
                raise self._fail(f"damaged chunk at byte {index.chunk_start_offset}") from None
            yield from self._chunk(_decompress(chunk, self.path))

    def _sequential(self, stream) -> Iterator[np.ndarray | EpisodeSummary]:
        """Any file, record by record; one without its footer is truncated."""
        for record in StreamReader(stream, emit_chunks=True).records:
            if isinstance(record, Footer):
                return
            yield from self._record(record)
        raise EndOfFile()

    def _record_plain(self, record) -> None:
        if isinstance(record, Metadata) and record.name == METADATA_NAME:
            self._set_meta(record.metadata)
        elif isinstance(record, Schema):
            self._add_schema(record)
        elif isinstance(record, Channel):
            self._add_channel(record)

    def _record(self, record) -> Iterator[np.ndarray | EpisodeSummary]:
        self._record_plain(record)
        if isinstance(record, Chunk):
            yield from self._chunk(_decompress(record, self.path))
        elif isinstance(record, Message):
            yield from self._message(record.channel_id, record.data)

    def _add_schema(self, schema: Schema) -> None:
        self._schemas[schema.id] = schema

    def _set_meta(self, data: dict[str, str]) -> None:
        version = data.get("format_version")
        if version != str(FORMAT_VERSION):
            raise self._fail(f"tdrp format version {version}, this tdrp reads version {FORMAT_VERSION}")
        try:
            self.meta = DatasetMeta.from_record(data)
        except (KeyError, ValueError, TypeError) as exc:
            raise self._fail(f"malformed {METADATA_NAME} metadata ({exc})") from None
        self.layout = StepLayout(self.meta.obs_dim, self.meta.action_dim)
        self._record_dtype = self.layout.record_dtype()

    def _add_channel(self, channel: Channel) -> None:
        expected = {STEP_TOPIC: STEP_TYPE, EPISODE_TOPIC: EPISODE_TYPE}.get(channel.topic)
        if expected is None:
            return  # other channels are allowed and ignored
        schema = self._schemas.get(channel.schema_id)
        if schema is None or schema.name != expected or schema.encoding != "protobuf":
            found = schema.name if schema else "none"
            raise self._fail(f"channel {channel.topic} has schema {found!r}, expected {expected!r}: not a tdrp dataset")
        self._topics[channel.id] = channel.topic

    def _step_channel(self) -> int | None:
        return next((cid for cid, topic in self._topics.items() if topic == STEP_TOPIC), None)

    def _chunk(self, buf: bytes) -> Iterator[np.ndarray | EpisodeSummary]:
        """Fast path: runs of fixed-layout Step records viewed in place; the rest one by one."""
        if self.layout is None:
            raise self._fail(f"not a tdrp dataset (no {METADATA_NAME} metadata before the data)")
        rdt, layout = self._record_dtype, self.layout
        size, channel = rdt.itemsize, self._step_channel()
        step_offset = rdt.fields["step"][1]
        constant = layout.constant + step_offset
        template = layout.template[layout.constant]
        pos, end = 0, len(buf)
        while pos < end:
            count = (end - pos) // size
            if count and channel is not None:
                recs = np.frombuffer(buf, dtype=rdt, count=count, offset=pos)
                ok = (recs["opcode"] == Opcode.MESSAGE) & (recs["length"] == size - RECORD_PREFIX)
                ok &= recs["channel"] == channel
                raw = np.frombuffer(buf, np.uint8, count=count * size, offset=pos).reshape(count, size)
                ok &= (raw[:, constant] == template).all(axis=1)
                run = count if ok.all() else int(np.argmin(ok))
                if run:
                    yield recs["step"][:run]
                    pos += run * size
                    continue
            opcode = buf[pos]
            length = int.from_bytes(buf[pos + 1 : pos + RECORD_PREFIX], "little")
            body = buf[pos + RECORD_PREFIX : pos + RECORD_PREFIX + length]
            if len(body) != length:
                raise self._fail("malformed chunk (record runs past its end)")
            if opcode == Opcode.MESSAGE:
                cid = _MESSAGE_HEADER.unpack_from(body)[0]
                yield from self._message(cid, body[_MESSAGE_HEADER.size :])
            elif opcode == Opcode.SCHEMA:
                self._add_schema(Schema.read(ReadDataStream(io.BytesIO(body))))
            elif opcode == Opcode.CHANNEL:
                self._add_channel(Channel.read(ReadDataStream(io.BytesIO(body))))
                channel = self._step_channel()
            pos += RECORD_PREFIX + length

    def _message(self, channel_id: int, data: bytes) -> Iterator[np.ndarray | EpisodeSummary]:
        """The slow path: one message decoded with protobuf."""
        topic = self._topics.get(channel_id)
        if topic == STEP_TOPIC:
            yield self._decode_step(data)
        elif topic == EPISODE_TOPIC:
            yield self._decode_episode(data)

    def _decode_step(self, data: bytes) -> np.ndarray:
        msg = self._step_cls()
        try:
            msg.ParseFromString(data)
        except Exception as exc:  # protobuf's DecodeError and friends
            raise self._fail(f"undecodable step message ({exc})") from None
        layout = self.layout
        if len(msg.obs) != layout.obs_dim or len(msg.action) != layout.action_dim:
            raise self._fail(
                f"step with {len(msg.obs)} obs / {len(msg.action)} action values, "
                f"metadata says {layout.obs_dim} / {layout.action_dim}"
            )
        rec = layout.empty(1)
        rec["episode"], rec["t"], rec["reward"] = msg.episode, msg.t, msg.reward
        rec["obs"], rec["action"] = np.asarray(msg.obs), np.asarray(msg.action)
        rec["terminated"], rec["truncated"], rec["success"] = msg.terminated, msg.truncated, msg.success
        return rec

    def _decode_episode(self, data: bytes) -> EpisodeSummary:
        msg = self._episode_cls()
        try:
            msg.ParseFromString(data)
        except Exception as exc:
            raise self._fail(f"undecodable episode message ({exc})") from None
        final = np.asarray(msg.final_obs, dtype=np.float32)
        if final.shape != (self.layout.obs_dim,):
            raise self._fail(
                f"episode {msg.episode}: final_obs has {final.size} values, expected {self.layout.obs_dim}"
            )
        return EpisodeSummary(
            msg.episode, msg.length, msg.episode_return, msg.success, msg.terminated, msg.truncated, msg.seed, final
        )


def _joined(pieces: list[np.ndarray], layout: StepLayout) -> np.ndarray:
    """Step record arrays as one (no copy for one piece; an empty one for an episode of 0 steps)."""
    if len(pieces) == 1:
        return pieces[0]
    return np.concatenate(pieces) if pieces else layout.empty(0)


def _episode_steps(path: Path, decoder: ShardDecoder) -> Iterator[tuple[EpisodeSummary, np.ndarray]]:
    """Each episode summary of a shard with its steps, checked and in t order: the one grouping
    of records into episodes, which both the streaming and the loading reader use."""
    pending: list[np.ndarray] = []
    for item in decoder.items():
        if isinstance(item, EpisodeSummary):
            steps = _joined(pending, decoder.layout)
            pending = []
            yield item, _ordered_steps(path, item, steps)
        else:
            pending.append(item)


def iter_shard_episodes(path: Path) -> Iterator[tuple[DatasetMeta, Episode]]:
    """Episodes of one shard, one at a time (memory: one episode)."""
    decoder = ShardDecoder(path)
    for summary, steps in _episode_steps(path, decoder):
        yield decoder.meta, _episode(summary, steps)


def _ordered_steps(path: Path, summary: EpisodeSummary, steps: np.ndarray) -> np.ndarray:
    """The steps that precede an episode summary, checked to be exactly that episode, by t."""
    if (
        len(steps) == summary.length
        and (steps["episode"] == summary.episode).all()
        and (steps["t"] == np.arange(len(steps))).all()
    ):
        return steps
    mine = steps[steps["episode"] == summary.episode]
    if len(mine) != summary.length or len(mine) != len(steps):
        raise DatasetError(
            f"{path}: episode {summary.episode} says {summary.length} steps, "
            f"{len(mine)} of its steps precede it among {len(steps)}"
        )
    return mine[np.argsort(mine["t"], kind="stable")]


def _episode(summary: EpisodeSummary, steps: np.ndarray) -> Episode:
    return Episode(
        summary,
        np.ascontiguousarray(steps["obs"]),
        np.ascontiguousarray(steps["action"]),
        steps["reward"].copy(),
        steps["terminated"].astype(bool),
        steps["truncated"].astype(bool),
        steps["success"].astype(bool),
    )


NONFINITE = ("error", "drop", "keep")  # what the readers do with an episode holding NaN or inf


def _check_nonfinite_mode(nonfinite: str) -> None:
    if nonfinite not in NONFINITE:
        raise ValueError(f"nonfinite={nonfinite!r}: expected one of {', '.join(NONFINITE)}")


def episode_nonfinite(episode: Episode) -> list[str]:
    """The fields of one episode that hold NaN or inf (none: an empty list)."""
    fields = {
        "obs": episode.obs,
        "actions": episode.actions,
        "rewards": episode.rewards,
        "final_obs": episode.summary.final_obs,
        "episode return": np.float64(episode.summary.episode_return),
    }
    return [name for name, values in fields.items() if not np.isfinite(values).all()]


def iter_episodes(paths: Sequence[str | Path], nonfinite: str = "error") -> Iterator[Episode]:
    """Stream episodes of a dataset (file, directory or glob) without loading it whole.

    Each file is read once and the files must be of one dataset (`check_compatible`). An episode
    holding NaN or inf stops the stream with a `NonFiniteDataError` (`nonfinite="error"`: the
    episodes before it have been yielded, the ones after it are not counted), is skipped
    (`"drop"`: one warning at the end gives the count) or is yielded as it is (`"keep"`)."""
    _check_nonfinite_mode(nonfinite)
    dropped: list[tuple[Path, int]] = []
    try:
        for path, _ in shard_metas(resolve_paths(paths)):
            for _, episode in iter_shard_episodes(path):
                problem = episode_nonfinite(episode) if nonfinite != "keep" else []
                if not problem:
                    yield episode
                elif nonfinite == "drop":
                    dropped.append((path, episode.summary.episode))
                else:
                    raise NonFiniteDataError(
                        f"{path}: NaN or inf in the {', '.join(problem)} of episode {episode.summary.episode}"
                    )
    finally:
        if dropped:
            path, first = dropped[0]
            warnings.warn(
                f"{path}: dropped {len(dropped)} episode{'s' * (len(dropped) != 1)} holding NaN or inf "
                f"(the first: episode {first})",
                TdrpWarning,
                stacklevel=2,
            )


def env_name(spec: str) -> tuple[str, str]:
    """The family and name of an env spec, its options left out."""
    from tdrp_cli.envs.spec import parse_env_spec  # here: only for specs that differ in their text
    from tdrp_cli.errors import EnvSpecError

    try:
        parsed = parse_env_spec(spec)
    except EnvSpecError:  # a foreign writer's spec: compare its text before the options
        return ("", spec.partition("?")[0])
    return parsed.family, parsed.name


def _first_difference(first: Sequence[str], other: Sequence[str]) -> str:
    at = next((i for i, (a, b) in enumerate(zip(first, other, strict=False)) if a != b), min(len(first), len(other)))
    mine = repr(other[at]) if at < len(other) else "nothing"
    theirs = repr(first[at]) if at < len(first) else "nothing"
    return f"at {at}: {mine}, there {theirs}"


def incompatibility(first: DatasetMeta, first_path: Path | str, meta: DatasetMeta) -> str | None:
    """Why a shard cannot be read with the first one (or used in the env `first` describes), or
    None. The env must be the same (family and name; for maze data with a recorded layout, the
    same layout, whatever its name); its options may differ (start=random beside start=fixed,
    another time limit), since whatever changes the observation itself changes the dims or the
    names, which must match too."""
    if meta.format_version != first.format_version:
        return f"tdrp format version {meta.format_version}, {first_path} version {first.format_version}"
    if (meta.obs_dim, meta.action_dim) != (first.obs_dim, first.action_dim):
        return f"obs/action dims {meta.obs_dim}/{meta.action_dim}, {first_path} {first.obs_dim}/{first.action_dim}"
    layouts = bool(meta.maze_rows and first.maze_rows)  # maze data: its layout is the env, whatever its name
    if layouts:
        same_env = list(meta.maze_rows) == list(first.maze_rows)
    else:
        same_env = meta.env_spec == first.env_spec or env_name(meta.env_spec) == env_name(first.env_spec)
    if not same_env:
        why = "another maze layout" if layouts else "another env; only the options after '?' may differ"
        return f"recorded on {meta.env_spec}, {first_path} on {first.env_spec} ({why})"
    for what, mine, theirs in (
        ("observation", meta.obs_names, first.obs_names),
        ("action", meta.action_names, first.action_names),
    ):
        if list(mine) != list(theirs):
            return f"{what} names differ from {first_path}'s ({_first_difference(theirs, mine)})"
    return None


def check_compatible(first: DatasetMeta, first_path: Path, meta: DatasetMeta, path: Path) -> None:
    """Shards read as one dataset must share the format version, the obs and action dims and
    names, and the env (see `incompatibility`); the odd one out is named."""
    problem = incompatibility(first, first_path, meta)
    if problem is not None:
        raise DatasetError(f"{path}: {problem}: files read together must match")


def shard_metas(shards: Sequence[Path]) -> list[tuple[Path, DatasetMeta]]:
    """Each shard's metadata, read before any of its data: a shard given again under another name
    (the same dataset id and shard number: a copy) is left out with a warning, and every shard
    is checked against the first (`check_compatible`)."""
    out: list[tuple[Path, DatasetMeta]] = []
    seen: dict[tuple[str, int], Path] = {}
    for path in shards:
        meta = ShardDecoder(path).read_meta()
        key = (meta.dataset_id, meta.shard)
        if meta.dataset_id and key in seen:
            warnings.warn(
                f"{path}: the same shard as {seen[key]} (dataset {meta.dataset_id}, shard {meta.shard}); read once",
                TdrpWarning,
                stacklevel=3,
            )
            continue
        seen[key] = path
        if out:
            check_compatible(out[0][1], out[0][0], meta, path)
        out.append((path, meta))
    return out


_COLUMNS = (
    ("obs", "obs", np.float32),
    ("actions", "action", np.float32),
    ("rewards", "reward", np.float32),
    ("terminated", "terminated", bool),
    ("truncated", "truncated", bool),
    ("success", "success", bool),
)


class _Columns:
    """Step fields copied straight from the chunks into preallocated arrays: exact size when the
    shards' statistics give the step count, doubling otherwise."""

    def __init__(self, layout: StepLayout, capacity: int):
        self.n = 0
        self.arrays = {name: np.empty((capacity, *layout.dtype[field].shape), kind) for name, field, kind in _COLUMNS}

    def add(self, steps: np.ndarray) -> None:
        end = self.n + len(steps)
        capacity = len(self.arrays["rewards"])
        if end > capacity:
            for name, array in self.arrays.items():
                grown = np.empty((max(end, 2 * capacity), *array.shape[1:]), array.dtype)
                grown[: self.n] = array[: self.n]
                self.arrays[name] = grown
        for name, field, _ in _COLUMNS:
            self.arrays[name][self.n : end] = steps[field]
        self.n = end

    def result(self) -> dict[str, np.ndarray]:
        return {name: array[: self.n] for name, array in self.arrays.items()}


def load_dataset(paths: Sequence[str | Path] | str | Path, nonfinite: str = "error") -> Dataset:
    """Load a dataset (file, directory or glob of shards) into contiguous arrays.

    Each file is read once and the files must be of one dataset (`check_compatible`). Every
    value is checked to be finite, in one vectorised pass: episodes holding NaN or inf raise a
    `NonFiniteDataError` naming the shard and the first of them and counting them
    (`nonfinite="error"`), are left out with a warning that counts them (`"drop"`), or are kept
    (`"keep"`, for a caller that checks them itself)."""
    _check_nonfinite_mode(nonfinite)
    _SUMMARIES.clear()  # each load reads each summary once (not once per process: its figures stay honest)
    if isinstance(paths, (str, Path)):
        paths = [paths]
    shards = [path for path, _ in shard_metas(resolve_paths(paths))]
    counts = [step_count(path) for path in shards]
    capacity = sum(counts) if all(c is not None for c in counts) else 4096
    columns: _Columns | None = None
    summaries: list[EpisodeSummary] = []
    metas: list[DatasetMeta] = []
    per_shard: list[int] = []
    for path in shards:
        decoder = ShardDecoder(path)
        before = len(summaries)
        for summary, steps in _episode_steps(path, decoder):
            if columns is None:
                columns = _Columns(decoder.layout, capacity)
            columns.add(steps)
            summaries.append(summary)
        metas.append(decoder.meta)
        per_shard.append(len(summaries) - before)
    meta = metas[0]
    if columns is None:
        columns = _Columns(StepLayout(meta.obs_dim, meta.action_dim), 0)
    lengths = np.array([s.length for s in summaries], dtype=np.int64)
    starts = episode_offsets(lengths)
    data = Dataset(
        **columns.result(),
        episode_starts=starts,
        episode_lengths=lengths,
        episode_ids=np.array([s.episode for s in summaries], dtype=np.uint64),
        episode_seeds=np.array([s.seed for s in summaries], dtype=np.uint64),
        episode_success=np.array([s.success for s in summaries], dtype=bool),
        episode_returns=np.array([s.episode_return for s in summaries], dtype=np.float64),
        final_obs=(
            np.stack([s.final_obs for s in summaries]) if summaries else np.zeros((0, meta.obs_dim), np.float32)
        ),
        shards=tuple(shards),
        metas=tuple(metas),
    )
    if data.num_episodes == 0:  # every command that loads data learns or measures something from it
        names = ", ".join(str(p) for p in shards)
        raise DatasetError(f"{names}: holds no complete episode (`tdrp info` shows what it holds)")
    if nonfinite == "keep":
        return data
    bad = nonfinite_episodes(data)
    if not bad:
        return data
    return _without_nonfinite(data, bad, np.repeat(np.arange(len(shards)), per_shard), nonfinite)


_BLOCK = 1 << 16  # rows checked at a time: no temporary the size of the data


def _bad_rows(array: np.ndarray) -> np.ndarray:
    """Indices of the rows of `array` that hold NaN or inf."""
    bad = []
    for first in range(0, len(array), _BLOCK):
        finite = np.isfinite(array[first : first + _BLOCK])
        if not finite.all():
            rows = finite.reshape(len(finite), -1).all(axis=1)
            bad.append(first + np.flatnonzero(~rows))
    return np.concatenate(bad) if bad else np.zeros(0, np.int64)


def nonfinite_episodes(data: Dataset) -> dict[str, np.ndarray]:
    """For each field holding NaN or inf, the sorted indices of the episodes whose values do."""
    out = {}
    for name in ("obs", "actions", "rewards"):
        rows = _bad_rows(getattr(data, name))
        if len(rows):
            out[name] = np.unique(np.searchsorted(data.episode_starts, rows, side="right") - 1)
    for name, values in (("final_obs", data.final_obs), ("episode return", data.episode_returns)):
        episodes = _bad_rows(values)
        if len(episodes):
            out[name] = episodes
    return out


def _without_nonfinite(data: Dataset, bad: dict[str, np.ndarray], shard_of: np.ndarray, nonfinite: str) -> Dataset:
    episodes = np.unique(np.concatenate(list(bad.values())))
    first = int(episodes[0])
    fields = ", ".join(name for name, found in bad.items() if first in found)
    where = data.shards[shard_of[first]]
    spread = len(np.unique(shard_of[episodes]))
    count = f"{len(episodes)} of {data.num_episodes} episodes" + (f" in {spread} shards" if spread > 1 else "")
    first_text = f"episode {data.episode_ids[first]}"
    if nonfinite == "error":
        verb = "holds" if len(episodes) == 1 else "hold"
        raise NonFiniteDataError(f"{where}: NaN or inf in the {fields} of {first_text}; {count} {verb} some")
    if len(episodes) == data.num_episodes:
        raise NonFiniteDataError(f"{where}: every episode holds NaN or inf (the first: {first_text}, in its {fields})")
    warnings.warn(
        f"{where}: dropped {count} holding NaN or inf (the first: {first_text}, in its {fields})",
        TdrpWarning,
        stacklevel=3,
    )
    return data.subset(np.setdiff1d(np.arange(data.num_episodes), episodes))
