"""`tdrp recover`: rewrite an unfinished or truncated shard into a valid one.

Keeps every chunk that is complete and passes its CRC, and of those every episode whose
`/tdrp/episode` message arrived; the steps of an episode that never ended are dropped. Damaged
bytes in the middle (a bad disk block, a bit flip) are skipped up to the next intact chunk, so
every episode after them is kept too; the report counts what could not be.
Messages are copied byte for byte, log times included.
"""

from __future__ import annotations

import mmap
import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk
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
    was_complete: bool  # the input already had its footer and no damage
    output: Path
    damaged_regions: int = 0  # runs of unreadable bytes with intact data after them
    unreadable_bytes: int = 0  # in those regions and in an unreadable end (an unfinished write)
    missing_episodes: int = 0  # episode numbers between kept ones that no readable byte holds

    @property
    def lost_episodes(self) -> int:
        return self.dropped_episodes + self.missing_episodes


@dataclass
class _Salvage:
    """What survives of a damaged shard, in file order."""

    header: Header | None = None
    metadata: list[Metadata] = field(default_factory=list)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    episodes: list[tuple[list[Message], Message]] = field(default_factory=list)  # (steps, summary)
    open_episodes: dict[int, list[Message]] = field(default_factory=dict)
    episode_ids: list[int] = field(default_factory=list)
    complete_file: bool = False
    statistics: Statistics | None = None  # the summary's counts: what the file held when it was closed
    _messages: list[Message] = field(default_factory=list)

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
        elif isinstance(record, Statistics):
            self.statistics = record
        elif isinstance(record, Message):
            self._messages.append(record)

    def finish(self) -> None:
        """Sort the messages into episodes, once every channel is known: the first chunk, which
        defines them, may be the damaged one, and the summary section repeats them."""
        for message in self._messages:
            if message.channel_id in self.channels:
                self._message(message)
        self._messages.clear()

    def _message(self, message: Message) -> None:
        step_cls, episode_cls = message_classes()
        topic = self.channels[message.channel_id].topic
        if topic == STEP_TOPIC:
            step = step_cls.FromString(message.data)
            self.open_episodes.setdefault(step.episode, []).append(message)
        elif topic == EPISODE_TOPIC:
            summary = episode_cls.FromString(message.data)
            self.episodes.append((self.open_episodes.pop(summary.episode, []), message))
            self.episode_ids.append(summary.episode)

    def missing_episodes(self) -> int:
        """Episode numbers from the shard's first (as its metadata records it, else the first
        seen) to the last seen that nothing readable holds: collect numbers them contiguously."""
        seen = set(self.episode_ids) | set(self.open_episodes)
        if not seen:
            return 0
        recorded = [m.metadata.get("first_episode") for m in self.metadata if m.name == METADATA_NAME]
        first = int(recorded[0]) if recorded and recorded[0] is not None else min(seen)
        gaps = max(seen) - min(first, min(seen)) + 1 - len(seen)
        counted = [cid for cid, c in self.channels.items() if c.topic == EPISODE_TOPIC]
        if self.statistics is None or not counted:
            return gaps
        closed_with = self.statistics.channel_message_counts.get(counted[0], 0)  # every episode, damaged or not
        return max(gaps, closed_with - len(self.episode_ids) - len(self.open_episodes))


MAGIC = b"\x89MCAP0\r\n"
_PREFIX = 9  # a record's opcode (1 byte) and body length (8 bytes)
_OPCODES = frozenset(int(op) for op in Opcode)
_COMPRESSIONS = (b"", b"zstd", b"lz4")


@dataclass
class _Damage:
    """Bytes no record could be read from: regions followed by intact data, and an unreadable end."""

    regions: int = 0
    skipped_bytes: int = 0
    tail_bytes: int = 0


def _plausible_chunk(mm: mmap.mmap, body: int, length: int) -> bool:
    """The fixed fields of a chunk record agree with its length and name a compression: cheap,
    and almost never true of bytes that are not a chunk, so a resync tries few candidates."""
    if length < 40 or body + length > len(mm):
        return False
    compression_length = int.from_bytes(mm[body + 28 : body + 32], "little")
    if compression_length > 4 or mm[body + 32 : body + 32 + compression_length] not in _COMPRESSIONS:
        return False
    data_length = int.from_bytes(mm[body + 32 + compression_length : body + 40 + compression_length], "little")
    return 40 + compression_length + data_length == length


