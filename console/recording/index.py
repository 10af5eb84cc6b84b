"""Find one's way in a recording without reading it: its channels, its chunks' times and places,
its metadata, and whether it is complete or was cut off, then its messages from any time on.

A finished file carries all of this in its summary (mcap's ``get_summary``),
read at the end of the file whatever its length. A file the recorder never
finished (the process was killed, the disk filled) has no summary: one pass
over the file's records rebuilds the same index from the chunks' headers and
the message indexes that follow each chunk, seeking past every chunk's
payload, so it costs a few bytes per chunk, never the images. Such a file
then plays like a finished one, up to the last whole chunk.

``messages`` reads the chunks that hold a time range, one at a time, in log
time order across topics (chunks may overlap in time: the serial and camera
threads stamp with their own clocks), holding only the chunks that overlap
the one being read. Memory is a few chunks, whatever the file's length.
"""

from __future__ import annotations

import heapq
import io
import struct
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import breakup_chunk
from mcap.writer import MCAP0_MAGIC

_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size and CRC, compression length
_MESSAGE_INDEX_HEAD = struct.Struct("<HI")  # channel id, length of the (time, offset) pairs
_PAIR_BYTES = 16
# a chunk's header (before its compression string) and then its payload's length
_CHUNK_FIXED = _CHUNK_HEAD.size


class RecordingError(Exception):
    """The file is not a recording this console can read (the reason in the message)."""


@dataclass(frozen=True)
class Cut:
    """Where a file that was never finished ends being readable."""

    at_byte: int  # the first byte of the first record that is not whole
    size_bytes: int  # the file's size
    last_message_ns: int | None  # the last log time in the readable chunks


@dataclass(frozen=True)
class RecordingIndex:
    """What a recording holds and where, without its payloads."""

    path: Path
    size_bytes: int
    header: Header
    channels: dict[int, Channel]
    schemas: dict[int, Schema]
    chunks: tuple[ChunkIndex, ...]  # in message start time order
    message_counts: dict[int, int]  # per channel id
    start_ns: int  # the first and last log time of any message (0, 0: none)
    end_ns: int
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    cut: Cut | None  # None: finished by the recorder, with its summary

    @property
    def complete(self) -> bool:
        return self.cut is None

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def topic_ids(self, topics: Iterable[str]) -> set[int]:
        wanted = set(topics)
        return {i for i, c in self.channels.items() if c.topic in wanted}

    def topic_count(self, topic: str) -> int:
        return sum(self.message_counts.get(i, 0) for i in self.topic_ids([topic]))

    def schema_name(self, channel: Channel) -> str:
        schema = self.schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""


def open_index(path: Path) -> RecordingIndex:
    """The index of ``path``: from its summary, or by one pass over its records where it has
    none. RecordingError where it is not an MCAP file; OSError where it cannot be read."""
    with path.open("rb") as f:
        if f.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:
            raise RecordingError(f"{path} is not an MCAP recording")
        size = path.stat().st_size
        f.seek(max(0, size - len(MCAP0_MAGIC)))
        summary = None
        if f.read() == MCAP0_MAGIC:  # a finished file ends as it starts
            f.seek(0)
            reader = make_reader(f)
            try:
                summary = reader.get_summary()
            except (McapError, struct.error, ValueError):
                summary = None  # a damaged end: read it as if it had none
        if summary is not None and summary.chunk_indexes and summary.statistics is not None:
            header = reader.get_header()
            stats = summary.statistics
            return RecordingIndex(
                path=path,
                size_bytes=size,
                header=header,
                channels=dict(summary.channels),
                schemas=dict(summary.schemas),
                chunks=tuple(sorted(summary.chunk_indexes, key=lambda c: c.message_start_time)),
                message_counts=dict(stats.channel_message_counts),
                start_ns=stats.message_start_time,
                end_ns=stats.message_end_time,
                metadata={m.name: dict(m.metadata) for m in reader.iter_metadata()},
                attachments={a.name: bytes(a.data) for a in reader.iter_attachments()},
                cut=None,
            )
        return _index_by_scanning(f, path, size)


