"""The top-level record framing of an MCAP file, walked before anything is parsed.

The reader (:mod:`puncture_rt.recording.reader`) first walks opcode + length of every
top-level record, so that it stops cleanly at the first incomplete record (a file cut
short by a killed process or a full disk) and skips damaged bytes to the next well-formed
chunk, as ``mcap recover`` does. What it finds wrong is a :class:`Problem`.
"""

from __future__ import annotations

import mmap
import struct
from dataclasses import dataclass, field
from typing import IO, Final

import numpy as np

from puncture_rt.recording.layout import MCAP_MAGIC

#: MCAP opcodes the reader acts on
OP_SCHEMA: Final = 0x03
OP_CHUNK: Final = 0x06
OP_FOOTER: Final = 0x02
OP_MESSAGE: Final = 0x05
OP_CHANNEL: Final = 0x04
OP_METADATA: Final = 0x0C
OP_DATA_END: Final = 0x0F
#: MCAP opcodes 0x01–0x0F are defined, 0x80–0xFF are private; anything else is damage
VALID_OPCODES: Final = frozenset(range(0x01, 0x10)) | frozenset(range(0x80, 0x100))
COMPRESSIONS: Final = ("", "zstd", "lz4")
#: largest chunk the reader decompresses, bytes (the writer's chunks are ≤ 64 MiB)
CHUNK_MAX: Final = 1 << 28


@dataclass(frozen=True, slots=True)
class Problem:
    """Damage found while reading, and what was done about it.

    Attributes
    ----------
    offset
        File offset of the record concerned, bytes.
    kind
        ``chunk`` (a chunk skipped or partly read), ``record`` (framing), ``channel``,
        ``schema``, ``metadata`` or ``samples`` (implausible samples dropped).
    reason
        What was wrong, in words.
    samples_lost
        Samples known to be lost (None: unknown, e.g. an undecodable chunk).
    """

    offset: int
    kind: str
    reason: str
    samples_lost: int | None = None

    def __str__(self) -> str:
        return f"{self.kind} at offset {self.offset}: {self.reason}"


@dataclass
class Frame:
    """Where the complete records end and what follows them."""

    end: int
    size: int
    has_footer: bool
    partial_opcode: int | None = None
    partial_have: int = 0
    partial_need: int = 0
    chunks: int = 0
    wanted: list[tuple[int, int, int]] = field(default_factory=list)
    data_end: bool = False
    problems: list[Problem] = field(default_factory=list)


def walk_frames(f: IO[bytes], size: int) -> Frame:
    """Walk the top-level record framing up to the footer or the first incomplete record.

    Returns where the complete records end and the (offset, opcode, length) of the
    records the reader needs (channels, chunks, metadata); message indexes and the
    summary section are skipped without being parsed.
    """
    pos = len(MCAP_MAGIC)
    frame = Frame(pos, size, False)
    wanted = (OP_SCHEMA, OP_CHANNEL, OP_CHUNK, OP_METADATA)
    f.seek(max(size - len(MCAP_MAGIC), 0))
    complete = size > 2 * len(MCAP_MAGIC) and f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    while pos < size:
        f.seek(pos)
        head = f.read(9)
        if len(head) < 9:
            frame.partial_have, frame.partial_need = len(head), 9
            break
        opcode, length = struct.unpack("<BQ", head)
        end = pos + 9 + length
        if opcode not in VALID_OPCODES or (end > size and complete):
            # damage, not a cut-short tail: skip to the next well-formed chunk, as `mcap recover` does
            nxt = _resync(f, pos + 1, size)
            what = f"invalid opcode 0x{opcode:02x}" if opcode not in VALID_OPCODES else \
                f"record length {length} runs past the end of the file"
            skipped = (nxt if nxt is not None else size) - pos
            frame.problems.append(Problem(pos, "record", f"{what}; {skipped} bytes skipped"
                                          + ("" if nxt is not None else " (no readable chunk after it)")))
            if nxt is None:
                pos = size
                break
            pos = nxt
            continue
        if end > size:
            frame.partial_opcode, frame.partial_have, frame.partial_need = opcode, size - pos, 9 + length
            break
        if opcode == OP_FOOTER:
            frame.has_footer = True
            pos = end
            break
        if opcode in wanted and not _in_summary(opcode, frame):
            frame.wanted.append((pos, opcode, length))
        if opcode == OP_CHUNK:
            frame.chunks += 1
        if opcode == OP_DATA_END:
            frame.data_end = True
        pos = end
    frame.end = pos
    return frame


def _chunk_header_ok(buf: bytes | mmap.mmap, pos: int, size: int) -> bool:
    """Whether a well-formed Chunk record starts at ``pos`` (used to resynchronise)."""
    if pos + 9 + 40 > size or buf[pos] != OP_CHUNK:
        return False
    (length,) = struct.unpack_from("<Q", buf, pos + 1)
    if pos + 9 + length > size:
        return False
    body = pos + 9
    (usize,) = struct.unpack_from("<Q", buf, body + 16)
    (clen,) = struct.unpack_from("<I", buf, body + 28)
    if clen > 4 or usize > CHUNK_MAX or body + 32 + clen + 8 > size:
        return False
    if bytes(buf[body + 32:body + 32 + clen]).decode("ascii", "replace") not in COMPRESSIONS:
        return False
    (dlen,) = struct.unpack_from("<Q", buf, body + 32 + clen)
    return 32 + clen + 8 + dlen == length


def _resync(f: IO[bytes], start: int, size: int) -> int | None:
    """Offset of the next well-formed Chunk record at or after ``start`` (None: none)."""
    try:
        mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError):
        return None
    with mm:
        pos = start
        while True:
            pos = mm.find(bytes([OP_CHUNK]), pos, size)
            if pos < 0:
                return None
            if _chunk_header_ok(mm, pos, size):
                return pos
            pos += 1


def _in_summary(opcode: int, frame: Frame) -> bool:
    """Records after DataEnd are summary repeats (channels): not needed again."""
    return frame.data_end


def truncation_warning(frame: Frame, n_samples: int, samples: np.ndarray) -> str:
    tail = frame.size - frame.end
    parts = ["file truncated: no footer, so the summary and metadata 'summary' are absent"]
    if tail:
        what = "record"
        if frame.partial_opcode == OP_CHUNK:
            what = "chunk"
        parts.append(
            f"{tail} bytes after the last complete record at offset {frame.end} are ignored "
            f"(a partial {what}: {frame.partial_have} of {frame.partial_need} bytes)"
        )
    last = f"{float(samples['t_s'][-1]):.4f} s (seq {int(samples['seq'][-1])})" if n_samples else "none"
    parts.append(f"read {frame.chunks} complete chunks, {n_samples} samples, last sample at {last}")
    return "; ".join(parts)
