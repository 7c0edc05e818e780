"""Read a recording back into numpy, tolerating files cut short by a killed process.

The file is read sequentially, like ``mcap.stream_reader.StreamReader``, but the
top-level record framing (opcode + length) is walked first so that the reader stops
cleanly at the first incomplete record, and message indexes (one Python object per
message in ``mcap``) are skipped; channels, chunks and metadata are parsed with
``mcap.records``. It does not need the summary section. A file without a footer
(the process was killed, or the disk filled) is read up to its last complete chunk and
flagged ``truncated`` with a warning saying what is missing.

Old files: a version-1 recording (field names f_uN, u_V, H_hat, Xi, ...; JSON events)
has the same sample byte layout, so it is read with the current names; JSON events are
decoded as JSON, CDR ``puncture_rt/msg/Event`` messages from their ``detail_json``.

Samples are decoded without a per-message Python object: each ``/puncture/sample``
message is ``CDR_HEADER + packed SAMPLE_DTYPE record + CDR string``, so the fixed parts
are joined into one buffer and viewed with ``np.frombuffer``.

Damage is read around, as ``mcap recover`` does: every chunk is decoded on its own, and
a chunk that cannot be decompressed, fails its CRC, or breaks the record framing is
reported in :attr:`Recording.problems` while the good chunks are read. A chunk whose CRC
is zero (not computed) is checked for plausibility instead (``t_s`` must equal
``t_ns``·1e-9, ``seq`` must rise, state/flags must be valid values, floats must not
be astronomically large); the implausible samples are dropped and reported. A record
with an invalid opcode in a complete file is skipped to the next well-formed chunk.
Channels on our topics with another schema, and metadata of the wrong shape, are
ignored with a problem entry, never a traceback.
"""

from __future__ import annotations

import json
import mmap
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from collections.abc import Callable
from typing import IO, Any, Final

import numpy as np

from puncture_rt.core.errors import RecordingError
from puncture_rt.core import sample as _sample
from puncture_rt.core.sample import SAMPLE_DTYPE, SCHEMA_VERSION
from puncture_rt.recording.schema import (CDR_HEADER, EVENT_SCHEMA_NAME, SCHEMA_NAME, decode_event_cdr, event_seq_signed,
                                          sample_schema_version)
from puncture_rt.recording.layout import EVENT_TOPIC, MCAP_MAGIC, SAMPLE_TOPIC

_OP_SCHEMA: Final = 0x03
_OP_CHUNK: Final = 0x06
_OP_FOOTER: Final = 0x02
_OP_MESSAGE: Final = 0x05
_OP_CHANNEL: Final = 0x04
_OP_METADATA: Final = 0x0C
_OP_DATA_END: Final = 0x0F
_REC_SIZE: Final = SAMPLE_DTYPE.itemsize
#: offset of the CDR body inside a Message record: opcode+length (9) + fixed fields (22)
_DATA_OFF: Final = 9 + 22
_BODY_OFF: Final = _DATA_OFF + len(CDR_HEADER)
#: the shortest sample Message record: header, CDR header, record, string length, NUL
_SAMPLE_MIN: Final = _BODY_OFF + _REC_SIZE + 4 + 1
#: MCAP opcodes 0x01–0x0F are defined, 0x80–0xFF are private; anything else is damage
_VALID_OPCODES: Final = frozenset(range(0x01, 0x10)) | frozenset(range(0x80, 0x100))
_COMPRESSIONS: Final = ("", "zstd", "lz4")
#: largest chunk the reader decompresses, bytes (the writer's chunks are ≤ 64 MiB)
_CHUNK_MAX: Final = 1 << 28
_FLAGS_ALL: Final = (_sample.FLAG_X_VALID | _sample.FLAG_F_VALID | _sample.FLAG_READ_ERROR
                     | _sample.FLAG_WRITE_ERROR | _sample.FLAG_LIMITED)
#: lifecycle states are 0 … 5 (puncture_rt.core.lifecycle.State; recording does not import loop)
_STATE_MAX: Final = 5
#: a recorded float beyond this is a flipped exponent bit, not a measurement
_FLOAT_MAX: Final = 1e30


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


