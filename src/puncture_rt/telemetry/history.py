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
        session, key, Backfill(session, key, callback),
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


def _source(sample: zenoh.Sample) -> tuple[str, int] | None:
    info = sample.source_info
    if info is None or info.source_id is None or info.source_sn is None:
        return None
    return str(info.source_id), int(info.source_sn)


def fetch_cache(session: zenoh.Session, key: str, *, timeout_s: float = 5.0) -> list[zenoh.Sample]:
    """Every put the advanced publishers on ``key`` still hold in their caches (any order).

    The caches answer on ``<key>/@adv/**`` with samples on ``<key>`` itself, hence
    ``accept_replies=ANY``.
    """
    out = []
    for reply in session.get(f"{key}/@adv/**", consolidation=zenoh.ConsolidationMode.NONE,
                             accept_replies=zenoh.ReplyKeyExpr.ANY, timeout=timeout_s):
        if reply.ok is not None:
            out.append(reply.ok)
    return out


class Backfill:
    """Deliver each publisher's puts in order and from its first, filling a late start from its cache.

    zenoh-ext's AdvancedSubscriber fetches a publisher's history when it learns of it (a
    liveliness token), but a live put that reaches a fresh connection before that token is
    delivered at once, and the history before it is then dropped: a viewer that connects
    while the rig starts loses the first batches (seen on loopback in
    ``tests/test_telemetry_run.py``). This wrapper notices a publisher whose first put
    received has ``source_sn > 0``, holds its puts, fetches the missing ones from the
    publisher's cache (:func:`fetch_cache`, on a worker thread: a Zenoh callback must not
    block on a query), delivers them, then the held ones. Duplicates (by ``source_sn``) are
    dropped. Puts without source info (a plain publisher) pass straight through.

    Parameters
    ----------
    session
        Session for the cache query.
    key
        The subscribed key expression.
    deliver
        The real callback.
    timeout_s
        Longest wait for the cache, s.
    """

    def __init__(self, session: zenoh.Session, key: str, deliver: Callable[[zenoh.Sample], Any], *,
                 timeout_s: float = 5.0) -> None:
        self._session = session
        self._key = key
        self._deliver = deliver
        self._timeout_s = timeout_s
        self._lock = threading.RLock()  # held while delivering: puts reach `deliver` one at a time, in order
        self._last_sn: dict[str, int] = {}
        self._held: dict[str, list[zenoh.Sample]] = {}
        #: puts recovered from caches so far
        self.recovered = 0

    def __call__(self, sample: zenoh.Sample) -> None:
        src = _source(sample)
        with self._lock:
            if src is None:
                self._deliver(sample)
                return
            sid, sn = src
            if sid in self._held:
                self._held[sid].append(sample)
                return
            if sid not in self._last_sn and sn > 0:
                self._held[sid] = [sample]
                threading.Thread(target=self._fill, args=(sid, sn), name="puncture-backfill", daemon=True).start()
                return
            self._pass(sid, sn, sample)

    def _pass(self, sid: str, sn: int, sample: zenoh.Sample) -> None:
        last = self._last_sn.get(sid)
        if last is not None and sn <= last:
            return  # already delivered (from the cache and live, or twice from history)
        self._last_sn[sid] = sn
        self._deliver(sample)

    def _fill(self, sid: str, first_sn: int) -> None:
        try:
            cached = fetch_cache(self._session, self._key, timeout_s=self._timeout_s)
        except zenoh.ZError:
            cached = []  # session closing: deliver what is held
        mine = sorted((s for s in cached if (_source(s) or ("", -1))[0] == sid),
                      key=lambda s: (_source(s) or ("", -1))[1])
        with self._lock:
            for s in mine:
                src = _source(s)
                if src is not None and src[1] < first_sn:
                    self.recovered += 1
                    self._pass(sid, src[1], s)
            for s in self._held.pop(sid, []):
                src = _source(s)
                if src is not None:
                    self._pass(sid, src[1], s)