def _index_by_scanning(f: BinaryIO, path: Path, size: int) -> RecordingIndex:
    """The index of a file without a summary, from its records' heads: each chunk's times and
    place, and the message indexes after it (a channel's count is its pairs' bytes / 16)."""
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    chunks: list[ChunkIndex] = []
    counts: Counter[int] = Counter()
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    header = Header(profile="", library="")
    position = len(MCAP0_MAGIC)
    finished = False
    f.seek(position)
    while True:
        head = f.read(_RECORD_HEAD.size)
        if len(head) < _RECORD_HEAD.size:
            break
        opcode, length = _RECORD_HEAD.unpack(head)
        body_at = position + _RECORD_HEAD.size
        if body_at + length > size:
            break  # the record the recorder was writing when it stopped
        if opcode == Opcode.CHUNK:
            start, end, uncompressed, _crc, name_length = _CHUNK_HEAD.unpack(f.read(_CHUNK_FIXED))
            compression = f.read(name_length).decode()
            (payload,) = struct.unpack("<Q", f.read(8))
            chunks.append(
                ChunkIndex(
                    message_start_time=start,
                    message_end_time=end,
                    chunk_start_offset=position,
                    chunk_length=_RECORD_HEAD.size + length,
                    message_index_offsets={},
                    message_index_length=0,
                    compression=compression,
                    compressed_size=payload,
                    uncompressed_size=uncompressed,
                )
            )
        elif opcode == Opcode.MESSAGE_INDEX and chunks:
            channel_id, pairs = _MESSAGE_INDEX_HEAD.unpack(f.read(_MESSAGE_INDEX_HEAD.size))
            chunks[-1].message_index_offsets[channel_id] = position
            chunks[-1].message_index_length += _RECORD_HEAD.size + length
            counts[channel_id] += pairs // _PAIR_BYTES
            if channel_id not in channels:  # registered in this chunk: read its Channel record
                _learn_records(f, chunks[-1], channels, schemas)
        elif opcode in (Opcode.HEADER, Opcode.METADATA, Opcode.ATTACHMENT, Opcode.SCHEMA):
            record = _read_record(opcode, f.read(length))
            if isinstance(record, Header):
                header = record
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Attachment):
                attachments[record.name] = bytes(record.data)
            elif isinstance(record, Schema):
                schemas[record.id] = record
        elif opcode == Opcode.CHANNEL:
            record = Channel.read(ReadDataStream(io.BytesIO(f.read(length))))
            channels[record.id] = record
        elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
            finished = opcode == Opcode.FOOTER
        position = body_at + length
        f.seek(position)
    if chunks and not chunks[-1].message_index_offsets:
        # the last chunk is whole but its message indexes were not written: count it from itself
        for record in _learn_records(f, chunks[-1], channels, schemas):
            if isinstance(record, Message):
                counts[record.channel_id] += 1
    times = [t for c in chunks for t in (c.message_start_time, c.message_end_time)]
    cut = None if finished else Cut(position, size, max(times) if times else None)
    return RecordingIndex(
        path=path,
        size_bytes=size,
        header=header,
        channels=channels,
        schemas=schemas,
        chunks=tuple(sorted(chunks, key=lambda c: c.message_start_time)),
        message_counts=dict(counts),
        start_ns=min(times) if times else 0,
        end_ns=max(times) if times else 0,
        metadata=metadata,
        attachments=attachments,
        cut=cut,
    )


def _read_record(opcode: int, body: bytes) -> Header | Metadata | Attachment | Schema:
    stream = ReadDataStream(io.BytesIO(body))
    kind = {
        Opcode.HEADER: Header,
        Opcode.METADATA: Metadata,
        Opcode.ATTACHMENT: Attachment,
        Opcode.SCHEMA: Schema,
    }[opcode]
    return kind.read(stream)


def _learn_records(
    f: BinaryIO, chunk: ChunkIndex, channels: dict[int, Channel], schemas: dict[int, Schema]
) -> list:
    """The records of one chunk, its channels and schemas learnt (the file position kept)."""
    here = f.tell()
    records = _chunk_records(f, chunk)
    f.seek(here)
    for record in records:
        if isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Schema):
            schemas[record.id] = record
    return records


def _chunk_records(f: BinaryIO, chunk: ChunkIndex) -> list:
    f.seek(chunk.chunk_start_offset + _RECORD_HEAD.size)
    return breakup_chunk(Chunk.read(ReadDataStream(f)))


@dataclass(frozen=True)
class Item:
    """One message as playback takes it."""

    log_time_ns: int
    topic: str
    encoding: str  # the channel's message encoding: "json", "protobuf"
    data: bytes


def messages(
    f: BinaryIO, index: RecordingIndex, topics: Iterable[str], starting_at_ns: int = 0
) -> Iterator[Item]:
    """The messages of ``topics`` with log time >= ``starting_at_ns``, in log time order (in
    file order at equal times), reading the chunks that may hold them one at a time."""
    wanted = index.topic_ids(topics)
    chunks = [
        c
        for c in index.chunks
        if c.message_end_time >= starting_at_ns
        # a chunk without message indexes (a cut-off file's last) may hold anything
        and (not c.message_index_offsets or wanted & c.message_index_offsets.keys())
    ]
    waiting: list[tuple[int, int, int, Item]] = []  # (log time, chunk, place in chunk, item)
    for number, chunk in enumerate(chunks):
        # every message before this chunk's first is final: no later chunk holds an earlier one
        while waiting and waiting[0][0] < chunk.message_start_time:
            yield heapq.heappop(waiting)[3]
        for place, record in enumerate(_chunk_records(f, chunk)):
            if (
                isinstance(record, Message)
                and record.channel_id in wanted
                and record.log_time >= starting_at_ns
            ):
                channel = index.channels[record.channel_id]
                item = Item(record.log_time, channel.topic, channel.message_encoding, record.data)
                heapq.heappush(waiting, (record.log_time, number, place, item))
    while waiting:
        yield heapq.heappop(waiting)[3]
