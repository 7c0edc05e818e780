"""MCAP recorder: every sample and event as a ROS 2 (CDR) message, run metadata.

Layout of a recording (see ``docs/recording.md``)::

    magic, Header(profile="ros2")
    Schema 1  puncture_rt/msg/Sample  (ros2msg)     Channel 1  /puncture/sample  (cdr)
    Schema 2  puncture_rt/msg/Event   (ros2msg)     Channel 2  /puncture/event   (cdr)
    Metadata "run"
    Chunk, MessageIndex(1), MessageIndex(2), Chunk, MessageIndex ...   (flushed per chunk)
    Metadata "summary"
    DataEnd, summary section (schemas, channels, statistics, chunk/metadata indexes,
    summary offsets), Footer, magic

Messages are not written through :meth:`mcap.writer.Writer.add_message` (microseconds
per message in Python, and its chunks cannot be fed pre-built records). A block of samples
is only copied into the chunk in progress (:class:`~puncture_rt.recording.chunk.ChunkBuffer`);
when the chunk is full, all its samples become MCAP Message records at once (numpy
structured arrays whose packed bytes are the records; the CDR body is the sample's packed
bytes), the chunk is compressed once, and its message indexes are written from the same
arrays. The records around the messages (header, schemas, channels, chunks, indexes,
footer) are serialised by ``mcap.records``, so the file is a plain, fully indexed MCAP
file that any MCAP reader opens.
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Mapping
from datetime import datetime, timezone
from io import BufferedWriter
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from puncture_rt.config.run import ZSTD_LEVEL_DEFAULT, Compression
from puncture_rt.core.errors import RecordingError
from puncture_rt.core.output import WriteFailedError, commit, discard, temp_path_for
from puncture_rt.recording.chunk import ChunkBuffer
from puncture_rt.recording.chunk_index import ChunkIndexes
from puncture_rt.recording.compression import compression_name, make_compressor
from puncture_rt.recording.layout import (EVENT_CHANNEL_METADATA, EVENT_TOPIC, MCAP_MAGIC, PROFILE, REC_SIZE,
                                          SAMPLE_CHANNEL_METADATA, SAMPLE_TOPIC)
from puncture_rt.core.sample import SAMPLE_DTYPE, SCHEMA_VERSION
from puncture_rt.recording.summary_section import SummaryMaterial, summary_section
from puncture_rt.recording.schema import EVENT_ROS2MSG, EVENT_SCHEMA_NAME, ROS2MSG, SCHEMA_NAME, encode_event_cdr

try:  # ISA-L's CRC-32: the same value as zlib's, ~25x faster (0.06 µs a sample with zlib)
    from isal.isal_zlib import crc32 as _crc32
except ImportError:  # pragma: no cover - isal is a core dependency; zlib is the fallback
    from zlib import crc32 as _crc32


def _json_ready(obj: Any) -> Any:
    """NaN and ±inf as null, so that any JSON parser (JavaScript's too) reads the detail."""
    if isinstance(obj, float):
        return obj if obj == obj and obj not in (float("inf"), float("-inf")) else None
    if isinstance(obj, dict):
        return {str(k): _json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_ready(v) for v in obj]
    return obj


class McapRecorder:
    """Write a run to an MCAP file.

    Parameters
    ----------
    path
        Output file (created or overwritten; the caller checks the output policy first).
    t0_ns
        Wall-clock time of the run start, ns since the Unix epoch. Each sample's MCAP
        ``log_time`` and ``publish_time`` are ``t0_ns + t_ns`` so that viewers show real
        dates. Default: now.
    compression
        Chunk compression (``zstd``, ``lz4`` or ``none``).
    chunk_size
        Target uncompressed chunk size, bytes. A chunk is written (and the file flushed)
        when it reaches this size, so a killed process loses at most about one chunk.
    zstd_level
        zstd compression level, -131072 … 22 (``[recording] zstd_level``). Default -3, the
        mcap C++ writer's "Fast" preset: on recorded samples about a third less CPU than
        level 1 (its default preset) for files about 5 % larger; docs/recording.md has
        every level's size and cost. Any level gives standard zstd frames; the fast
        levels (≤ 2) with a smaller hash table than zstd's own
        (:func:`~puncture_rt.recording.compression.zstd_parameters`).
    atomic
        Write to a temporary file beside ``path``, renamed onto it by :meth:`close` and
        removed by :meth:`abort`, so that a failed run leaves no partial file (``simulate``).
        Off for ``run``, whose recording keeps what it has when the run is lost part-way.

    Raises
    ------
    RecordingError
        The file cannot be created, the compression library is missing or the zstd level
        is not an integer in range (checked before the file is created).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        t0_ns: int | None = None,
        compression: Compression | str = Compression.ZSTD,
        chunk_size: int = 1 << 20,
        zstd_level: int = ZSTD_LEVEL_DEFAULT,
        atomic: bool = False,
    ) -> None:
        self.path = Path(path)
        self.t0_ns: int = time.time_ns() if t0_ns is None else int(t0_ns)
        self._compression = compression_name(compression)
        self._chunk_size = max(int(chunk_size), 1024)
        self._compress = make_compressor(self.path, self._compression, zstd_level, self._chunk_size)
        try:
            self._tmp: Path | None = temp_path_for(self.path) if atomic else None
            self._stream: BufferedWriter = open(self._tmp or self.path, "wb")  # noqa: SIM115
        except OSError as exc:
            raise RecordingError(path=self.path, reason=f"cannot create file: {exc.strerror or exc}") from exc
        self._closed = False
        self._chunk = ChunkBuffer(self._chunk_size, self.t0_ns, channel_id=1)
        # summary material
        self._schemas: list[Any] = []
        self._channels: list[Any] = []
        self._chunk_indexes = ChunkIndexes(self._compression)
        self._metadata_indexes: list[Any] = []
        self._counts: dict[int, int] = {}
        self._start_time: int | None = None
        self._end_time = 0
        self._chunk_count = 0
        self._metadata_count = 0
        self._start()

    def start_at(self, t0_ns: int) -> None:
        """Set the wall time of ``t_ns = 0`` (ns since the epoch), before any message is written.

        ``run`` opens its file before the clock starts and learns the clock's t0 at the
        first tick; from then ``log_time = t0_ns + t_ns`` is each sample's own wall time.

        Raises
        ------
        RecordingError
            A sample or event was already written (their log times would disagree).
        """
        if self._counts.get(1) or self._counts.get(2) or self._chunk.n:
            raise RecordingError(path=self.path, reason="start time set after the first message")
        self.t0_ns = int(t0_ns)
        self._chunk = ChunkBuffer(self._chunk_size, self.t0_ns, channel_id=1)

    # ------------------------------------------------------------------ setup
    def _start(self) -> None:
        from puncture_rt import __version__
        from mcap.records import Channel, Header, Schema

        self._write_record(Header(profile=PROFILE, library=f"puncture-rt/{__version__}"), magic=True)
        self._schemas = [
            Schema(id=1, name=SCHEMA_NAME, encoding="ros2msg", data=ROS2MSG.encode()),
            Schema(id=2, name=EVENT_SCHEMA_NAME, encoding="ros2msg", data=EVENT_ROS2MSG.encode()),
        ]
        self._channels = [
            Channel(id=1, topic=SAMPLE_TOPIC, message_encoding="cdr", schema_id=1,
                    metadata=dict(SAMPLE_CHANNEL_METADATA)),
            Channel(id=2, topic=EVENT_TOPIC, message_encoding="cdr", schema_id=2,
                    metadata=dict(EVENT_CHANNEL_METADATA)),
        ]
        self._counts = {1: 0, 2: 0}
        for rec in (*self._schemas, *self._channels):
            self._write_record(rec)
        self._flush()

    def _write_record(self, record: Any, *, magic: bool = False) -> tuple[int, int]:
        """Serialise one mcap record to the file; returns (offset, length)."""
        from mcap.data_stream import RecordBuilder

        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        try:
            if magic:
                self._stream.write(MCAP_MAGIC)
            offset = self._stream.tell()
            self._stream.write(data)
        except OSError as exc:
            raise self._failed(exc) from exc
        return offset, len(data)

    def _failed(self, exc: OSError) -> WriteFailedError:
        """The error of a failed write, naming the target (an atomic recording also says none was left)."""
        left = "; the file was left as it was" if self._tmp is not None else ""
        return WriteFailedError(path=self.path, reason=(exc.strerror or str(exc)) + left)

    def _check_open(self) -> None:
        if self._closed:
            raise RecordingError(path=self.path, reason="recorder is closed")

    # --------------------------------------------------------------- messages
    def write_samples(self, records: np.ndarray, phase_names: list[str]) -> None:
        """Write a block of samples, one ``/puncture/sample`` message each.

        The block is copied into the chunk in progress; the chunk is laid out, compressed
        and written (and the file flushed) once it reaches ``chunk_size``.

        Parameters
        ----------
        records
            1-D array of :data:`~puncture_rt.core.sample.SAMPLE_DTYPE` records in
            time order. ``log_time = publish_time = t0_ns + t_ns`` (ns) and the MCAP
            ``sequence`` is ``seq`` modulo 2**32.
        phase_names
            Phase names indexed by the records' ``phase`` field.

        Raises
        ------
        RecordingError
            The recorder is closed, a record's phase has no name, or the write fails.
        """
        if self._closed:
            raise RecordingError(path=self.path, reason="recorder is closed")
        n = len(records)
        if n == 0:
            return
        if records.dtype is not SAMPLE_DTYPE and records.dtype != SAMPLE_DTYPE:
            raise RecordingError(path=self.path, reason=f"records have dtype {records.dtype}, expected SAMPLE_DTYPE")
        chunk = self._chunk
        if phase_names != chunk.names:
            if chunk.n:
                self._finish_chunk()  # the pending samples keep the names they were written with
            chunk.set_names(phase_names)
        rest = chunk.add_block(records)
        if rest == -1:
            self._counts[1] += n
            if chunk.nbytes >= chunk.chunk_size:
                self._finish_chunk()
            return
        if isinstance(rest, int):
            raise RecordingError(path=self.path, reason=f"phase index {rest} has no name (names: {phase_names})")
        self._counts[1] += n
        raw, phases = rest
        while True:  # a block that fills the chunk: write it, go on with the rest
            self._finish_chunk()
            taken = chunk.add_samples(raw, phases)
            if taken == len(phases):
                if chunk.full:
                    self._finish_chunk()
                return
            raw, phases = raw[taken * REC_SIZE:], phases[taken:]

    def write_event(self, t_ns: int, seq: int, kind: str, detail: Mapping[str, Any] | None = None) -> None:
        """Write one ``/puncture/event`` message (``puncture_rt/msg/Event``, detail as JSON text).

        Parameters
        ----------
        t_ns
            Event time, ns since run start (``log_time = t0_ns + t_ns``).
        seq
            Tick index at the event (in the message; the MCAP ``sequence`` is the event's
            number in the file, unique within the channel).
        kind
            Event kind, e.g. ``"transition"``, ``"fault"``, ``"overrun"``.
        detail
            Free-form JSON-ready detail.
        """
        self._check_open()
        from mcap.data_stream import RecordBuilder
        from mcap.records import Message

        detail_json = json.dumps(_json_ready(dict(detail or {})), default=str, separators=(",", ":"), allow_nan=False)
        data = encode_event_cdr(int(t_ns), int(seq), str(kind), detail_json)
        log_time = self.t0_ns + int(t_ns)
        builder = RecordBuilder()
        # The MCAP sequence is the event's number in this file (0, 1, 2, ...): unique within the
        # channel, as the spec wants. The tick index ``seq`` is in the message (several events can
        # share a tick: a fault, its transition, the phase that ended with it).
        Message(channel_id=2, log_time=log_time, publish_time=log_time, sequence=self._counts[2] & 0xFFFFFFFF,
                data=data).write(builder)
        self._chunk.add_event(log_time, builder.end())
        self._counts[2] += 1
        if self._chunk.full:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        """Compress and write the current chunk and its message indexes, then flush."""
        chunk = self._chunk
        if chunk.empty:
            return
        built = chunk.build()
        raw = built.data.data  # a memoryview of the uint8 array: no copy
        data = self._compress(raw) if self._compress is not None else raw
        chunk_offset, chunk_length = self._write_chunk(built.start_time, built.end_time, raw, data)
        index_offsets: dict[int, int] = {}
        index_start = self._stream.tell()
        for channel_id, entries in ((1, built.sample_index), (2, built.event_index)):
            if len(entries):
                index_offsets[channel_id] = self._stream.tell()
                self._write_message_index(channel_id, entries)
        self._chunk_indexes.add(start_time=built.start_time, end_time=built.end_time, chunk_offset=chunk_offset,
                                chunk_length=chunk_length, index_offsets=index_offsets,
                                index_length=self._stream.tell() - index_start, compressed=len(data),
                                uncompressed=len(raw))
        self._start_time = built.start_time if self._start_time is None else min(self._start_time, built.start_time)
        self._end_time = max(self._end_time, built.end_time)
        self._chunk_count += 1
        chunk.clear()
        self._flush()

    def _write_chunk(self, start_time: int, end_time: int, raw: memoryview, data: Any) -> tuple[int, int]:
        """Write one Chunk record (``data`` is ``raw`` compressed); returns (offset, length).

        The same bytes as ``mcap.records.Chunk.write``, without its two copies of the data
        through a ``BytesIO`` (0.2 µs a sample, as much as laying the chunk out).
        """
        comp = self._compression.encode()
        fields = struct.pack("<QQQI", start_time, end_time, len(raw), _crc32(raw))
        tail = struct.pack("<I", len(comp)) + comp + struct.pack("<Q", len(data))
        head = struct.pack("<BQ", 0x06, len(fields) + len(tail) + len(data)) + fields + tail
        try:
            offset = self._stream.tell()
            self._stream.write(head)
            self._stream.write(data)
        except OSError as exc:
            raise self._failed(exc) from exc
        return offset, len(head) + len(data)

    def _write_message_index(self, channel_id: int, entries: np.ndarray) -> None:
        """One MessageIndex record; ``entries`` (log_time, offset) rows, C-contiguous ``<u8``."""
        head = struct.pack("<BQHI", 0x07, 2 + 4 + entries.nbytes, channel_id, entries.nbytes)
        try:
            self._stream.write(head)
            self._stream.write(np.ascontiguousarray(entries).data)
        except OSError as exc:
            raise self._failed(exc) from exc

    def _flush(self) -> None:
        try:
            self._stream.flush()
        except OSError as exc:
            raise self._failed(exc) from exc

    def flush(self) -> None:
        """Write the chunk in progress (if any) and flush the file to the OS."""
        self._check_open()
        self._finish_chunk()
        self._flush()

    # --------------------------------------------------------------- metadata
    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Write one MCAP Metadata record.

        Parameters
        ----------
        name
            Metadata name, e.g. ``"run"`` or ``"summary"``.
        data
            Key → JSON-ready value. Every value is stored as its JSON text (MCAP metadata
            values are strings); :func:`~puncture_rt.recording.reader.read_recording`
            decodes them back.
        """
        self._check_open()
        from mcap.records import Metadata, MetadataIndex

        strings = {str(k): json.dumps(v, default=str) for k, v in data.items()}
        offset, length = self._write_record(Metadata(name=name, metadata=strings))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))
        self._metadata_count += 1
        self._flush()

    def write_run_metadata(
        self, config: Mapping[str, Any], phase_names: list[str], extra: Mapping[str, Any] | None = None
    ) -> None:
        """Write metadata ``"run"``: config, software and schema version, phase names, start time.

        Parameters
        ----------
        config
            The resolved configuration, JSON-ready (``LoadedConfig.to_dict()``).
        phase_names
            Phase names, indexed by the samples' ``phase`` field.
        extra
            More JSON-ready entries (e.g. ``{"command": "simulate", "seed": 0}``).
        """
        from puncture_rt import __version__

        start = datetime.fromtimestamp(self.t0_ns / 1e9, tz=timezone.utc)
        data: dict[str, Any] = {
            "config": dict(config),
            "software_version": __version__,
            "phase_names": list(phase_names),
            "schema_version": SCHEMA_VERSION,
            "start_time_ns": self.t0_ns,
            "start_time": start.isoformat(),
        }
        data.update(extra or {})
        self.add_metadata("run", data)

    # ------------------------------------------------------------------ close
    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        """Write the last chunk, metadata ``"summary"`` (if given) and the MCAP summary.

        Parameters
        ----------
        summary
            The run's final summary (JSON-ready), stored as metadata ``"summary"``.
        """
        if self._closed:
            return
        try:
            self._finish(summary)
        except BaseException:
            if self._tmp is not None:  # an atomic recording is all or nothing
                self.abort()
            raise
        if self._tmp is not None:
            commit(self._tmp, self.path)

    def _finish(self, summary: Mapping[str, Any] | None) -> None:
        from mcap.records import DataEnd, Footer

        self._finish_chunk()
        if summary is not None:
            self.add_metadata("summary", summary)
        self._write_record(DataEnd(data_section_crc=0))
        summary_start = self._stream.tell()
        section = summary_section(SummaryMaterial(
            schemas=self._schemas, channels=self._channels, chunk_indexes=self._chunk_indexes.records(),
            metadata_indexes=self._metadata_indexes, counts=dict(self._counts), start_time=self._start_time or 0,
            end_time=self._end_time, chunk_count=self._chunk_count, metadata_count=self._metadata_count,
        ), summary_start)
        try:
            self._stream.write(section.data)
        except OSError as exc:
            raise self._failed(exc) from exc
        self._write_record(Footer(summary_start=summary_start, summary_offset_start=section.offset_start,
                                  summary_crc=section.crc))
        try:
            self._stream.write(MCAP_MAGIC)
            self._stream.close()
        except OSError as exc:
            raise self._failed(exc) from exc
        self._closed = True

    def abort(self) -> None:
        """Flush what was written and close the file without a summary (like a crash).

        Never raises: after a write error (a full disk) the chunk in progress cannot be
        written either, and the file ends at the last complete record the OS accepted.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._finish_chunk()
        except OSError:
            pass  # the error that brought us here, again
        try:
            self._stream.close()  # closes the file even when the final flush fails
        except OSError:
            pass
        if self._tmp is not None:  # an atomic recording is all or nothing
            discard(self._tmp)

    @property
    def message_count(self) -> int:
        """Messages written so far (both channels)."""
        return sum(self._counts.values())

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is not None and self._tmp is not None:
            self.abort()
        else:
            self.close()
