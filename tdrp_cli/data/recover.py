"""`tdrp recover`: rewrite an unfinished or truncated shard into a valid one.

Keeps every chunk that is complete and passes its CRC, and of those every episode whose
`/tdrp/episode` message arrived; the steps of an episode that never ended are dropped.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from tdrp_cli.data.schema import EPISODE_TOPIC, METADATA_NAME, STEP_TOPIC, message_classes
from tdrp_cli.data.writer import CHUNK_SIZE, active_path
from tdrp_cli.errors import DatasetError, OptionError


@dataclass(frozen=True)
class RecoverReport:
    kept_episodes: int
    kept_steps: int
    dropped_episodes: int  # episodes whose steps were found but whose end was not
    dropped_steps: int
    was_complete: bool  # the input already had its footer
    output: Path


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


def recover(broken: Path, fixed: Path, force: bool = False) -> RecoverReport:
    if not broken.is_file():
        raise DatasetError(f"{broken}: no such file")
    if broken.stat().st_size == 0:
        raise DatasetError(f"{broken}: empty file, nothing to recover")
    if fixed.resolve() == broken.resolve():
        raise OptionError(f"{fixed}: the output must differ from the input (the input is never modified)")
    if fixed.exists() and not force:
        raise OptionError(f"{fixed}: already exists; pass --force to overwrite it")
    step_cls = message_classes()[0]
    header: Header | None = None
    metadata: list[Metadata] = []
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    pending: dict[int, list[Message]] = {}  # episode id -> its step messages so far
    complete: list[tuple[list[Message], Message]] = []
    was_complete = False
    episode_cls = message_classes()[1]
    for record in _records(broken):
        if isinstance(record, Header):
            header = record
        elif isinstance(record, Metadata):
            metadata.append(record)
        elif isinstance(record, Schema):
            schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            channels.setdefault(record.id, record)
        elif isinstance(record, Footer):
            was_complete = True
        elif isinstance(record, Message) and record.channel_id in channels:
            topic = channels[record.channel_id].topic
            if topic == STEP_TOPIC:
                step = step_cls()
                step.ParseFromString(record.data)
                pending.setdefault(step.episode, []).append(record)
            elif topic == EPISODE_TOPIC:
                summary = episode_cls()
                summary.ParseFromString(record.data)
                complete.append((pending.pop(summary.episode, []), record))
    if header is None:
        raise DatasetError(f"{broken}: not an MCAP file")
    if not any(m.name == METADATA_NAME for m in metadata):
        raise DatasetError(f"{broken}: not a tdrp dataset (no {METADATA_NAME} metadata survives)")
    tmp = active_path(fixed)
    with open(tmp, "wb") as stream:
        writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start(profile=header.profile, library=header.library)
        for record in metadata:
            writer.add_metadata(record.name, record.metadata)
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in schemas.items()}
        channel_ids = {cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata)
                       for cid, c in channels.items()}
        for steps, summary in complete:
            for msg in [*steps, summary]:
                writer.add_message(channel_ids[msg.channel_id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
            writer.flush()
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(tmp, fixed)
    return RecoverReport(
        kept_episodes=len(complete),
        kept_steps=sum(len(s) for s, _ in complete),
        dropped_episodes=len(pending),
        dropped_steps=sum(len(s) for s in pending.values()),
        was_complete=was_complete,
        output=fixed,
    )
