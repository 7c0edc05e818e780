"""The shared-memory SPSC ring: records, wrap-around, overflow, events, cross-process."""

from __future__ import annotations

import multiprocessing as mp

import numpy as np
import pytest

from puncture_rt.service import ring as R
from puncture_rt.core.sample import FIELD_NAMES, SAMPLE_DTYPE


def _rec(i: int) -> tuple[int | float, ...]:
    vals: list[int | float] = [i, i * 100, 7, i * 1e-4]
    vals += [float(i) + k for k in range(12)]
    vals += [i % 3, 2, 3, 0]
    assert len(vals) == len(FIELD_NAMES)
    return tuple(vals)


@pytest.fixture()
def ring():
    r = R.SharedRing.create(1024, 16)
    yield r
    r.close()


def test_struct_matches_dtype() -> None:
    rec = _rec(5)
    arr = np.zeros(1, dtype=SAMPLE_DTYPE)
    arr[0] = rec
    assert R.SAMPLE_STRUCT.pack(*rec) == arr.tobytes()


def test_capacity_is_power_of_two() -> None:
    r = R.SharedRing.create(1500, 10)
    try:
        assert r.spec.capacity == 2048 and r.spec.event_capacity == 16
    finally:
        r.close()


def test_roundtrip_and_wraparound(ring: R.SharedRing) -> None:
    consumer = R.SharedRing.attach(ring.spec)
    try:
        got = []
        i = 0
        for _ in range(5):  # 5 × 700 records through a 1024 ring: wraps several times
            for _ in range(700):
                ring.emit(_rec(i))
                i += 1
            got.append(consumer.read_samples())
        out = np.concatenate(got)
        assert len(out) == 3500
        assert out["seq"].tolist() == list(range(3500))
        assert tuple(out[1234].tolist()) == _rec(1234)
        assert ring.drops == 0 and consumer.pending() == 0
    finally:
        consumer.close()


def test_overflow_counts_drops_and_never_blocks(ring: R.SharedRing) -> None:
    for i in range(1024 + 10):
        ring.emit(_rec(i))
    assert ring.drops == 10
    assert ring.counters()["sample_drops"] == 10
    out = ring.read_samples()
    assert len(out) == 1024 and out["seq"][-1] == 1023  # newest dropped, oldest kept
    ring.emit(_rec(9999))
    assert ring.read_samples()["seq"].tolist() == [9999]


def test_events_roundtrip_blackbox_and_truncation(ring: R.SharedRing) -> None:
    ring.blackbox_samples = 100
    ring.event(5, 3, "transition", {"from": "armed", "to": "running"})
    ring.event(9, 250, "fault", {"check": "force_limit", "value": 2000.0, "limit": 1500.0})
    ring.event(10, 251, "big", {"x": "y" * 5000})
    evs = ring.read_events()
    assert [e["kind"] for e in evs] == ["transition", "fault", "big"]
    assert evs[0] == {"t_ns": 5, "seq": 3, "kind": "transition", "detail": {"from": "armed", "to": "running"}}
    assert evs[1]["detail"]["blackbox"] == {"first_seq": 150, "last_seq": 250, "samples": 101}
    assert evs[1]["detail"]["check"] == "force_limit"
    assert evs[2]["detail"]["truncated"] is True
    assert ring.read_events() == []


def test_event_overflow_counts(ring: R.SharedRing) -> None:
    for i in range(20):
        ring.event(i, i, "e", {})
    assert ring.event_drops == 4
    assert len(ring.read_events()) == 16


def _consume(spec: R.RingSpec, n: int, q: mp.Queue) -> None:  # type: ignore[type-arg]
    r = R.SharedRing.attach(spec)
    seqs: list[int] = []
    try:
        while len(seqs) < n:
            seqs.extend(r.read_samples()["seq"].tolist())
        q.put((len(seqs), seqs == list(range(n))))
    finally:
        r.close()


def test_cross_process_lossless() -> None:
    n = 50_000
    r = R.SharedRing.create(1 << 16, 16)
    try:
        ctx = mp.get_context("fork")
        q = ctx.Queue()
        p = ctx.Process(target=_consume, args=(r.spec, n, q))
        p.start()
        for i in range(n):
            r.emit(_rec(i))
        count, in_order = q.get(timeout=60)
        p.join(timeout=10)
        assert r.drops == 0
        assert count == n and in_order
    finally:
        r.close()


def test_a_ring_larger_than_the_free_shared_memory_is_a_one_line_error(monkeypatch) -> None:
    """tmpfs allocates on first touch: a ring past /dev/shm's free space must fail before the run, not SIGBUS in it."""
    import os

    import pytest

    from puncture_rt.core.errors import RecordingError
    from puncture_rt.service import ring as R

    class _Full:
        f_bavail = 1
        f_frsize = 4096

    monkeypatch.setattr(R.os, "statvfs", lambda _p: _Full())
    with pytest.raises(RecordingError) as info:
        R.SharedRing.create(1 << 16)
    assert "loop.ring_capacity" in str(info.value) and "\n" not in str(info.value)
    assert not [n for n in os.listdir("/dev/shm") if n.startswith(R.SEGMENT_PREFIX + str(os.getpid()))]


def test_read_samples_copies_at_every_wrap_offset_and_empty_reads(ring: R.SharedRing) -> None:
    """Blocks of 1..97 across the ring's end are the records emitted, copies the ring may reuse;
    an empty read is an empty SAMPLE_DTYPE block, a new object each time."""
    consumer = R.SharedRing.attach(ring.spec)
    try:
        e0, e1 = consumer.read_samples(), consumer.read_samples()
        assert len(e0) == 0 and e0.dtype == SAMPLE_DTYPE and e0 is not e1
        i = j = 0
        kept = []
        for size in [*range(1, 98), *range(97, 0, -1)] * 3:
            for _ in range(size):
                ring.emit(_rec(i))
                i += 1
            block = consumer.read_samples(max(1, size - 3))
            kept.append((j, block))
            j += len(block)
            rest = consumer.read_samples()
            kept.append((j, rest))
            j += len(rest)
        assert j == i and ring.drops == 0
        for start, block in kept:  # every block still holds what it was read as: a copy
            assert block.flags.writeable
            assert block["seq"].tolist() == list(range(start, start + len(block)))
            if len(block):
                assert tuple(block[-1].tolist()) == _rec(start + len(block) - 1)
    finally:
        consumer.close()
