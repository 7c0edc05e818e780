"""Chunk layout: the reused one-phase buffers, chunks of every size, events in log-time order."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from puncture_rt.recording.chunk import ChunkBuffer
from puncture_rt.recording.reader import read_recording
from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.recording.writer import McapRecorder
from test_recording import PHASES, T0_NS, make_samples


def _general_layout(buf: ChunkBuffer) -> tuple[bytes, bytes]:
    """The records and index of ``buf`` laid out by the general (run by run) path."""
    recs = np.frombuffer(b"".join(buf._blocks), dtype=SAMPLE_DTYPE)
    log_time = recs["t_ns"].astype("<u8") + np.uint64(T0_NS)
    seq32 = (recs["seq"] & np.uint64(0xFFFFFFFF)).astype("<u4")
    body, starts = buf._messages(recs, recs["phase"], seq32, log_time)
    index = np.empty((len(recs), 2), dtype="<u8")
    index[:, 0] = log_time
    index[:, 1] = starts
    return body.tobytes(), index.tobytes()


def test_one_phase_chunks_in_reused_buffers_equal_the_general_layout() -> None:
    """Chunk after chunk (smaller, larger, another phase, seq past 2**32), the reused buffers
    hold exactly the records and index the general path lays out."""
    s = make_samples(3000)
    s["phase"] = 0
    s["seq"] += np.uint64(2**32 - 1000)  # the MCAP sequence wraps inside the chunk
    buf = ChunkBuffer(128 * 1024, T0_NS)
    buf.set_names(PHASES)
    for a, b, phase in ((0, 100, 0), (100, 400, 0), (400, 450, 0), (450, 800, 2), (800, 1200, 2)):
        part = s[a:b].copy()
        part["phase"] = phase
        raw = part.tobytes()
        assert buf.add_samples(raw, buf.phases_of(raw)) == b - a
        want_body, want_index = _general_layout(buf)
        built = buf.build()
        assert built.data.tobytes() == want_body
        assert built.sample_index.tobytes() == want_index
        assert built.start_time == T0_NS + int(part["t_ns"][0]) and built.end_time == T0_NS + int(part["t_ns"][-1])
        buf.clear()


def test_files_of_many_chunk_sizes_round_trip(tmp_path: Path) -> None:
    """flush() between blocks gives chunks of every size; each reads back bit for bit."""
    s = make_samples(9000)
    p = tmp_path / "flushes.mcap"
    rec = McapRecorder(p, t0_ns=T0_NS, chunk_size=32 * 1024)
    rng = np.random.default_rng(1)
    a = 0
    while a < len(s):
        b = min(len(s), a + int(rng.integers(1, 700)))
        rec.write_samples(s[a:b], PHASES)
        if rng.random() < 0.3:
            rec.flush()
        a = b
    rec.close()
    assert read_recording(p).samples.tobytes() == s.tobytes()


def test_an_event_read_after_later_samples_goes_before_them(tmp_path: Path) -> None:
    """`run`'s I/O process reads a poll's samples, then its events: an event of tick k may come
    after samples k+1..; within the chunk it is placed by log time (mcap doctor's strict order)."""
    from mcap.reader import make_reader

    s = make_samples(3000)
    p = tmp_path / "order.mcap"
    rec = McapRecorder(p, t0_ns=T0_NS, chunk_size=1 << 20)
    rec.write_event(0, 0, "transition", {"to": "running"})
    for a in range(0, 3000, 20):
        rec.write_samples(s[a:a + 20], PHASES)
        if a in (600, 1500):  # an event of a tick 15 samples back, and one of the last sample
            k = a + 5 if a == 600 else a + 19
            rec.write_event(int(s["t_ns"][k]), int(s["seq"][k]), "transition", {"at": k})
    rec.close()
    with open(p, "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert times == sorted(times)
    r = read_recording(p)
    assert r.samples.tobytes() == s.tobytes()
    assert [e["detail"].get("at") for e in r.events] == [None, 605, 1519]


def test_unnamed_phase_is_refused_whatever_the_block_and_nothing_is_taken(tmp_path: Path) -> None:
    """The one-phase shortcut of add_block checks the name too: a block all of an unnamed
    phase, one that starts with it, and one with it inside are refused, and none is written."""
    import pytest

    from puncture_rt.core.errors import RecordingError

    s = make_samples(600)
    s["phase"] = 1
    p = tmp_path / "bad.mcap"
    rec = McapRecorder(p, t0_ns=T0_NS, chunk_size=16 * 1024)
    rec.write_samples(s[:100], PHASES)
    for where in (slice(100, 120), slice(100, 101), slice(110, 111)):
        bad = s[100:120].copy()
        bad["phase"][where.start - 100:where.stop - 100] = len(PHASES)
        with pytest.raises(RecordingError, match=f"phase index {len(PHASES)}"):
            rec.write_samples(bad, PHASES)
        assert rec.message_count == 100
    rec.write_samples(s[100:], PHASES)
    rec.close()
    assert read_recording(p).samples.tobytes() == s.tobytes()
