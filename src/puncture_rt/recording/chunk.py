"""One MCAP chunk in the making: samples and events buffered, laid out in one pass.

:meth:`McapRecorder.write_samples <puncture_rt.recording.writer.McapRecorder.write_samples>`
is called with small blocks (about 20 samples per poll of the I/O process at 10 kHz), so
the work per block is kept to a few C-level calls on its bytes (numpy's per-call overhead
is microseconds, and a structured-array copy walks the fields one by one): the block's
packed bytes are kept, its phase bytes checked and its message sizes summed (to close the
chunk at the same message as before). When the chunk is full the whole buffer becomes MCAP Message
records at once (:meth:`ChunkBuffer.build`): numpy structured arrays whose packed bytes are
the records (opcode, length, channel, sequence, log and publish time, then the CDR message:
header, the packed sample, the phase name string). A chunk of one phase and no event (nearly
all) reuses the previous chunk's buffers, constant fields already filled; otherwise there is
one array per run of equal phase, with the event records spliced in by log time (never after
where they were written). That costs tens of ns a sample,
instead of the microseconds of :meth:`mcap.writer.Writer.add_message` (a Python call and
a struct pack per message), which is why the recorder lays out its chunks itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from puncture_rt.recording.layout import MSG_OPCODE, REC_SIZE, PhaseLayout
from puncture_rt.core.sample import SAMPLE_DTYPE

#: Runs of equal phase up to which a chunk is laid out run by run (else phase by phase, scattered).
_MAX_RUNS = 64
_U8: np.dtype = np.dtype("<u8")
_FIELDS = SAMPLE_DTYPE.fields
assert _FIELDS is not None
#: byte offset of ``phase`` inside a packed sample
PHASE_OFFSET: int = _FIELDS["phase"][1]


@dataclass(frozen=True)
class BuiltChunk:
    """The uncompressed records of one chunk and what its indexes need.

    Attributes
    ----------
    data
        The chunk's records, in write order (uint8, contiguous).
    sample_index, event_index
        MessageIndex entries (log_time, offset in ``data``), shape (n, 2), ``<u8``; one
        row per message of that channel, in chunk order.
    start_time, end_time
        Earliest and latest ``log_time`` in the chunk, ns.
    """

    data: np.ndarray
    sample_index: np.ndarray
    event_index: np.ndarray
    start_time: int
    end_time: int


class ChunkBuffer:
    """Samples and event records of the chunk in progress.

    Parameters
    ----------
    chunk_size
        Target uncompressed size, bytes: :meth:`add_samples` takes messages until the
        chunk reaches it (the message that crosses it is the chunk's last).
    t0_ns
        Added to a sample's ``t_ns`` to give its ``log_time`` (ns since the epoch).
    channel_id
        MCAP channel of the samples.
    """

    def __init__(self, chunk_size: int, t0_ns: int, channel_id: int = 1) -> None:
        self.chunk_size = int(chunk_size)
        self._t0 = np.uint64(t0_ns)
        self._channel_id = channel_id
        self._blocks: list[bytes] = []  # the packed samples pending, block by block
        self.n = 0  #: samples pending
        self.nbytes = 0  #: uncompressed size of the records pending, bytes
        self._events: list[tuple[int, int, bytes]] = []  # (samples before it, log_time, record)
        self.names: list[str] | None = None  #: the phase names the pending samples were written with
        self._layouts: list[PhaseLayout] = []
        self._sizes = np.zeros(0, dtype=np.int64)  # message size by phase index
        self._size_list: list[int] = []
        self._uniform = 0  # the message size when every phase's is the same, else 0
        self._valid = b""  # the phase bytes that have a name
        self._cache: dict[str, PhaseLayout] = {}
        # (layout, message buffer, index buffer) of the last one-phase chunk, reused
        self._reuse: tuple[PhaseLayout, np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ names
    def set_names(self, phase_names: list[str]) -> None:
        """Use ``phase_names`` from now on (call on an empty buffer)."""
        assert self.n == 0, "phase names change only between chunks of samples"
        self.names = list(phase_names)
        self._layouts = [self._layout(name) for name in self.names]
        self._size_list = [lay.dtype.itemsize for lay in self._layouts]
        self._sizes = np.array(self._size_list, dtype=np.int64)
        self._uniform = self._size_list[0] if len(set(self._size_list)) == 1 else 0
        self._valid = bytes(range(min(len(self.names), 256)))

    def _layout(self, name: str) -> PhaseLayout:
        lay = self._cache.get(name)
        if lay is None:
            lay = self._cache[name] = PhaseLayout(name, channel_id=self._channel_id)
        return lay

    # ------------------------------------------------------------------ adding
    @staticmethod
    def phases_of(raw: bytes) -> bytes:
        """The ``phase`` byte of each packed sample in ``raw``."""
        return raw[PHASE_OFFSET::REC_SIZE]

    def bad_phase(self, phases: bytes) -> int | None:
        """A phase index in ``phases`` that has no name, or None."""
        bad = phases.translate(None, self._valid)
        return bad[0] if bad else None

    def add_block(self, records: np.ndarray) -> tuple[bytes, bytes] | int:
        """Copy a block of samples in; the per-block path of the I/O process, kept to a few C calls.

        Parameters
        ----------
        records
            SAMPLE_DTYPE records, contiguous or not (the caller may reuse them afterwards).

        Returns
        -------
        tuple of bytes or int
            ``(raw, phases)`` of the samples the chunk did not take (it is :attr:`full`:
            write it, then :meth:`add_samples` the rest), or ``-1`` when all were taken, or
            the phase index (≥ 0) of a sample whose phase has no name (nothing taken).
        """
        raw = records.tobytes()  # a copy: the caller may reuse its block
        phases = raw[PHASE_OFFSET::REC_SIZE]
        n = len(phases)
        p = phases[0]
        if p < len(self._valid) and not phases.strip(phases[:1]):  # one named phase: the common case
            size = n * self._size_list[p]
            if self.nbytes + size < self.chunk_size:
                self._blocks.append(raw)
                self.n += n
                self.nbytes += size
                return -1
        else:
            bad = phases.translate(None, self._valid)
            if bad:
                return bad[0]
        taken = self.add_samples(raw, phases)
        return -1 if taken == n else (raw[taken * REC_SIZE:], phases[taken:])

    def add_samples(self, raw: bytes, phases: bytes) -> int:
        """Take packed samples from the front of ``raw`` until the chunk is full.

        Parameters
        ----------
        raw
            Packed SAMPLE_DTYPE records (``records.tobytes()``), phases checked with
            :meth:`bad_phase`.
        phases
            :meth:`phases_of` ``raw``.

        Returns
        -------
        int
            How many were taken: all of them, or fewer when the chunk reached
            ``chunk_size`` (then :attr:`full` is True and the chunk must be written).
        """
        n = len(phases)
        if self._uniform:
            size = n * self._uniform
        else:
            size = sum(phases.count(p) * s for p, s in enumerate(self._size_list))
        if self.nbytes + size >= self.chunk_size:
            sizes = self._sizes[np.frombuffer(phases, dtype=np.uint8)]
            ends = np.cumsum(sizes)
            # the first message whose end reaches the room left is the chunk's last
            n = min(n, int(np.searchsorted(ends, self.chunk_size - self.nbytes, side="left")) + 1)
            size = int(ends[n - 1])
            if n < len(phases):
                raw = raw[:n * REC_SIZE]
        self._blocks.append(raw)
        self.n += n
        self.nbytes += size
        return n

    def add_event(self, log_time: int, record: bytes) -> None:
        """Append one serialised Message record (an event) after the samples so far."""
        self._events.append((self.n, log_time, record))
        self.nbytes += len(record)

    @property
    def full(self) -> bool:
        """The chunk reached ``chunk_size``."""
        return self.nbytes >= self.chunk_size

    @property
    def empty(self) -> bool:
        """Nothing pending."""
        return self.n == 0 and not self._events

    def clear(self) -> None:
        """Forget what is pending (after it was written)."""
        self.n = 0
        self.nbytes = 0
        self._events = []
        self._blocks = []

    # ------------------------------------------------------------------ layout
    def build(self) -> BuiltChunk:
        """Lay out the pending samples and events as the chunk's records, in write order.

        The returned arrays may be views of buffers this object reuses for the next chunk:
        write them out before adding more samples.
        """
        n = self.n
        recs = np.frombuffer(b"".join(self._blocks), dtype=SAMPLE_DTYPE)
        phase = recs["phase"]
        if n and not self._events and phase[0] == phase[-1] and not np.any(phase != phase[0]):
            return self._build_one_phase(recs, int(phase[0]))
        log_time = recs["t_ns"].astype(_U8) + self._t0
        seq32 = (recs["seq"] & np.uint64(0xFFFFFFFF)).astype("<u4")
        body, starts = self._messages(recs, phase, seq32, log_time)
        ev_index = np.zeros((len(self._events), 2), dtype=_U8)
        if self._events:
            body, starts = self._splice_events(body, starts, ev_index, self._event_places(log_time))
        sample_index = np.empty((n, 2), dtype=_U8)
        sample_index[:, 0] = log_time
        sample_index[:, 1] = starts
        times = [int(log_time.min()), int(log_time.max())] if n else []
        times += [t for _, t, _ in self._events]
        return BuiltChunk(body, sample_index, ev_index, min(times, default=0), max(times, default=0))

    def _build_one_phase(self, recs: np.ndarray, p: int) -> BuiltChunk:
        """The common chunk, samples of one phase and no event, laid out in reused buffers.

        The buffers hold a whole chunk's messages with the fields every message shares
        (opcode, length, channel, CDR header, phase name) and the index's byte offsets
        already filled, so a chunk writes only sequence, times and the samples into
        memory that is already mapped (a fresh megabyte costs page faults every chunk).
        """
        lay = self._layouts[p]
        n = len(recs)
        if self._reuse is None or self._reuse[0] is not lay or len(self._reuse[1]) < n:
            full = self.chunk_size // lay.dtype.itemsize + 1  # the most samples a chunk takes
            cap = full if n <= full <= 2 * n else n  # an early, small chunk does not size the buffer
            msgs = np.empty(cap, dtype=lay.dtype)
            msgs[:] = lay.template[0]
            index = np.empty((cap, 2), dtype=_U8)
            index[:, 1] = np.arange(cap, dtype=_U8) * np.uint64(lay.dtype.itemsize)
            self._reuse = (lay, msgs, index)
        _, msgs, index = self._reuse
        out = msgs[:n]
        # t_ns ≥ 0 (ns since start): its bits as uint64, plus t0, without a float detour
        log_time = out["log_time"]
        np.add(recs["t_ns"].view(_U8), self._t0, out=log_time)
        out["publish_time"] = log_time
        out["sequence"] = recs["seq"]  # uint64 to uint32 wraps: the MCAP sequence is seq mod 2**32
        out["record"] = recs.view(lay.dtype["record"])
        sample_index = index[:n]
        sample_index[:, 0] = log_time
        return BuiltChunk(out.view(np.uint8), sample_index, np.zeros((0, 2), dtype=_U8),
                          int(log_time.min()), int(log_time.max()))

    def _messages(self, recs: np.ndarray, phase: np.ndarray, seq32: np.ndarray,
                  log_time: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The sample Message records back to back (uint8) and each one's offset."""
        n = len(recs)
        if n == 0:
            return np.zeros(0, dtype=np.uint8), np.zeros(0, dtype=_U8)
        cuts = np.flatnonzero(phase[1:] != phase[:-1]) + 1
        if len(cuts) == 0:  # the common case: one phase for the whole chunk
            lay = self._layouts[int(phase[0])]
            size = lay.dtype.itemsize
            msgs = self._fill(lay, recs, seq32, log_time)
            return msgs.view(np.uint8), np.arange(n, dtype=_U8) * np.uint64(size)
        sizes = self._sizes[phase]
        ends = np.cumsum(sizes)
        starts = (ends - sizes).astype(_U8)
        out = np.empty(int(ends[-1]), dtype=np.uint8)
        if len(cuts) < _MAX_RUNS:
            bounds = [0, *cuts.tolist(), n]
            for a, b in zip(bounds[:-1], bounds[1:]):
                lay = self._layouts[int(phase[a])]
                lo = int(starts[a])
                out[lo:lo + (b - a) * lay.dtype.itemsize] = self._fill(lay, recs[a:b], seq32[a:b],
                                                                      log_time[a:b]).view(np.uint8)
        else:  # phases alternate often: one array per phase, scattered to its messages' places
            for p in np.unique(phase).tolist():
                idx = np.flatnonzero(phase == p)
                lay = self._layouts[p]
                size = lay.dtype.itemsize
                msgs = self._fill(lay, recs[idx], seq32[idx], log_time[idx])
                where = starts[idx].astype(np.intp)[:, None] + np.arange(size, dtype=np.intp)
                out[where] = msgs.view(np.uint8).reshape(-1, size)
        return out, starts

    @staticmethod
    def _fill(lay: PhaseLayout, recs: np.ndarray, seq32: np.ndarray, log_time: np.ndarray) -> np.ndarray:
        msgs = np.empty(len(recs), dtype=lay.dtype)
        tmpl = lay.template[0]
        msgs["opcode"] = MSG_OPCODE
        msgs["length"] = tmpl["length"]
        msgs["channel"] = tmpl["channel"]
        msgs["sequence"] = seq32
        msgs["log_time"] = log_time
        msgs["publish_time"] = log_time
        msgs["cdr_header"] = tmpl["cdr_header"]
        msgs["record"] = recs.view(lay.dtype["record"])
        msgs["phase_name"] = tmpl["phase_name"]
        return msgs

    def _event_places(self, log_time: np.ndarray) -> np.ndarray:
        """How many of the chunk's samples go before each event: log-time order where it can.

        An event goes after the samples written before it, except those with a later
        ``log_time``: the I/O process of ``run`` reads a poll's samples before its events,
        so an event of tick k may arrive after samples k+1.. of the same poll. Events keep
        their own order; samples in an earlier chunk stay where they are.
        """
        written = np.array([pos for pos, _, _ in self._events], dtype=np.int64)
        times = np.array([t for _, t, _ in self._events], dtype=_U8)
        by_time = np.searchsorted(log_time, times, side="right")  # samples arrive in time order
        return np.maximum.accumulate(np.minimum(written, by_time))

    def _splice_events(self, body: np.ndarray, starts: np.ndarray, ev_index: np.ndarray,
                       places: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Insert the event records after ``places[k]`` samples; shift the sample offsets."""
        n = len(starts)
        sample_end = np.append(starts, np.uint64(len(body)))  # byte offset of sample i (n: the end)
        pieces: list[memoryview | bytes] = []
        view = body.data
        done = 0  # body bytes already placed
        extra = 0  # event bytes placed so far
        for k, ((_, t, rec), pos) in enumerate(zip(self._events, places.tolist())):
            cut = int(sample_end[pos])
            pieces.append(view[done:cut])
            done = cut
            ev_index[k, 0] = t
            ev_index[k, 1] = cut + extra
            pieces.append(rec)
            extra += len(rec)
        pieces.append(view[done:])
        data = np.frombuffer(b"".join(pieces), dtype=np.uint8)
        # sample i comes after every event placed before it
        ev_bytes = np.concatenate(([0], np.cumsum([len(rec) for _, _, rec in self._events]))).astype(_U8)
        shift = ev_bytes[np.searchsorted(places, np.arange(n), side="right")]
        return data, starts + shift