class _ChunkDamage(ValueError):
    """A decompressed chunk's record framing is broken (raised inside the collector)."""


@dataclass
class Recording:
    """A recording read back.

    Attributes
    ----------
    samples
        All samples in file order, :data:`~puncture_rt.core.sample.SAMPLE_DTYPE`.
    phase_names
        Phase names indexed by ``samples["phase"]``.
    events
        ``/puncture/event`` messages as dicts (``t_ns``, ``seq``, ``kind``, ``detail``).
    metadata
        Metadata name → {key: decoded JSON value}, e.g. ``metadata["run"]["config"]``.
    truncated
        True when the file has no footer (summary absent; the tail was lost).
    warning
        What is missing or damaged (truncation and :attr:`problems`), one line; None for
        a sound file.
    problems
        Every damaged record found, in file order (empty for a sound file).
    path
        The file read.
    schema_version
        Version of the file's sample schema (:data:`~puncture_rt.core.sample.SCHEMA_VERSION`
        for current files, 1 for files with the old field names).
    foreign
        Why this is not a puncture-rt recording (no ``/puncture/sample`` channel with the
        ``puncture_rt/msg/Sample`` schema), or None when it is one; see :func:`foreign_problem`.
    """

    samples: np.ndarray
    phase_names: list[str]
    events: list[dict[str, Any]] = field(default_factory=list)
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    truncated: bool = False
    warning: str | None = None
    path: str = ""
    problems: list[Problem] = field(default_factory=list)
    schema_version: int = SCHEMA_VERSION
    foreign: str | None = None


@dataclass
class _Frame:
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


def _walk_frames(f: IO[bytes], size: int) -> _Frame:
    """Walk the top-level record framing up to the footer or the first incomplete record.

    Returns where the complete records end and the (offset, opcode, length) of the
    records the reader needs (channels, chunks, metadata); message indexes and the
    summary section are skipped without being parsed.
    """
    pos = len(MCAP_MAGIC)
    frame = _Frame(pos, size, False)
    wanted = (_OP_SCHEMA, _OP_CHANNEL, _OP_CHUNK, _OP_METADATA)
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
        if opcode not in _VALID_OPCODES or (end > size and complete):
            # damage, not a cut-short tail: skip to the next well-formed chunk, as `mcap recover` does
            nxt = _resync(f, pos + 1, size)
            what = f"invalid opcode 0x{opcode:02x}" if opcode not in _VALID_OPCODES else \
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
        if opcode == _OP_FOOTER:
            frame.has_footer = True
            pos = end
            break
        if opcode in wanted and not _in_summary(opcode, frame):
            frame.wanted.append((pos, opcode, length))
        if opcode == _OP_CHUNK:
            frame.chunks += 1
        if opcode == _OP_DATA_END:
            frame.data_end = True
        pos = end
    frame.end = pos
    return frame


def _chunk_header_ok(buf: bytes | mmap.mmap, pos: int, size: int) -> bool:
    """Whether a well-formed Chunk record starts at ``pos`` (used to resynchronise)."""
    if pos + 9 + 40 > size or buf[pos] != _OP_CHUNK:
        return False
    (length,) = struct.unpack_from("<Q", buf, pos + 1)
    if pos + 9 + length > size:
        return False
    body = pos + 9
    (usize,) = struct.unpack_from("<Q", buf, body + 16)
    (clen,) = struct.unpack_from("<I", buf, body + 28)
    if clen > 4 or usize > _CHUNK_MAX or body + 32 + clen + 8 > size:
        return False
    if bytes(buf[body + 32:body + 32 + clen]).decode("ascii", "replace") not in _COMPRESSIONS:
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
            pos = mm.find(bytes([_OP_CHUNK]), pos, size)
            if pos < 0:
                return None
            if _chunk_header_ok(mm, pos, size):
                return pos
            pos += 1


