"""The I/O process's Zenoh publisher: batched samples, status, events, info queryable.

Runs in the I/O process, never in the loop. Samples and status use ``CongestionControl.DROP``:
when a subscriber is slow or gone, Zenoh drops the message instead of blocking the caller, so
the I/O process keeps draining the ring (the subscriber sees the loss as a seq gap). Events
(command outcomes, faults, transitions) must not be lost: they use ``BLOCK``, put by an
:class:`~puncture_rt.telemetry.outbox.EventOutbox` thread so that no caller waits, and
:meth:`TelemetryPublisher.close` drains it before anything is undeclared.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh
from zenoh import ext

from puncture_rt.core.errors import PunctureError
from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.telemetry.history import (EVENT_HISTORY, HEARTBEAT_S, declare_history_publisher,
                                           sample_history_batches)
from puncture_rt.telemetry.outbox import EventOutbox
from puncture_rt.telemetry.registry import register, unregister
from puncture_rt.telemetry.keys import RigKeys
from puncture_rt.telemetry.payloads import (JSON_ENCODING, SAMPLES_ENCODING, encode_json, encode_samples,
                                            flatten_event)

#: How long a closing publisher keeps its caches up for late recoveries, s (two heartbeats).
CLOSE_LINGER_S = 2 * HEARTBEAT_S
#: Upper bound on records in one batch (~0.5 MB), whatever batch_ms says.
MAX_BATCH_RECORDS = 4096


class TelemetryPublisher:
    """Publish one rig's telemetry on ``puncture/<rig>/...``.

    Parameters
    ----------
    session
        Open Zenoh session (owned by the caller).
    rig_name
        Rig name used in the keys.
    batch_ms
        Sample batch period: buffered records go out once the oldest has waited this long.
    max_batch
        Largest batch, records.
    clock
        Monotonic clock in seconds (injectable for tests).
    endpoints
        The endpoints the session listens on (from ``open_service``): given in the info
        reply, and loopback ones are put in the local rig registry
        (:mod:`~puncture_rt.telemetry.registry`) so that local clients find and verify this rig.

    Notes
    -----
    Call :meth:`publish_samples` with every block drained from the ring and :meth:`poll`
    when there is nothing new, so a partial batch still leaves on time. The sample
    methods (:meth:`publish_samples`, :meth:`poll`, :meth:`flush`) belong to one thread;
    :meth:`publish_status`, :meth:`publish_event` and :meth:`set_info` may be called from
    any thread (e.g. a :class:`~puncture_rt.telemetry.commands.CommandListener` callback).
    """

    def __init__(
        self,
        session: zenoh.Session,
        rig_name: str,
        *,
        batch_ms: float = 10.0,
        max_batch: int = MAX_BATCH_RECORDS,
        clock: Callable[[], float] = time.monotonic,
        endpoints: list[str] | None = None,
    ) -> None:
        self.keys = RigKeys(rig_name)
        self.endpoints = list(endpoints or [])
        self._session = session
        self._batch_s = batch_ms / 1000.0
        self._max_batch = max(1, int(max_batch))
        self._clock = clock
        drop = zenoh.CongestionControl.DROP
        # zenoh-ext advanced publishers: a late subscriber gets the last SAMPLE_HISTORY_S of
        # batches, every event and the last status from these caches (docs/telemetry.md, History)
        self._samples = declare_history_publisher(
            session, self.keys.samples, history=sample_history_batches(batch_ms), encoding=SAMPLES_ENCODING,
            congestion_control=drop, priority=zenoh.Priority.DATA,
        )
        self._status = declare_history_publisher(
            session, self.keys.status, history=1, encoding=JSON_ENCODING, congestion_control=drop,
            priority=zenoh.Priority.DATA_HIGH,
        )
        # events BLOCK (never dropped on a full queue), from the outbox's thread: see telemetry/outbox.py
        self._events = declare_history_publisher(
            session, self.keys.events, history=EVENT_HISTORY, encoding=JSON_ENCODING,
            congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.INTERACTIVE_HIGH,
        )
        # an AdvancedPublisher has no matching status: a plain publisher that never puts gives it
        self._match = session.declare_publisher(self.keys.samples)
        # `puncture-rt rigs` lists these tokens; it disappears when the session closes or dies
        self._token: Any = session.liveliness().declare_token(self.keys.alive)
        self.zid = str(session.info.zid())
        self._last_status: dict[str, Any] | None = None
        self._registered: Path | None = None
        self.registry_error: str | None = None
        if self.endpoints and all(e.startswith("tcp/127.0.0.1:") for e in self.endpoints):
            try:
                self._registered = register(rig_name, zid=self.zid, endpoints=self.endpoints)
            except (PunctureError, OSError) as exc:  # local clients will not find it; say so in the report
                self.registry_error = str(exc)
        self._pending: list[np.ndarray] = []
        self._pending_n = 0
        self._pending_since = 0.0
        self._phase_names: tuple[str, ...] = ()
        self._event_seq = 0
        self._info_lock = threading.Lock()
        # puts may come from several threads (events from CommandListener on Zenoh's threads);
        # zenoh-python raises "Already borrowed" if undeclare races a put, so serialize them.
        self._put_lock = threading.Lock()
        # the events publisher has its own lock: a blocking event put must not hold up samples
        self._event_lock = threading.Lock()
        self._seq_lock = threading.Lock()  # event_seq and the outbox order agree
        self._info: dict[str, Any] | None = None
        self._queryable: zenoh.Queryable[None] | None = None
        self.stats: dict[str, int] = {
            "batches": 0, "samples": 0, "status": 0, "events": 0, "put_errors": 0, "info_queries": 0,
            "events_dropped": 0,
        }
        self._outbox = EventOutbox(self._put_event)

    # ----------------------------------------------------------------------------- samples
    def publish_samples(self, records: np.ndarray, phase_names: list[str] | tuple[str, ...]) -> int:
        """Buffer a block of records; send the batch when it is due.

        Parameters
        ----------
        records
            SAMPLE_DTYPE array (any length, may contain seq gaps: batches split at gaps).
        phase_names
            Names indexed by ``records["phase"]``; a change flushes the buffer first.

        Returns
        -------
        int
            Number of batches sent by this call.
        """
        if records.dtype != SAMPLE_DTYPE:
            raise TypeError(f"records have dtype {records.dtype}, expected SAMPLE_DTYPE")
        sent = 0
        names = tuple(phase_names)
        if names != self._phase_names:
            sent += self.flush()
            self._phase_names = names
        if records.shape[0] == 0:
            return sent + self.poll()
        if not self._pending:
            self._pending_since = self._clock()
        self._pending.append(np.array(records, copy=True))
        self._pending_n += int(records.shape[0])
        return sent + self.poll()

    def poll(self) -> int:
        """Send the buffered batch if its oldest record has waited ``batch_ms`` (or it is full).

        Returns
        -------
        int
            Number of batches sent.
        """
        if self._pending and (
            self._pending_n >= self._max_batch or self._clock() - self._pending_since >= self._batch_s
        ):
            return self.flush()
        return 0

    def flush(self) -> int:
        """Send everything buffered now, split into contiguous batches.

        Returns
        -------
        int
            Number of batches sent.
        """
        if not self._pending:
            return 0
        block = self._pending[0] if len(self._pending) == 1 else np.concatenate(self._pending)
        self._pending.clear()
        self._pending_n = 0
        sent = 0
        for run in _contiguous_runs(block, self._max_batch):
            if self._put(self._samples, encode_samples(run, self._phase_names)):
                sent += 1
                self.stats["samples"] += int(run.shape[0])
        self.stats["batches"] += sent
        return sent

    # ----------------------------------------------------------------------------- JSON
    def publish_status(self, status: dict[str, Any]) -> None:
        """Publish a status dict (see docs/telemetry.md); adds ``rig`` and ``wall_time_s``."""
        msg = {"rig": self.keys.rig, "wall_time_s": time.time(), **status}
        with self._info_lock:
            self._last_status = msg
        if self._put(self._status, encode_json(msg)):
            self.stats["status"] += 1

    def publish_event(self, event: dict[str, Any]) -> None:
        """Publish an event dict; adds ``rig``, ``wall_time_s`` and a per-publisher ``event_seq``.

        A recorded-style event (``kind``, ``t_ns``, ``seq``, ``detail``) is flattened
        (:func:`~puncture_rt.telemetry.payloads.flatten_event`). Never blocks: the event is
        queued for the outbox thread, which puts it with ``BLOCK``; only a full outbox
        (:data:`~puncture_rt.telemetry.outbox.OUTBOX_CAPACITY` waiting) drops it, counted in
        ``stats["events_dropped"]``.
        """
        flat = flatten_event(event)
        with self._seq_lock:
            self._event_seq += 1
            msg = {"rig": self.keys.rig, "wall_time_s": time.time(), "event_seq": self._event_seq, **flat}
            if not self._outbox.send(encode_json(msg)):
                self.stats["events_dropped"] = self._outbox.dropped

    def _put_event(self, payload: bytes) -> bool:
        """The outbox's put (its thread): blocking, ordered."""
        try:
            with self._event_lock:
                self._events.put(payload)
        except zenoh.ZError:
            self.stats["put_errors"] += 1
            return False
        self.stats["events"] += 1
        return True

    def set_info(self, info: dict[str, Any]) -> None:
        """Set (or replace) what the ``puncture/<rig>/info`` queryable answers.

        The first call declares the queryable. The reply adds ``zid`` (this session's Zenoh id,
        the ``source_id`` of every sample the rig publishes) and ``status`` (the last status).
        """
        with self._info_lock:
            self._info = {"rig": self.keys.rig, "zid": self.zid, "endpoints": self.endpoints, **info}
        if self._queryable is None:
            self._queryable = self._session.declare_queryable(self.keys.info, self._on_query, complete=True)

    def _on_query(self, query: zenoh.Query) -> None:
        with self._info_lock:
            info = self._info
            status = self._last_status
        self.stats["info_queries"] += 1
        if info is not None:
            query.reply(self.keys.info, encode_json({**info, "status": status}), encoding=zenoh.Encoding(JSON_ENCODING))

    def has_subscribers(self) -> bool:
        """Whether any subscriber currently matches the samples key (Zenoh matching status)."""
        try:
            return is_matching(self._match)
        except zenoh.ZError:
            return False

    # ----------------------------------------------------------------------------- lifetime
    def close(self, linger_s: float = CLOSE_LINGER_S) -> None:
        """Flush pending samples and events, keep the caches up ``linger_s`` s if anyone listens, undeclare everything.

        Every event published so far is put first (the outbox drains, bounded by
        :data:`~puncture_rt.telemetry.outbox.DRAIN_TIMEOUT_S`; what it could not put is counted
        in ``stats["events_dropped"]``): the outcome of the stop that ended the run must
        leave before the session closes. The linger lets a subscriber that missed the last
        sample batches learn of them from the next miss-detection heartbeat and fetch them
        from the cache; closing at once would lose the tail of a run without a trace. The
        session stays open.
        """
        self.flush()
        drained = self._outbox.close()
        self.stats["events_dropped"] = self._outbox.dropped
        if linger_s > 0 and self.has_subscribers():
            time.sleep(linger_s)
        for ent in (self._samples, self._status, self._match, self._queryable, self._token):
            if ent is not None:
                try:
                    with self._put_lock:
                        ent.undeclare()
                except zenoh.ZError:
                    pass  # session already closed
        # a put still blocked (the drain timed out) holds the lock: leave that one to session.close
        if self._event_lock.acquire(timeout=0 if not drained else -1):
            try:
                self._events.undeclare()
            except zenoh.ZError:
                pass  # session already closed
            finally:
                self._event_lock.release()
        self._queryable = None
        if self._registered is not None:
            unregister(self._registered)
            self._registered = None

    def __enter__(self) -> "TelemetryPublisher":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _put(self, publisher: ext.AdvancedPublisher, payload: bytes) -> bool:
        try:
            with self._put_lock:
                publisher.put(payload)
        except zenoh.ZError:
            self.stats["put_errors"] += 1
            return False
        return True


def _contiguous_runs(block: np.ndarray, max_len: int) -> list[np.ndarray]:
    """Split a record block where ``seq`` does not step by one, and into pieces of ``max_len``."""
    seq = block["seq"].astype(np.int64, copy=False)
    breaks = np.flatnonzero(np.diff(seq) != 1) + 1
    runs = []
    for part in np.split(block, breaks):
        for i in range(0, part.shape[0], max_len):
            runs.append(part[i:i + max_len])
    return runs


def software_info() -> dict[str, Any]:
    """``{"software", "version", "python", "zenoh"}`` for the info queryable."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    from puncture_rt import __version__

    try:
        zv = version("eclipse-zenoh")
    except PackageNotFoundError:
        zv = "unknown"
    return {"software": "puncture-rt", "version": __version__, "python": platform.python_version(), "zenoh": zv}


def is_matching(publisher: zenoh.Publisher) -> bool:
    """Whether a Zenoh publisher has a matching subscriber.

    zenoh-python 1.10's stub says ``matching_status`` is a bool, but at run time it is a
    ``MatchingStatus`` object (always truthy) whose ``.matching`` holds the answer.
    """
    status: Any = publisher.matching_status
    return bool(getattr(status, "matching", status))
