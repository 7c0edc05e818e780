"""Read a recording back into numpy, tolerating files cut short by a killed process.

The file is read sequentially, like ``mcap.stream_reader.StreamReader``, but the
top-level record framing (opcode + length) is walked first so that the reader stops
cleanly at the first incomplete record, and message indexes (one Python object per
message in ``mcap``) are skipped; channels, chunks and metadata are parsed with
``mcap.records``. It does not need the summary section. A file without a footer
(the process was killed, or the disk filled) is read up to its last complete chunk and
flagged ``truncated`` with a warning saying what is missing.

Old files: a version-1 recording (field names f_uN, u_V, H_hat, Xi, ...; JSON events)
and a version-2 one (``pad`` named in the ``.msg``, int64 event ``seq``) have the same
sample byte layout, so they are read with the current names; JSON events are decoded as
JSON, CDR ``puncture_rt/msg/Event`` messages from their ``detail_json``.

Samples are decoded without a per-message Python object: each ``/puncture/sample``
message is ``CDR_HEADER + packed SAMPLE_DTYPE record + CDR string``, so the fixed parts
are joined into one buffer and viewed with ``np.frombuffer``.

The framing walk is :mod:`puncture_rt.recording.frames`, the decoding of each chunk
:mod:`puncture_rt.recording.collector`; this module reads a file with them and says what
it found.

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
from collections.abc import Callable
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import IO, Any

import numpy as np

from puncture_rt.core.errors import RecordingError
from puncture_rt.core.sample import SAMPLE_DTYPE, SCHEMA_VERSION
from puncture_rt.recording.collector import PARSE_ERRORS, Collector, SchemaMismatch, read_chunk
from puncture_rt.recording.frames import (OP_CHANNEL, OP_CHUNK, OP_METADATA, OP_SCHEMA, Problem, truncation_warning,
                                          walk_frames)
from puncture_rt.recording.layout import MCAP_MAGIC, SAMPLE_TOPIC
from puncture_rt.recording.schema import SCHEMA_NAME

__all__ = ["Problem", "Recording", "foreign_problem", "read_ours", "read_recording"]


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
            frame = walk_frames(f, size)
            col, metadata, problems = _read_records(f, frame.wanted, progress=progress, size=size)
        except SchemaMismatch as exc:
            raise RecordingError(path=p, reason=str(exc)) from exc
        except OSError as exc:
            raise RecordingError(path=p, reason=f"read failed: {exc.strerror or exc}") from exc
    problems = sorted([*frame.problems, *problems], key=lambda pr: pr.offset)
    if col.bodies:
        samples = np.concatenate(col.bodies).reshape(-1).view(SAMPLE_DTYPE)
    else:
        samples = np.zeros(0, dtype=SAMPLE_DTYPE)
    names = _phase_names(metadata, col.names)
    parts = [] if frame.has_footer else [truncation_warning(frame, len(samples), samples)]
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


def _read_records(f: IO[bytes], records: list[tuple[int, int, int]], *,
                  progress: Callable[[int, int], None] | None = None, size: int = 0
                  ) -> tuple[Collector, dict[str, dict[str, Any]], list[Problem]]:
    """Parse the wanted top-level records (offset, opcode, length); damage is captured per record."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Metadata, Schema

    col = Collector()
    metadata: dict[str, dict[str, Any]] = {}
    problems: list[Problem] = []
    parsers = {OP_SCHEMA: Schema.read, OP_CHANNEL: Channel.read, OP_CHUNK: Chunk.read,
               OP_METADATA: Metadata.read}
    kinds = {OP_SCHEMA: "schema", OP_CHANNEL: "channel", OP_CHUNK: "chunk", OP_METADATA: "metadata"}
    for offset, opcode, length in records:
        f.seek(offset + 9)
        payload = f.read(length)
        try:
            rec = parsers[opcode](ReadDataStream(BytesIO(payload)))
        except (McapError, *PARSE_ERRORS) as exc:
            problems.append(Problem(offset, kinds[opcode], f"record cannot be parsed ({exc or type(exc).__name__}); skipped"))
            continue
        if isinstance(rec, Schema):
            col.schema(rec.id, rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            col.channel(rec.id, rec.topic, rec.schema_id, rec.message_encoding)
            if rec.id in col.foreign:
                problems.append(Problem(offset, "channel", col.foreign[rec.id]))
        elif isinstance(rec, Chunk):
            problems.extend(read_chunk(col, rec, offset, length))
            if progress is not None:
                progress(offset + 9 + length, size)
        elif isinstance(rec, Metadata):
            meta, why = _checked_metadata(rec.name, _decode_metadata(rec.metadata))
            metadata[rec.name] = meta
            problems.extend(Problem(offset, "metadata", w) for w in why)
    return col, metadata, problems


def _decode_metadata(values: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, text in values.items():
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text
    return out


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


def _foreign(col: Collector) -> str | None:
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