def _in_summary(opcode: int, frame: _Frame) -> bool:
    """Records after DataEnd are summary repeats (channels): not needed again."""
    return frame.data_end


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if size > _CHUNK_MAX:
        raise ValueError(f"implausible uncompressed size {size} bytes")
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        try:
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        except zstandard.ZstdError as exc:
            raise ValueError(f"zstd: {exc}") from None
    if compression == "lz4":
        import lz4.frame

        return bytes(lz4.frame.decompress(data))
    raise ValueError(f"unsupported chunk compression {compression!r}")


def _decode_metadata(values: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, text in values.items():
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text
    return out


class _SchemaMismatch(ValueError):
    """The file's sample schema is not one this reader knows."""


class _Collector:
    """Accumulates decoded chunk contents."""

    def __init__(self) -> None:
        self.topics: dict[int, str] = {}
        self.encodings: dict[int, str] = {}
        self.schema_version = SCHEMA_VERSION
        self.event_seq_signed = False  # version 2's Event had an int64 seq
        self.bodies: list[np.ndarray] = []
        self.names: dict[int, str] = {}
        self.events: list[dict[str, Any]] = []
        #: schema id → (name, encoding)
        self.schemas: dict[int, tuple[str, str]] = {}
        #: channels on our topics whose schema is not ours: id → why they are skipped
        self.foreign: dict[int, str] = {}

    def schema(self, schema_id: int, name: str, encoding: str, data: bytes = b"") -> None:
        """Learn a schema, and the sample schema's version before any sample is decoded.

        Raises
        ------
        _SchemaMismatch
            The sample fields are not a known version's.
        """
        self.schemas[schema_id] = (name, encoding)
        if name == SCHEMA_NAME:
            try:
                self.schema_version = sample_schema_version(data.decode(errors="replace"))
            except ValueError as exc:
                raise _SchemaMismatch(f"schema {SCHEMA_NAME}: {exc}") from exc
        elif name == EVENT_SCHEMA_NAME and encoding == "ros2msg":
            self.event_seq_signed = event_seq_signed(data.decode(errors="replace"))

    def channel(self, channel_id: int, topic: str, schema_id: int | None = None,
                message_encoding: str | None = None) -> None:
        """Register a channel; one on our topic with another schema is skipped (recorded in ``foreign``)."""
        # events: CDR since schema version 2, JSON in version-1 files
        want = {SAMPLE_TOPIC: (SCHEMA_NAME, ("cdr",)), EVENT_TOPIC: (EVENT_SCHEMA_NAME, ("cdr", "json"))}.get(topic)
        if want is not None and schema_id is not None:
            name = self.schemas.get(schema_id, ("?", "?"))[0]
            if name != want[0] or message_encoding not in want[1]:
                self.foreign[channel_id] = (f"channel {channel_id} on {topic} has schema {name!r} and encoding "
                                            f"{message_encoding!r}, not {want[0]!r}/{'|'.join(want[1])!r}: "
                                            "its messages are skipped")
                self.topics.pop(channel_id, None)
                return
        self.topics[channel_id] = topic
        self.encodings[channel_id] = message_encoding or ""

    def event(self, channel_id: int, data: bytes) -> None:
        """Decode one event: CDR ``puncture_rt/msg/Event`` or (version 1 files) JSON."""
        try:
            if self.encodings.get(channel_id) == "cdr":
                t_ns, seq, kind, detail = decode_event_cdr(data, seq_signed=self.event_seq_signed)
                ev: Any = {"t_ns": t_ns, "seq": seq, "kind": kind, "detail": json.loads(detail)}
            else:
                ev = json.loads(data)
        except (ValueError, UnicodeDecodeError, RecursionError, struct.error, IndexError):
            ev = None
        self.events.append(ev if isinstance(ev, dict) else {"kind": "undecodable", "raw": data.hex()})

    def chunk(self, raw: bytes) -> None:
        """Walk one decompressed chunk and collect its samples and events."""
        unpack = struct.Struct("<BQH").unpack_from
        buf = np.frombuffer(raw, dtype=np.uint8)
        n = len(raw)
        pos = 0
        sample_ids, event_ids = self._ids()
        while pos + 11 <= n:
            opcode, length, channel_id = unpack(raw, pos)
            end = pos + 9 + length
            if end > n:
                raise _ChunkDamage(f"a record at byte {pos} of the chunk runs past its end")
            if opcode == _OP_MESSAGE and channel_id in sample_ids:
                if 9 + length < _SAMPLE_MIN:
                    raise _ChunkDamage(f"a sample message at byte {pos} of the chunk is {9 + length} bytes, "
                                       f"shorter than the {_SAMPLE_MIN} of one sample")
                # a run of same-size sample messages is a strided 2-D view of the chunk
                k = self._run_length(raw, buf, pos, 9 + length, channel_id)
                slab = np.lib.stride_tricks.as_strided(
                    buf[pos:], shape=(k, 9 + length), strides=(9 + length, 1), writeable=False
                )
                body = np.ascontiguousarray(slab[:, _BODY_OFF:_BODY_OFF + _REC_SIZE])
                self.bodies.append(body)
                self._learn_names(raw, pos, 9 + length, body[:, _REC_SIZE - 4])
                end = pos + k * (9 + length)
            elif opcode == _OP_MESSAGE and channel_id in event_ids:
                self.event(channel_id, raw[pos + _DATA_OFF:end])
            elif opcode == _OP_CHANNEL:
                self._inner_channel(raw[pos + 9:end])
                sample_ids, event_ids = self._ids()
            elif opcode == _OP_SCHEMA:
                self._inner_schema(raw[pos + 9:end])
            elif opcode not in _VALID_OPCODES:
                raise _ChunkDamage(f"invalid opcode 0x{opcode:02x} at byte {pos} of the chunk")
            pos = end

    def _ids(self) -> tuple[set[int], set[int]]:
        return (
            {cid for cid, t in self.topics.items() if t == SAMPLE_TOPIC},
            {cid for cid, t in self.topics.items() if t == EVENT_TOPIC},
        )

    @staticmethod
    def _run_length(raw: bytes, buf: np.ndarray, pos: int, size: int, channel_id: int) -> int:
        """How many records from ``pos`` on are sample messages of the same size."""
        m = (len(raw) - pos) // size
        if m < 2 or raw[pos + size:pos + size + 11] != raw[pos:pos + 11]:
            return 1
        heads = np.lib.stride_tricks.as_strided(buf[pos:], shape=(m, 11), strides=(size, 1), writeable=False)
        ok = (heads == buf[pos:pos + 11]).all(axis=1)
        return m if bool(ok.all()) else int(np.argmin(ok))

    def _learn_names(self, raw: bytes, pos: int, size: int, phases: np.ndarray) -> None:
        """Decode the phase-name string of the first message of each new phase index."""
        for ph in np.unique(phases).tolist():
            if ph in self.names:
                continue
            k = int(np.argmax(phases == ph))
            first = pos + k * size + _BODY_OFF + _REC_SIZE
            slen = int.from_bytes(raw[first:first + 4], "little")
            if first + 4 + slen > pos + (k + 1) * size:
                raise _ChunkDamage(f"a phase-name string at byte {first} of the chunk runs past its message")
            self.names[ph] = raw[first + 4:first + 4 + max(slen - 1, 0)].decode(errors="replace")

    def _inner_channel(self, payload: bytes) -> None:
        from mcap.records import Channel

        ch = _parse_inner(Channel.read, payload, "channel")
        self.channel(ch.id, ch.topic, ch.schema_id, ch.message_encoding)

    def _inner_schema(self, payload: bytes) -> None:
        from mcap.records import Schema

        sc = _parse_inner(Schema.read, payload, "schema")
        self.schema(sc.id, sc.name, sc.encoding, sc.data)


def _parse_inner(read: Callable[[Any], Any], payload: bytes, what: str) -> Any:
    """Parse a record found inside a chunk; damage becomes :class:`_ChunkDamage`."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError

    try:
        return read(ReadDataStream(BytesIO(payload)))
    except (McapError, *_PARSE_ERRORS) as exc:
        raise _ChunkDamage(f"a {what} record in the chunk cannot be parsed: {exc}") from None


def _check_phase_layout() -> None:
    # The reader takes the phase byte at a fixed offset; keep it honest.
    if SAMPLE_DTYPE.fields is None or SAMPLE_DTYPE.fields["phase"][1] != _REC_SIZE - 4:
        raise AssertionError("reader assumes 'phase' is the 4th-last byte of SAMPLE_DTYPE")


_check_phase_layout()


def read_recording(path: str | Path, *, progress: Callable[[int, int], None] | None = None) -> Recording:
    """Read an MCAP recording written by :class:`~puncture_rt.recording.writer.McapRecorder`.

    Parameters
    ----------
    path
        The ``.mcap`` file.
    progress
        Called with (bytes read, file size) after each chunk (for a progress bar).

    Returns
    -------
    Recording
        Samples, phase names, events and metadata; ``truncated``/``warning`` set when the
        file was cut short (read up to its last complete chunk); ``problems`` lists the
        damaged records that were skipped (the good chunks are still read).

    Raises
    ------
    RecordingError
        The file is missing, unreadable or not MCAP, or its sample schema is not a known version.
    """
    p = Path(path)
    try:
        f = open(p, "rb")  # noqa: SIM115
    except FileNotFoundError as exc:
        raise RecordingError(path=p, reason="no such file") from exc
    except IsADirectoryError as exc:
        raise RecordingError(path=p, reason="is a directory, expected an .mcap file") from exc
    except OSError as exc:
        raise RecordingError(path=p, reason=f"cannot open: {exc.strerror or exc}") from exc
    with f:
        try:
            size = p.stat().st_size
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise RecordingError(path=p, reason="not an MCAP file (bad magic)")
            frame = _walk_frames(f, size)
            col, metadata, problems = _read_records(f, frame.wanted, progress=progress, size=size)
        except _SchemaMismatch as exc:
            raise RecordingError(path=p, reason=str(exc)) from exc
        except OSError as exc:
            raise RecordingError(path=p, reason=f"read failed: {exc.strerror or exc}") from exc
    problems = sorted([*frame.problems, *problems], key=lambda pr: pr.offset)
    if col.bodies:
        samples = np.concatenate(col.bodies).reshape(-1).view(SAMPLE_DTYPE)
    else:
        samples = np.zeros(0, dtype=SAMPLE_DTYPE)
    names = _phase_names(metadata, col.names)
    parts = [] if frame.has_footer else [_truncation_warning(frame, len(samples), samples)]
    if problems:
        parts.append(_problems_warning(problems, frame.chunks))
    return Recording(
        samples=samples,
        phase_names=names,
        events=col.events,
        metadata=metadata,
        truncated=not frame.has_footer,
        warning="; ".join(parts) if parts else None,
        path=str(p),
        problems=problems,
        schema_version=col.schema_version,
        foreign=_foreign(col),
    )


#: what mcap's record parsers raise on damaged bytes
_PARSE_ERRORS: Final = (ValueError, struct.error, UnicodeDecodeError, EOFError, IndexError, OverflowError)


def _read_records(f: IO[bytes], records: list[tuple[int, int, int]], *,
                  progress: Callable[[int, int], None] | None = None, size: int = 0
                  ) -> tuple[_Collector, dict[str, dict[str, Any]], list[Problem]]:
    """Parse the wanted top-level records (offset, opcode, length); damage is captured per record."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Metadata, Schema

    col = _Collector()
    metadata: dict[str, dict[str, Any]] = {}
    problems: list[Problem] = []
    parsers = {_OP_SCHEMA: Schema.read, _OP_CHANNEL: Channel.read, _OP_CHUNK: Chunk.read,
               _OP_METADATA: Metadata.read}
    kinds = {_OP_SCHEMA: "schema", _OP_CHANNEL: "channel", _OP_CHUNK: "chunk", _OP_METADATA: "metadata"}
    for offset, opcode, length in records:
        f.seek(offset + 9)
        payload = f.read(length)
        try:
            rec = parsers[opcode](ReadDataStream(BytesIO(payload)))
        except (McapError, *_PARSE_ERRORS) as exc:
            problems.append(Problem(offset, kinds[opcode], f"record cannot be parsed ({exc or type(exc).__name__}); skipped"))
            continue
        if isinstance(rec, Schema):
            col.schema(rec.id, rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            col.channel(rec.id, rec.topic, rec.schema_id, rec.message_encoding)
            if rec.id in col.foreign:
                problems.append(Problem(offset, "channel", col.foreign[rec.id]))
        elif isinstance(rec, Chunk):
            problems.extend(_read_chunk(col, rec, offset, length))
            if progress is not None:
                progress(offset + 9 + length, size)
        elif isinstance(rec, Metadata):
            meta, why = _checked_metadata(rec.name, _decode_metadata(rec.metadata))
            metadata[rec.name] = meta
            problems.extend(Problem(offset, "metadata", w) for w in why)
    return col, metadata, problems


def _read_chunk(col: _Collector, rec: Any, offset: int, length: int) -> list[Problem]:
    """Decode one chunk into ``col``; returns what was wrong with it (empty: nothing)."""
    if 32 + len(rec.compression.encode()) + 8 + len(rec.data) != length:
        return [Problem(offset, "chunk", "chunk record shorter than its declared data; skipped")]
    try:
        raw = _decompress(rec.compression, rec.data, rec.uncompressed_size)
    except (ValueError, RuntimeError, OSError, MemoryError) as exc:
        return [Problem(offset, "chunk", f"cannot be decompressed ({exc}); skipped")]
    if len(raw) != rec.uncompressed_size:
        return [Problem(offset, "chunk", f"decompresses to {len(raw)} bytes, not the declared "
                                         f"{rec.uncompressed_size}; skipped")]
    if rec.uncompressed_crc and zlib.crc32(raw) != rec.uncompressed_crc:
        return [Problem(offset, "chunk", "CRC mismatch (data corrupt); skipped")]
    first = len(col.bodies)
    foreign = set(col.foreign)
    out: list[Problem] = []
    try:
        col.chunk(raw)
    except _SchemaMismatch:
        raise
    except (_ChunkDamage, struct.error, IndexError, ValueError) as exc:
        kept = sum(len(b) for b in col.bodies[first:])
        out.append(Problem(offset, "chunk", f"{exc}; the {kept} samples before it were kept, the rest of "
                                            "the chunk skipped"))
    out.extend(Problem(offset, "channel", col.foreign[cid]) for cid in col.foreign if cid not in foreign)
    if rec.uncompressed_crc == 0 and len(col.bodies) > first:
        # no CRC to trust: drop what the writer cannot have written
        block = np.concatenate(col.bodies[first:]).reshape(-1).view(SAMPLE_DTYPE)
        bad = _implausible(block)
        n_bad = int(bad.sum())
        if n_bad:
            del col.bodies[first:]
            if n_bad < len(block):
                col.bodies.append(block[~bad].view(np.uint8).reshape(-1, _REC_SIZE))
            out.append(Problem(offset, "samples", f"chunk has no CRC and {n_bad} of {len(block)} samples are "
                                                  "implausible (corrupt data); they were dropped",
                               samples_lost=n_bad))
    return out


def _implausible(s: np.ndarray) -> np.ndarray:
    """Samples the writer cannot have written (for chunks without a CRC)."""
    bad = s["t_s"] != s["t_ns"].astype(np.float64) * 1e-9
    # (not the padding byte: since version 3 it is CDR's alignment, whose value a writer may leave unset)
    bad |= (s["state"] > _STATE_MAX) | ((s["flags"] & np.uint8(0xFF ^ _FLAGS_ALL)) != 0)
    if len(s) > 1:
        seq = s["seq"].astype(np.int64)
        bad[1:] |= np.diff(seq) <= 0
    names = SAMPLE_DTYPE.names or ()
    with np.errstate(invalid="ignore"):
        for name in names:
            col = s[name]
            if col.dtype.kind == "f":
                bad |= np.abs(col) > _FLOAT_MAX  # NaN compares False: a NaN sensor is a real reading
    return bad


def _checked_metadata(name: str, meta: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """Drop metadata entries of the wrong shape (so that no reader of ``metadata`` trips on them)."""
    if name != "run":
        return meta, []
    why: list[str] = []
    cfg = meta.get("config")
    if cfg is not None and not (isinstance(cfg, dict) and all(
            isinstance(cfg.get(k), dict) for k in ("run", "rig") if k in cfg)):
        why.append("metadata 'run': 'config' is not an object with 'run' and 'rig' objects; ignored")
        meta = {k: v for k, v in meta.items() if k != "config"}
    names = meta.get("phase_names")
    if names is not None and not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
        why.append("metadata 'run': 'phase_names' is not a list of strings; ignored")
        meta = {k: v for k, v in meta.items() if k != "phase_names"}
    return meta, why


def _foreign(col: _Collector) -> str | None:
    """Why the records read are not a puncture-rt recording (None: a sample channel of ours was seen)."""
    if SAMPLE_TOPIC in col.topics.values():
        return None
    skipped = [why for why in col.foreign.values() if SAMPLE_TOPIC in why]
    if skipped:
        return f"not a puncture-rt recording: {skipped[0]}"
    seen = sorted(set(col.topics.values()))
    return ("not a puncture-rt recording: it has no " + SAMPLE_TOPIC + " channel with schema "
            f"{SCHEMA_NAME!r}" + (f" (its channels: {', '.join(seen[:5])})" if seen else ""))


def foreign_problem(rec: Recording) -> str | None:
    """Why ``rec`` is not a puncture-rt recording (another tool's file, or a foreign sample schema); None if it is.

    ``replay info`` reports it as a warning; every other replay command refuses the file
    (:func:`read_ours`).
    """
    return rec.foreign


def read_ours(path: str | Path, *, progress: Callable[[int, int], None] | None = None) -> Recording:
    """:func:`read_recording`, refusing a file that is not a puncture-rt recording.

    Raises
    ------
    RecordingError
        As :func:`read_recording`, and when :func:`foreign_problem` finds the file foreign.
    """
    rec = read_recording(path, progress=progress)
    why = foreign_problem(rec)
    if why is not None:
        raise RecordingError(path=path, reason=why)
    return rec


def _problems_warning(problems: list[Problem], chunks: int) -> str:
    bad_chunks = sum(1 for p in problems if p.kind == "chunk")
    lost = sum(p.samples_lost or 0 for p in problems)
    head = f"{len(problems)} damaged record{'s' if len(problems) != 1 else ''}"
    if bad_chunks:
        head += f" ({bad_chunks} of {chunks} chunks)"
    if lost:
        head += f", {lost} implausible samples dropped"
    shown = "; ".join(str(p) for p in problems[:3])
    more = f"; and {len(problems) - 3} more" if len(problems) > 3 else ""
    return f"{head}, the rest was read: {shown}{more}"


def _phase_names(metadata: dict[str, dict[str, Any]], seen: dict[int, str]) -> list[str]:
    names = metadata.get("run", {}).get("phase_names")
    out = [str(n) for n in names] if isinstance(names, list) else []
    for idx in sorted(seen):
        while len(out) <= idx:
            out.append(f"phase{len(out)}")
        out[idx] = seen[idx]
    return out


def _truncation_warning(frame: _Frame, n_samples: int, samples: np.ndarray) -> str:
    tail = frame.size - frame.end
    parts = ["file truncated: no footer, so the summary and metadata 'summary' are absent"]
    if tail:
        what = "record"
        if frame.partial_opcode == _OP_CHUNK:
            what = "chunk"
        parts.append(
            f"{tail} bytes after the last complete record at offset {frame.end} are ignored "
            f"(a partial {what}: {frame.partial_have} of {frame.partial_need} bytes)"
        )
    last = f"{float(samples['t_s'][-1]):.4f} s (seq {int(samples['seq'][-1])})" if n_samples else "none"
    parts.append(f"read {frame.chunks} complete chunks, {n_samples} samples, last sample at {last}")
    return "; ".join(parts)
