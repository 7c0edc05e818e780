"""The contents of the chunks: samples, events, schemas and channels, decoded per chunk.

Samples are decoded without a per-message Python object: each ``/puncture/sample``
message is ``CDR_HEADER + packed SAMPLE_DTYPE record + CDR string``, so a run of
equal-size messages is one strided numpy view. Every chunk is decoded on its own
(:func:`read_chunk`): one that cannot be decompressed, fails its CRC or breaks the record
framing becomes a :class:`~puncture_rt.recording.frames.Problem` and the good chunks are
still read; in a chunk without a CRC the samples the writer cannot have written are
dropped (:func:`implausible`).

Old files: version-1 events are JSON, later ones CDR ``puncture_rt/msg/Event`` (version 2
with an int64 ``seq``); every version's samples have the same bytes.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Callable
from io import BytesIO
from typing import Any, Final

import numpy as np

from puncture_rt.core import sample as _sample
from puncture_rt.core.sample import SAMPLE_DTYPE, SCHEMA_VERSION
from puncture_rt.recording.frames import CHUNK_MAX, OP_CHANNEL, OP_MESSAGE, OP_SCHEMA, VALID_OPCODES, Problem
from puncture_rt.recording.layout import EVENT_TOPIC, SAMPLE_TOPIC
from puncture_rt.recording.schema import (CDR_HEADER, EVENT_SCHEMA_NAME, SCHEMA_NAME, decode_event_cdr, event_seq_signed,
                                          sample_schema_version)

_REC_SIZE: Final = SAMPLE_DTYPE.itemsize
#: offset of the CDR body inside a Message record: opcode+length (9) + fixed fields (22)
_DATA_OFF: Final = 9 + 22
_BODY_OFF: Final = _DATA_OFF + len(CDR_HEADER)
#: the shortest sample Message record: header, CDR header, record, string length, NUL
_SAMPLE_MIN: Final = _BODY_OFF + _REC_SIZE + 4 + 1
_FLAGS_ALL: Final = (_sample.FLAG_X_VALID | _sample.FLAG_F_VALID | _sample.FLAG_READ_ERROR
                     | _sample.FLAG_WRITE_ERROR | _sample.FLAG_LIMITED)
#: lifecycle states are 0 … 5 (puncture_rt.core.lifecycle.State; recording does not import loop)
_STATE_MAX: Final = 5
#: a recorded float beyond this is a flipped exponent bit, not a measurement
_FLOAT_MAX: Final = 1e30
#: what mcap's record parsers raise on damaged bytes
PARSE_ERRORS: Final = (ValueError, struct.error, UnicodeDecodeError, EOFError, IndexError, OverflowError)


class ChunkDamage(ValueError):
    """A decompressed chunk's record framing is broken (raised inside the collector)."""


def decompress(compression: str, data: bytes, size: int) -> bytes:
    if size > CHUNK_MAX:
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


class SchemaMismatch(ValueError):
    """The file's sample schema is not one this reader knows."""


class Collector:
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
        SchemaMismatch
            The sample fields are not a known version's.
        """
        self.schemas[schema_id] = (name, encoding)
        if name == SCHEMA_NAME:
            try:
                self.schema_version = sample_schema_version(data.decode(errors="replace"))
            except ValueError as exc:
                raise SchemaMismatch(f"schema {SCHEMA_NAME}: {exc}") from exc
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
                raise ChunkDamage(f"a record at byte {pos} of the chunk runs past its end")
            if opcode == OP_MESSAGE and channel_id in sample_ids:
                if 9 + length < _SAMPLE_MIN:
                    raise ChunkDamage(f"a sample message at byte {pos} of the chunk is {9 + length} bytes, "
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
            elif opcode == OP_MESSAGE and channel_id in event_ids:
                self.event(channel_id, raw[pos + _DATA_OFF:end])
            elif opcode == OP_CHANNEL:
                self._inner_channel(raw[pos + 9:end])
                sample_ids, event_ids = self._ids()
            elif opcode == OP_SCHEMA:
                self._inner_schema(raw[pos + 9:end])
            elif opcode not in VALID_OPCODES:
                raise ChunkDamage(f"invalid opcode 0x{opcode:02x} at byte {pos} of the chunk")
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
                raise ChunkDamage(f"a phase-name string at byte {first} of the chunk runs past its message")
            self.names[ph] = raw[first + 4:first + 4 + max(slen - 1, 0)].decode(errors="replace")

    def _inner_channel(self, payload: bytes) -> None:
        from mcap.records import Channel

        ch = parse_inner(Channel.read, payload, "channel")
        self.channel(ch.id, ch.topic, ch.schema_id, ch.message_encoding)

    def _inner_schema(self, payload: bytes) -> None:
        from mcap.records import Schema

        sc = parse_inner(Schema.read, payload, "schema")
        self.schema(sc.id, sc.name, sc.encoding, sc.data)


def parse_inner(read: Callable[[Any], Any], payload: bytes, what: str) -> Any:
    """Parse a record found inside a chunk; damage becomes :class:`ChunkDamage`."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError

    try:
        return read(ReadDataStream(BytesIO(payload)))
    except (McapError, *PARSE_ERRORS) as exc:
        raise ChunkDamage(f"a {what} record in the chunk cannot be parsed: {exc}") from None


def _check_phase_layout() -> None:
    # The reader takes the phase byte at a fixed offset; keep it honest.
    if SAMPLE_DTYPE.fields is None or SAMPLE_DTYPE.fields["phase"][1] != _REC_SIZE - 4:
        raise AssertionError("reader assumes 'phase' is the 4th-last byte of SAMPLE_DTYPE")


_check_phase_layout()


def read_chunk(col: Collector, rec: Any, offset: int, length: int) -> list[Problem]:
    """Decode one chunk into ``col``; returns what was wrong with it (empty: nothing)."""
    if 32 + len(rec.compression.encode()) + 8 + len(rec.data) != length:
        return [Problem(offset, "chunk", "chunk record shorter than its declared data; skipped")]
    try:
        raw = decompress(rec.compression, rec.data, rec.uncompressed_size)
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
    except SchemaMismatch:
        raise
    except (ChunkDamage, struct.error, IndexError, ValueError) as exc:
        kept = sum(len(b) for b in col.bodies[first:])
        out.append(Problem(offset, "chunk", f"{exc}; the {kept} samples before it were kept, the rest of "
                                            "the chunk skipped"))
    out.extend(Problem(offset, "channel", col.foreign[cid]) for cid in col.foreign if cid not in foreign)
    if rec.uncompressed_crc == 0 and len(col.bodies) > first:
        # no CRC to trust: drop what the writer cannot have written
        block = np.concatenate(col.bodies[first:]).reshape(-1).view(SAMPLE_DTYPE)
        bad = implausible(block)
        n_bad = int(bad.sum())
        if n_bad:
            del col.bodies[first:]
            if n_bad < len(block):
                col.bodies.append(block[~bad].view(np.uint8).reshape(-1, _REC_SIZE))
            out.append(Problem(offset, "samples", f"chunk has no CRC and {n_bad} of {len(block)} samples are "
                                                  "implausible (corrupt data); they were dropped",
                               samples_lost=n_bad))
    return out


def implausible(s: np.ndarray) -> np.ndarray:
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


