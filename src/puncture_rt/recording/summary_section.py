"""The summary section of a recording: what MCAP readers use to seek without scanning.

Written once by :meth:`McapRecorder.close <puncture_rt.recording.writer.McapRecorder.close>`
after DataEnd: the schemas and channels again, the statistics, the chunk and metadata
indexes, and one SummaryOffset per group; the Footer's CRC covers them (and the Footer's
own fields up to the CRC), as the MCAP specification asks.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class SummaryMaterial:
    """What the recorder gathered for the summary (``mcap.records`` objects and counts).

    Attributes
    ----------
    schemas, channels, chunk_indexes, metadata_indexes
        The records of each summary group, in file order (the chunk indexes may be an
        iterator, built as they are written).
    counts
        Channel id → messages written.
    start_time, end_time
        Log time of the first and last message, ns since the epoch.
    chunk_count, metadata_count
        Chunks and Metadata records written.
    """

    schemas: list[Any]
    channels: list[Any]
    chunk_indexes: Iterable[Any]
    metadata_indexes: list[Any]
    counts: dict[int, int]
    start_time: int
    end_time: int
    chunk_count: int
    metadata_count: int


@dataclass(frozen=True)
class SummarySection:
    """The serialised section: its bytes, where its SummaryOffset records start, and the Footer's CRC."""

    data: bytes
    offset_start: int
    crc: int


def summary_section(m: SummaryMaterial, summary_start: int) -> SummarySection:
    """Serialise the summary section that starts at file offset ``summary_start``."""
    from mcap.data_stream import RecordBuilder
    from mcap.opcode import Opcode
    from mcap.records import Statistics, SummaryOffset

    builder = RecordBuilder()
    stats = Statistics(
        message_count=sum(m.counts.values()),
        schema_count=len(m.schemas),
        channel_count=len(m.channels),
        attachment_count=0,
        metadata_count=m.metadata_count,
        chunk_count=m.chunk_count,
        message_start_time=m.start_time,
        message_end_time=m.end_time,
        channel_message_counts=dict(m.counts),
    )
    groups = (
        (Opcode.SCHEMA, m.schemas),
        (Opcode.CHANNEL, m.channels),
        (Opcode.STATISTICS, [stats]),
        (Opcode.CHUNK_INDEX, m.chunk_indexes),
        (Opcode.METADATA_INDEX, m.metadata_indexes),
    )
    offsets: list[SummaryOffset] = []
    for opcode, records in groups:
        group_start = builder.count
        for rec in records:
            rec.write(builder)
        offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + group_start,
                                     group_length=builder.count - group_start))
    offset_start = summary_start + builder.count
    for off in offsets:
        off.write(builder)
    data = builder.end()
    crc = zlib.crc32(data)
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start), crc)
    return SummarySection(data=data, offset_start=offset_start, crc=crc)
