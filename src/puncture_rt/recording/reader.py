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
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from collections.abc import Callable
from typing import IO, Any, Final

import numpy as np

from puncture_rt.errors import RecordingError
from puncture_rt.recording.schema import (CDR_HEADER, SAMPLE_DTYPE, SCHEMA_NAME, SCHEMA_VERSION, decode_event_cdr,
                                          sample_schema_version)
from puncture_rt.recording.layout import EVENT_TOPIC, MCAP_MAGIC, SAMPLE_TOPIC

_OP_CHUNK: Final = 0x06
_OP_FOOTER: Final = 0x02
_OP_MESSAGE: Final = 0x05
_OP_CHANNEL: Final = 0x04
_OP_SCHEMA: Final = 0x03
_OP_METADATA: Final = 0x0C
_OP_DATA_END: Final = 0x0F
_REC_SIZE: Final = SAMPLE_DTYPE.itemsize
#: offset of the CDR body inside a Message record: opcode+length (9) + fixed fields (22)
_DATA_OFF: Final = 9 + 22
_BODY_OFF: Final = _DATA_OFF + len(CDR_HEADER)


@dataclass
class Recording:
    """A recording read back.

    Attributes
    ----------
    samples
        All samples in file order, :data:`~puncture_rt.recording.schema.SAMPLE_DTYPE`.
    phase_names
        Phase names indexed by ``samples["phase"]``.
    events
        ``/puncture/event`` messages as dicts (``t_ns``, ``seq``, ``kind``, ``detail``).
    metadata
        Metadata name → {key: decoded JSON value}, e.g. ``metadata["run"]["config"]``.
    truncated
        True when the file has no footer (summary absent; the tail was lost).
    warning
        What is missing, for a truncated file; None otherwise.
    path
        The file read.
    schema_version
        Version of the file's sample schema (:data:`~puncture_rt.recording.schema.SCHEMA_VERSION`
        for current files, 1 for files with the old field names).
    """

    samples: np.ndarray
    phase_names: list[str]
    events: list[dict[str, Any]] = field(default_factory=list)
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    truncated: bool = False
    warning: str | None = None
    path: str = ""
    schema_version: int = SCHEMA_VERSION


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


def _walk_frames(f: IO[bytes], size: int) -> _Frame:
    """Walk the top-level record framing up to the footer or the first incomplete record.

    Returns where the complete records end and the (offset, opcode, length) of the
    records the reader needs (channels, chunks, metadata); message indexes and the
    summary section are skipped without being parsed.
    """
    pos = len(MCAP_MAGIC)
    frame = _Frame(pos, size, False)
    wanted = (_OP_SCHEMA, _OP_CHANNEL, _OP_CHUNK, _OP_METADATA)
    while pos < size:
        f.seek(pos)
        head = f.read(9)
        if len(head) < 9:
            frame.partial_have, frame.partial_need = len(head), 9
            break
        opcode, length = struct.unpack("<BQ", head)
        end = pos + 9 + length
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


