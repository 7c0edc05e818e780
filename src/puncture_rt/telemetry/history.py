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
from collections.abc import Callable, Iterator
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
#: Newest sample batches an AdvancedSubscriber asks a publisher for at once: zenoh-ext collects
#: a publisher's whole history answer before it delivers any of it, so asking for the whole
#: cache (10 s, 13 MB) stepped a rejoining viewer's RSS by 8–12 MiB (scripts/soak.py). The
#: :class:`Backfill` then streams the older ones, put by put.
SAMPLE_HISTORY_AT_ONCE = 64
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
    history_max: int | None = None,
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
    history_max
        Ask each publisher's history for its newest ``history_max`` puts only (None: all);
        the :class:`Backfill` streams the older ones still cached, so nothing is lost and
        the whole history is never held at once (:data:`SAMPLE_HISTORY_AT_ONCE`).
    """
    sub = ext.declare_advanced_subscriber(
        session, key, Backfill(session, key, callback),
        history=ext.HistoryConfig(detect_late_publishers=True, max_samples=history_max),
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


def cache_replies(session: zenoh.Session, key: str, *, below_sn: int | None = None,
                  timeout_s: float = 5.0) -> Iterator[zenoh.Sample]:
    """The puts the advanced publishers on ``key`` still hold in their caches, as they arrive.

    The caches answer on ``<key>/@adv/**`` with samples on ``<key>`` itself, hence
    ``accept_replies=ANY``. ``below_sn`` asks each cache only for its puts with a
    ``source_sn`` below it (zenoh-ext's ``_sn`` range, both ends inclusive). A generator:
    a caller that handles each put and drops it never holds the whole cache (10 s of
    samples is 13 MB), only what Zenoh's reply channel buffers.
    """
    selector = f"{key}/@adv/**" if below_sn is None else f"{key}/@adv/**?_sn=..{below_sn - 1}"
    for reply in session.get(selector, consolidation=zenoh.ConsolidationMode.NONE,
                             accept_replies=zenoh.ReplyKeyExpr.ANY, timeout=timeout_s):
        if reply.ok is not None:
            yield reply.ok


def fetch_cache(session: zenoh.Session, key: str, *, timeout_s: float = 5.0) -> list[zenoh.Sample]:
    """Every put the advanced publishers on ``key`` still hold in their caches (any order), as a list."""
    return list(cache_replies(session, key, timeout_s=timeout_s))


class Backfill:
    """Deliver each publisher's puts in order and from its first, filling a late start from its cache.

    zenoh-ext's AdvancedSubscriber fetches a publisher's history when it learns of it (a
    liveliness token), but a live put that reaches a fresh connection before that token is
    delivered at once, and the history before it is then dropped: a viewer that connects
    while the rig starts loses the first batches (seen on loopback in
    ``tests/test_telemetry_run.py``). This wrapper notices a publisher whose first put
    received has ``source_sn > 0``, holds its puts, fetches the missing ones from the
    publisher's cache (:func:`cache_replies`: only those below that first put, streamed, on a
    worker thread, since a Zenoh callback must not block on a query), delivers them, then the
    held ones. Duplicates (by ``source_sn``) are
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
        # Only the gap below the first put seen, streamed: a viewer that rejoins while the rig
        # runs is first handed the history by the AdvancedSubscriber itself, so its first put
        # is the oldest cached one and the gap is empty. Fetching the whole cache into a list
        # on top of the held history stepped a rejoining viewer's RSS by 12 MiB (the soak).
        # A cache answers in its insertion order (source_sn rising); `_pass` drops repeats.
        try:
            for s in cache_replies(self._session, self._key, below_sn=first_sn, timeout_s=self._timeout_s):
                src = _source(s)
                if src is None or src[0] != sid or src[1] >= first_sn:
                    continue
                with self._lock:  # per put: live puts meanwhile join the held list, delivered after
                    if self._last_sn.get(sid, -1) < src[1]:
                        self.recovered += 1
                    self._pass(sid, src[1], s)
        except zenoh.ZError:
            pass  # session closing: deliver what is held
        with self._lock:
            for s in self._held.pop(sid, []):
                src = _source(s)
                if src is not None:
                    self._pass(sid, src[1], s)
