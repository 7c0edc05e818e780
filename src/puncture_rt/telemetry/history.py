"""zenoh-ext advanced publishers and subscribers with puncture-rt's history settings.

The service publishes samples, status and events with an ``AdvancedPublisher``: a cache
(the last :data:`SAMPLE_HISTORY_S` of sample batches, every event of the run, the last
status), sample-miss detection (a heartbeat every :data:`HEARTBEAT_S`) and publisher
detection (a liveliness token), so that an ``AdvancedSubscriber`` started before the rig,
or up to :data:`SAMPLE_HISTORY_S` after it started, gets every batch from seq 0 and
every event, and any batch it still misses is counted (:class:`MissCounter`).

A plain Zenoh subscriber still receives every live put unchanged (the advanced publisher
adds a sequence number in the sample's attachment, nothing in the payload); it just has
no history and no recovery.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

import zenoh
from zenoh import ext

#: Sample history a late subscriber can still get, s.
SAMPLE_HISTORY_S = 10.0
#: Events kept for late subscribers: every event of a run (a run has a handful; a flood of
#: refused commands is bounded by this).
EVENT_HISTORY = 10_000
#: Miss-detection heartbeat period, s: a subscriber notices a lost last batch within this.
HEARTBEAT_S = 0.5
#: Slack on the batch count of :data:`SAMPLE_HISTORY_S` (phase changes and seq gaps cut extra batches).
_BATCH_SLACK = 1.25


def sample_history_batches(batch_ms: float, history_s: float = SAMPLE_HISTORY_S) -> int:
    """Batches to cache so that ``history_s`` of samples survive, given the batch period (ms)."""
    if batch_ms <= 0:
        raise ValueError(f"batch_ms must be > 0, got {batch_ms}")
    return max(1, math.ceil(history_s * 1000.0 / batch_ms * _BATCH_SLACK))


def declare_history_publisher(
    session: zenoh.Session,
    key: str,
    *,
    history: int,
    encoding: str,
    priority: zenoh.Priority,
    congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.DROP,
) -> ext.AdvancedPublisher:
    """An ``AdvancedPublisher`` with a cache of ``history`` puts, miss detection and publisher detection.

    Parameters
    ----------
    session
        Open Zenoh session.
    key
        Key expression to publish on.
    history
        Puts kept in the cache for late or recovering subscribers.
    encoding, priority, congestion_control
        As for ``Session.declare_publisher``.
    """
    return ext.declare_advanced_publisher(
        session, key, encoding=zenoh.Encoding(encoding), priority=priority,
        congestion_control=congestion_control,
        cache=ext.CacheConfig(max_samples=history),
        sample_miss_detection=ext.MissDetectionConfig(heartbeat=HEARTBEAT_S, sporadic_heartbeat=None),
        publisher_detection=True,
    )


def declare_history_subscriber(
    session: zenoh.Session,
    key: str,
    callback: Callable[[zenoh.Sample], Any],
    *,
    on_miss: Callable[[int], None] | None = None,
) -> ext.AdvancedSubscriber[None]:
    """An ``AdvancedSubscriber`` that fetches the publishers' history (late joiners too) and recovers misses.

    Parameters
    ----------
    session
        Open Zenoh session.
    key
        Key expression (may hold wildcards).
    callback
        Called with every sample (history first, then live) on a Zenoh thread.
    on_miss
        Called with the number of puts Zenoh could not recover (``Miss.nb``).
    """
    sub = ext.declare_advanced_subscriber(
        session, key, callback,
        history=ext.HistoryConfig(detect_late_publishers=True),
        recovery=ext.RecoveryConfig(periodic_queries=None, heartbeat=True),
        subscriber_detection=True,
    )
    if on_miss is not None:
        notify = on_miss
        sub.sample_miss_listener(lambda miss: notify(int(miss.nb)))
    return sub


class MissCounter:
    """Thread-safe count of puts an advanced subscriber reported as lost."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._n = 0
        self._events = 0

    def __call__(self, nb: int) -> None:
        with self._lock:
            self._n += nb
            self._events += 1

    @property
    def missed(self) -> int:
        """Puts (sample batches, statuses or events) reported missed so far."""
        with self._lock:
            return self._n