def _record_at(mm: mmap.mmap, pos: int, resync: bool = False) -> tuple[list, int] | None:
    """The record at `pos` (a chunk: the records inside it, its CRC checked) and where the next
    starts; None if no valid record starts there. A resync accepts only a chunk with a CRC."""
    if pos + _PREFIX > len(mm):
        return None
    opcode, length = mm[pos], int.from_bytes(mm[pos + 1 : pos + _PREFIX], "little")
    end = pos + _PREFIX + length
    if opcode not in _OPCODES or end > len(mm):
        return None
    if opcode == Opcode.CHUNK and not _plausible_chunk(mm, pos + _PREFIX, length):
        return None
    if resync and (opcode != Opcode.CHUNK or mm[pos + 33 : pos + 37] == b"\0\0\0\0"):
        return None
    mm.seek(pos)
    try:
        record = next(iter(StreamReader(mm, skip_magic=True, emit_chunks=True).records))
        records = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
    except Exception:  # any failure to parse is damage: CRC, decompression, a field cut short
        return None
    return records, end


def _next_chunk(mm: mmap.mmap, start: int) -> int | None:
    """Where the next intact chunk after damage starts, if any."""
    pos = mm.find(bytes([Opcode.CHUNK]), start)
    while pos != -1:
        if _record_at(mm, pos, resync=True) is not None:
            return pos
        pos = mm.find(bytes([Opcode.CHUNK]), pos + 1)
    return None


def _summary_records(path: Path) -> list:
    """The summary section's records (schemas, channels, statistics) and the footer, read from the
    footer at the end: they tell what the data section held even where its bytes are damaged."""
    footer_at = -(len(MAGIC) + _PREFIX + 20)  # a footer's body is 20 bytes
    with open(path, "rb") as stream, mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        if len(mm) < 2 * len(MAGIC) - footer_at or mm[-len(MAGIC) :] != MAGIC:
            return []
        found = _record_at(mm, len(mm) + footer_at)
        if found is None or not isinstance(found[0][0], Footer):
            return []
        footer, pos, records = found[0][0], found[0][0].summary_start, []
        while 0 < pos < len(mm) + footer_at:
            found = _record_at(mm, pos)
            if found is None:
                break
            records += found[0]
            pos = found[1]
        return [*records, footer]


def _records(path: Path, damage: _Damage):
    """Records of `path` in order, chunks expanded. Past damaged bytes it resynchronises on the
    next intact chunk (its CRC checked), so one bad chunk costs only its own episodes."""
    with open(path, "rb") as stream, mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        if mm[: len(MAGIC)] != MAGIC:
            return
        pos = len(MAGIC)
        while pos < len(mm):
            found = _record_at(mm, pos)
            if found is None:
                resume = _next_chunk(mm, pos + 1)
                if resume is None:
                    damage.tail_bytes = len(mm) - pos
                    return
                damage.regions += 1
                damage.skipped_bytes += resume - pos
                pos = resume
                continue
            records, pos = found
            yield from records
            if any(isinstance(r, Footer) for r in records):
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
        header = salvage.header or Header(profile="", library="")  # a damaged header holds nothing else
        writer.start(profile=header.profile, library=header.library)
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
    salvage, damage = _Salvage(), _Damage()
    for record in _records(broken, damage):
        salvage.add(record)
    for record in _summary_records(broken):
        salvage.add(record)
    salvage.finish()
    if salvage.header is None and not salvage.metadata:
        raise DatasetError(f"{broken}: not an MCAP file")
    if not any(m.name == METADATA_NAME for m in salvage.metadata):
        raise DatasetError(f"{broken}: not a tdrp dataset (no {METADATA_NAME} metadata survives)")
    _write(salvage, fixed)
    return RecoverReport(
        kept_episodes=len(salvage.episodes),
        kept_steps=sum(len(steps) for steps, _ in salvage.episodes),
        dropped_episodes=len(salvage.open_episodes),
        dropped_steps=sum(len(steps) for steps in salvage.open_episodes.values()),
        was_complete=salvage.complete_file and damage.regions == 0,
        output=fixed,
        damaged_regions=damage.regions,
        unreadable_bytes=damage.skipped_bytes + damage.tail_bytes,
        missing_episodes=salvage.missing_episodes(),
    )
