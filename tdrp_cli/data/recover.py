"""`tdrp recover`: rewrite an unfinished or truncated shard into a valid one.

Keeps every chunk that is complete and passes its CRC, and of those every episode whose
`/tdrp/episode` message arrived; the steps of an episode that never ended are dropped.
Messages are copied byte for byte, log times included.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from tdrp_cli.artifacts import atomic_output, check_new_output, temporary_path
from tdrp_cli.data.schema import EPISODE_TOPIC, METADATA_NAME, STEP_TOPIC, message_classes
from tdrp_cli.data.writer import CHUNK_SIZE
from tdrp_cli.errors import DatasetError, OptionError


@dataclass(frozen=True)
class RecoverReport:
    kept_episodes: int
    kept_steps: int
    dropped_episodes: int  # episodes whose steps were found but whose end was not
    dropped_steps: int
    was_complete: bool  # the input already had its footer
    output: Path


@dataclass
class _Salvage:
    """What survives of a damaged shard, in file order."""

    header: Header | None = None
    metadata: list[Metadata] = field(default_factory=list)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    episodes: list[tuple[list[Message], Message]] = field(default_factory=list)  # (steps, summary)
    open_episodes: dict[int, list[Message]] = field(default_factory=dict)
    complete_file: bool = False

    def add(self, record) -> None:
        if isinstance(record, Header):
            self.header = record
        elif isinstance(record, Metadata):
            self.metadata.append(record)
        elif isinstance(record, Schema):
            self.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            self.channels.setdefault(record.id, record)
        elif isinstance(record, Footer):
            self.complete_file = True
        elif isinstance(record, Message) and record.channel_id in self.channels:
            self._message(record)

    def _message(self, message: Message) -> None:
        step_cls, episode_cls = message_classes()
        topic = self.channels[message.channel_id].topic
        if topic == STEP_TOPIC:
            step = step_cls.FromString(message.data)
            self.open_episodes.setdefault(step.episode, []).append(message)
        elif topic == EPISODE_TOPIC:
            summary = episode_cls.FromString(message.data)
            self.episodes.append((self.open_episodes.pop(summary.episode, []), message))


def _records(path: Path):
    """Records of `path` in order, chunks expanded, until the first damaged or missing byte."""
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    yield from breakup_chunk(record, validate_crc=True)
                else:
                    yield record
        except (McapError, CRCValidationError, struct.error, ValueError, EOFError):
            return


def _check_paths(broken: Path, fixed: Path, force: bool) -> None:
    if not broken.is_file():
        raise DatasetError(f"{broken}: no such file")
    if broken.stat().st_size == 0:
        raise DatasetError(f"{broken}: empty file, nothing to recover")
    if fixed.resolve() == broken.resolve():
        raise OptionError(f"{fixed}: the output must differ from the input (the input is never modified)")
    if temporary_path(fixed).resolve() == broken.resolve():
        raise OptionError(f"{fixed}: its temporary name is the input {broken}; choose another output name")
    check_new_output(fixed, force)


def _write(salvage: _Salvage, fixed: Path) -> None:
    with atomic_output(fixed) as tmp, open(tmp, "wb") as stream:
        writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start(profile=salvage.header.profile, library=salvage.header.library)
        for record in salvage.metadata:
            writer.add_metadata(record.name, record.metadata)
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in salvage.schemas.items()}
        channel_ids = {
            cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata)
            for cid, c in salvage.channels.items()
        }
        for steps, summary in salvage.episodes:
            for msg in [*steps, summary]:
                writer.add_message(channel_ids[msg.channel_id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
            writer.flush()  # one chunk per episode, as the recorder writes them
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())


def recover(broken: Path, fixed: Path, force: bool = False) -> RecoverReport:
    """Write every complete episode of `broken` to `fixed`; `broken` is only read."""
    _check_paths(broken, fixed, force)
    salvage = _Salvage()
    for record in _records(broken):
        salvage.add(record)
    if salvage.header is None:
        raise DatasetError(f"{broken}: not an MCAP file")
    if not any(m.name == METADATA_NAME for m in salvage.metadata):
        raise DatasetError(f"{broken}: not a tdrp dataset (no {METADATA_NAME} metadata survives)")
    _write(salvage, fixed)
    return RecoverReport(
        kept_episodes=len(salvage.episodes),
        kept_steps=sum(len(steps) for steps, _ in salvage.episodes),
        dropped_episodes=len(salvage.open_episodes),
        dropped_steps=sum(len(steps) for steps in salvage.open_episodes.values()),
        was_complete=salvage.complete_file,
        output=fixed,
    )
