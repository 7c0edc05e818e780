"""zenoh-ext history settings and the Backfill that fills a late start from a publisher's cache."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator

import pytest
import zenoh

from _hang import wait_until
from _net import loopback_pair
from puncture_rt.telemetry.history import (Backfill, cache_replies, declare_history_publisher, fetch_cache,
                                           sample_history_batches)


def _wait(pred: Callable[[], bool], timeout: float = 10.0) -> bool:
    return wait_until(pred, timeout)


@pytest.fixture()
def pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """(rig session listening on a free port, remote session connected to it)."""
    with loopback_pair() as sessions:
        yield sessions


def test_sample_history_covers_ten_seconds_of_batches() -> None:
    assert sample_history_batches(10.0) >= 1000          # 10 ms batches: 100 a second for 10 s
    assert sample_history_batches(1.0, history_s=2.0) >= 2000
    with pytest.raises(ValueError):
        sample_history_batches(0.0)


def test_backfill_delivers_a_publisher_from_its_first_put(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    """A subscriber whose first put from a publisher is not its first (source_sn > 0) gets the
    earlier ones from the cache, in order, before the rest; nothing twice."""
    rig, remote = pair
    got: list[str] = []
    lock = threading.Lock()

    def deliver(s: zenoh.Sample) -> None:
        with lock:
            got.append(s.payload.to_string())

    pub = declare_history_publisher(rig, "bf/x", history=100, encoding="text/plain", priority=zenoh.Priority.DATA)
    for i in range(5):
        pub.put(f"p{i}")  # nobody listens yet: only the cache has them
    fill = Backfill(remote, "bf/x", deliver)
    plain = remote.declare_subscriber("bf/x", fill)  # a plain subscriber: no history of its own
    probe = rig.declare_publisher("bf/x")
    try:
        assert _wait(lambda: bool(getattr(probe.matching_status, "matching", False)))
        for i in range(5, 8):
            pub.put(f"p{i}")
        assert _wait(lambda: len(got) >= 8), got
        time.sleep(0.2)  # a duplicate would arrive now
    finally:
        plain.undeclare()
        probe.undeclare()
        pub.undeclare()
    assert got == [f"p{i}" for i in range(8)]
    assert fill.recovered == 5


def test_fetch_cache_returns_what_the_publisher_holds(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    rig, remote = pair
    pub = declare_history_publisher(rig, "bf/y", history=3, encoding="text/plain", priority=zenoh.Priority.DATA)
    try:
        for i in range(6):
            pub.put(f"q{i}")
        got: list[str] = []
        assert _wait(lambda: bool(got.extend(s.payload.to_string() for s in fetch_cache(remote, "bf/y",
                                                                                        timeout_s=1.0)) or got))
    finally:
        pub.undeclare()
    assert sorted(got) == ["q3", "q4", "q5"]  # the last `history` puts


def test_cache_replies_below_sn_streams_only_the_gap_in_order(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    """The backfill asks a cache only for the puts below the first one it saw, and they come in
    the cache's order: a rejoining viewer no longer pulls the whole 10 s cache a second time."""
    rig, remote = pair
    pub = declare_history_publisher(rig, "bf/z", history=50, encoding="text/plain", priority=zenoh.Priority.DATA)
    try:
        for i in range(60):
            pub.put(f"r{i}")  # the cache keeps r10..r59 (source_sn 10..59)
        whole: list[int] = []
        assert _wait(lambda: bool(whole.extend(int(s.source_info.source_sn) for s in
                                               cache_replies(remote, "bf/z", timeout_s=1.0)) or whole))
        gap = [int(s.source_info.source_sn) for s in cache_replies(remote, "bf/z", below_sn=15, timeout_s=1.0)]
    finally:
        pub.undeclare()
    assert sorted(whole) == list(range(10, 60))
    assert gap == [10, 11, 12, 13, 14]


def test_a_late_subscriber_with_a_short_history_gets_the_whole_cache_in_order(
        pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    """history_max asks the AdvancedSubscriber for the newest puts only; the Backfill streams the
    older ones from the cache, so a late viewer still gets every cached put, in order, once."""
    from puncture_rt.telemetry.history import declare_history_subscriber

    rig, remote = pair
    got: list[int] = []
    lock = threading.Lock()

    def deliver(s: zenoh.Sample) -> None:
        with lock:
            got.append(int(s.payload.to_string()))

    pub = declare_history_publisher(rig, "bf/late", history=500, encoding="text/plain",
                                    priority=zenoh.Priority.DATA)
    for i in range(300):
        pub.put(str(i))  # before the subscriber: only the cache has them
    sub = declare_history_subscriber(remote, "bf/late", deliver, history_max=10)
    try:
        assert _wait(lambda: len(got) >= 300), len(got)
        pub.put("300")
        assert _wait(lambda: len(got) >= 301), len(got)
        time.sleep(0.2)  # a duplicate would arrive now
    finally:
        sub.undeclare()
        pub.undeclare()
    assert got == list(range(301))