def _in_summary(opcode: int, frame: _Frame) -> bool:
    """Records after DataEnd are summary repeats (channels): not needed again."""
    return frame.data_end


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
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
        self.bodies: list[np.ndarray] = []
        self.names: dict[int, str] = {}
        self.events: list[dict[str, Any]] = []

    def channel(self, channel_id: int, topic: str, message_encoding: str = "") -> None:
        self.topics[channel_id] = topic
        self.encodings[channel_id] = message_encoding

    def event(self, channel_id: int, data: bytes) -> None:
        """Decode one event: CDR ``puncture_rt/msg/Event`` or (version 1 files) JSON."""
        try:
            if self.encodings.get(channel_id) == "cdr":
                t_ns, seq, kind, detail = decode_event_cdr(data)
                self.events.append({"t_ns": t_ns, "seq": seq, "kind": kind, "detail": json.loads(detail)})
            else:
                self.events.append(json.loads(data))
        except (ValueError, UnicodeDecodeError):
            self.events.append({"kind": "undecodable", "raw": data.hex()})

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
            if opcode == _OP_MESSAGE and channel_id in sample_ids:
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
            first = pos + int(np.argmax(phases == ph)) * size + _BODY_OFF + _REC_SIZE
            slen = int.from_bytes(raw[first:first + 4], "little")
            self.names[ph] = raw[first + 4:first + 4 + max(slen - 1, 0)].decode(errors="replace")

    def schema(self, name: str, data: bytes) -> None:
        """Learn the sample schema's version before any sample is decoded.

        Raises
        ------
        _SchemaMismatch
            The sample fields are not a known version's.
        """
        if name == SCHEMA_NAME:
            try:
                self.schema_version = sample_schema_version(data.decode(errors="replace"))
            except ValueError as exc:
                raise _SchemaMismatch(f"schema {SCHEMA_NAME}: {exc}") from exc

    def _inner_schema(self, payload: bytes) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Schema

        sc = Schema.read(ReadDataStream(BytesIO(payload)))
        self.schema(sc.name, sc.data)

    def _inner_channel(self, payload: bytes) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel

        ch = Channel.read(ReadDataStream(BytesIO(payload)))
        self.channel(ch.id, ch.topic, ch.message_encoding)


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
        file was cut short (read up to its last complete chunk).

    Raises
    ------
    RecordingError
        The file is missing, unreadable, not MCAP, or a chunk cannot be decoded.
    """
    p = Path(path)
    try:
        f = open(p, "rb")  # noqa: SIM115
    except FileNotFoundError as exc:
        raise RecordingError(path=p, reason="no such file") from exc
    except OSError as exc:
        raise RecordingError(path=p, reason=f"cannot open: {exc.strerror or exc}") from exc
    with f:
        size = p.stat().st_size
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError(path=p, reason="not an MCAP file (bad magic)")
        frame = _walk_frames(f, size)
        col, metadata = _read_records(p, f, frame.wanted, progress=progress, size=size)
    if col.bodies:
        samples = np.concatenate(col.bodies).reshape(-1).view(SAMPLE_DTYPE)
    else:
        samples = np.zeros(0, dtype=SAMPLE_DTYPE)
    names = _phase_names(metadata, col.names)
    warning = None if frame.has_footer else _truncation_warning(frame, len(samples), samples)
    return Recording(
        samples=samples,
        phase_names=names,
        events=col.events,
        metadata=metadata,
        truncated=not frame.has_footer,
        warning=warning,
        path=str(p),
        schema_version=col.schema_version,
    )


def _read_records(p: Path, f: IO[bytes], records: list[tuple[int, int, int]], *,
                  progress: Callable[[int, int], None] | None = None,
                  size: int = 0) -> tuple[_Collector, dict[str, dict[str, Any]]]:
    """Parse the wanted top-level records (offset, opcode, length) with ``mcap.records``."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Metadata, Schema

    col = _Collector()
    metadata: dict[str, dict[str, Any]] = {}
    parsers = {_OP_SCHEMA: Schema.read, _OP_CHANNEL: Channel.read, _OP_CHUNK: Chunk.read, _OP_METADATA: Metadata.read}
    for offset, opcode, length in records:
        f.seek(offset + 9)
        payload = f.read(length)
        try:
            rec = parsers[opcode](ReadDataStream(BytesIO(payload)))
        except (McapError, struct.error, UnicodeDecodeError) as exc:
            raise RecordingError(path=p, reason=f"invalid MCAP record at offset {offset}: {exc}") from exc
        if isinstance(rec, Schema):
            try:
                col.schema(rec.name, rec.data)
            except _SchemaMismatch as exc:
                raise RecordingError(path=p, reason=str(exc)) from exc
        elif isinstance(rec, Channel):
            col.channel(rec.id, rec.topic, rec.message_encoding)
        elif isinstance(rec, Chunk):
            try:
                raw = _decompress(rec.compression, rec.data, rec.uncompressed_size)
            except (ValueError, RuntimeError, OSError) as exc:
                raise RecordingError(path=p, reason=f"chunk at offset {offset} cannot be decompressed: {exc}") from exc
            if rec.uncompressed_crc and zlib.crc32(raw) != rec.uncompressed_crc:
                raise RecordingError(path=p, reason=f"chunk at offset {offset}: CRC mismatch (file corrupt)")
            try:
                col.chunk(raw)
            except _SchemaMismatch as exc:
                raise RecordingError(path=p, reason=str(exc)) from exc
            if progress is not None:
                progress(offset + 9 + length, size)
        elif isinstance(rec, Metadata):
            metadata[rec.name] = _decode_metadata(rec.metadata)
    return col, metadata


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
