"""Subscribe to a rig's telemetry: track seq gaps, latest status, recent events and samples.

Used by ``monitor``, ``echo``, ``hz``, the Foxglove bridge and tests. The three topics are
zenoh-ext advanced subscribers (:mod:`puncture_rt.telemetry.history`): a subscriber opened
before the rig, or within the rig's history window after it started, gets every batch
from seq 0 and every event; whatever it still misses is counted: ``lost`` (seq gaps, and
the samples before the first one received, ``missed_start``) and ``zenoh_missed`` (puts
Zenoh reported it could not recover). Zenoh calls the handlers on its own threads; every
public accessor takes the lock, so the object can be read from any thread.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from puncture_rt.telemetry.history import SAMPLE_HISTORY_AT_ONCE, MissCounter, declare_history_subscriber
from puncture_rt.telemetry.keys import ANY_RIG, RigKeys, split_key
from puncture_rt.telemetry.payloads import PayloadError, SampleBatch, decode_json, decode_samples

#: (kind, rig, decoded payload) handed to ``on_message``; kind is samples|status|event.
MessageCallback = Callable[[str, str, Any], None]


@dataclass
class Gap:
    """Samples a subscriber never saw: seqs ``expected .. got-1``."""

    expected: int
    got: int

    @property
    def lost(self) -> int:
        """Number of missing samples."""
        return self.got - self.expected


@dataclass
class _State:
    rig: str | None = None
    next_seq: int | None = None
    samples: int = 0
    batches: int = 0
    gaps: list[Gap] = field(default_factory=list)
    lost: int = 0
    restarts: int = 0
    missed_start: int = 0
    source_zid: str | None = None
    decode_errors: int = 0
    status: dict[str, Any] | None = None
    status_count: int = 0
    events_count: int = 0
    phase_names: tuple[str, ...] = ()
    last_rx: float | None = None


class TelemetrySubscriber:
    """Follow one rig (or the first rig seen when ``rig_name`` is ``None``).

    Parameters
    ----------
    session
        Open Zenoh session (owned by the caller).
    rig_name
        Rig to follow; ``None`` subscribes to every rig and locks onto the first that publishes.
    keep_samples
        Keep this many most recent records (for a trace); 0 keeps none.
    keep_events
        Keep this many most recent events.
    collect
        Keep every decoded batch (tests, ``--json``); memory grows without bound.
    on_message
        Called as ``on_message(kind, rig, payload)`` for each message, on a Zenoh thread;
        ``payload`` is a :class:`SampleBatch` for ``"samples"`` and a dict otherwise.
    history
        Advanced subscribers (history from the rig's cache, recovery, miss detection); false:
        plain live subscribers (``hz``, where a history burst would distort the rate).
    """

    def __init__(
        self,
        session: zenoh.Session,
        rig_name: str | None = None,
        *,
        keep_samples: int = 0,
        keep_events: int = 50,
        collect: bool = False,
        on_message: MessageCallback | None = None,
        history: bool = True,
    ) -> None:
        self._session = session
        self._want = rig_name
        keys = RigKeys(rig_name or ANY_RIG)
        self._cond = threading.Condition()
        self._st = _State()
        self._trace: deque[np.ndarray] = deque()
        self._trace_n = 0
        self._keep_samples = keep_samples
        self._events: deque[dict[str, Any]] = deque(maxlen=max(1, keep_events))
        self._collect = collect
        self._batches: list[SampleBatch] = []
        self._on_message = on_message
        self._misses = MissCounter()
        # One subscriber per topic: access control rules grant these keys one by one.
        topics = ((keys.samples, self._on_samples), (keys.status, self._on_status), (keys.events, self._on_event))
        self._subs: list[Any] = [
            declare_history_subscriber(session, key, cb, on_miss=self._misses,
                                       history_max=SAMPLE_HISTORY_AT_ONCE if key == keys.samples else None)
            if history else session.declare_subscriber(key, cb)
            for key, cb in topics
        ]

    # --------------------------------------------------------------------------- handlers
    def _accept(self, sample: zenoh.Sample) -> str | None:
        parts = split_key(str(sample.key_expr))
        if parts is None:
            return None
        rig = parts[0]
        if self._st.rig is None:
            self._st.rig = rig
        if rig != self._st.rig:
            return None
        info = sample.source_info
        if info is not None and info.source_id is not None:
            self._st.source_zid = str(info.source_id.zid)
        return rig

    def _on_samples(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            batch = decode_samples(sample.payload.to_bytes(), key=key)
        except PayloadError:
            with self._cond:
                self._st.decode_errors += 1
            return
        with self._cond:
            rig = self._accept(sample)
            if rig is None:
                return
            st = self._st
            if st.next_seq is not None and batch.first_seq != st.next_seq:
                if batch.first_seq > st.next_seq:
                    gap = Gap(st.next_seq, batch.first_seq)
                    st.gaps.append(gap)
                    st.lost += gap.lost
                else:
                    st.restarts += 1  # publisher restarted or a replay looped
            elif st.next_seq is None and batch.first_seq > 0:
                st.missed_start = batch.first_seq  # joined late, past the history: never seen
                st.lost += batch.first_seq
            st.next_seq = batch.first_seq + batch.count
            st.samples += batch.count
            st.batches += 1
            st.phase_names = batch.phase_names
            st.last_rx = time.monotonic()
            if self._keep_samples:
                self._trace.append(batch.records)
                self._trace_n += batch.count
                while self._trace and self._trace_n - self._trace[0].shape[0] >= self._keep_samples:
                    self._trace_n -= self._trace.popleft().shape[0]
            if self._collect:
                self._batches.append(batch)
            self._cond.notify_all()
        if self._on_message is not None:
            self._on_message("samples", rig, batch)

    def _on_json(self, sample: zenoh.Sample) -> tuple[str, dict[str, Any]] | None:
        try:
            msg = decode_json(sample.payload.to_bytes(), key=str(sample.key_expr))
        except PayloadError:
            with self._cond:
                self._st.decode_errors += 1
            return None
        with self._cond:
            rig = self._accept(sample)
        return None if rig is None else (rig, msg)

    def _on_status(self, sample: zenoh.Sample) -> None:
        got = self._on_json(sample)
        if got is None:
            return
        with self._cond:
            self._st.status = got[1]
            self._st.status_count += 1
            self._st.last_rx = time.monotonic()
            self._cond.notify_all()
        if self._on_message is not None:
            self._on_message("status", got[0], got[1])

    def _on_event(self, sample: zenoh.Sample) -> None:
        got = self._on_json(sample)
        if got is None:
            return
        with self._cond:
            self._events.append(got[1])
            self._st.events_count += 1
            self._st.last_rx = time.monotonic()
            self._cond.notify_all()
        if self._on_message is not None:
            self._on_message("event", got[0], got[1])

    # --------------------------------------------------------------------------- accessors
    @property
    def rig(self) -> str | None:
        """The rig being followed (``None``: no rig seen yet)."""
        with self._cond:
            return self._st.rig

    def wait_for(self, predicate: Callable[["TelemetrySubscriber"], bool], timeout: float) -> bool:
        """Block until ``predicate(self)`` holds or ``timeout`` seconds pass; return whether it held."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not predicate(self):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    @property
    def samples_received(self) -> int:
        """Samples received so far."""
        with self._cond:
            return self._st.samples

    @property
    def status(self) -> dict[str, Any] | None:
        """Latest status message."""
        with self._cond:
            return self._st.status

    @property
    def gaps(self) -> list[Gap]:
        """Every seq gap seen."""
        with self._cond:
            return list(self._st.gaps)

    def events(self) -> list[dict[str, Any]]:
        """The most recent events, oldest first."""
        with self._cond:
            return list(self._events)

    def batches(self) -> list[SampleBatch]:
        """Every batch received (only with ``collect=True``)."""
        with self._cond:
            return list(self._batches)

    def records(self) -> np.ndarray:
        """All collected records concatenated (``collect=True``)."""
        with self._cond:
            parts = [b.records for b in self._batches]
        if not parts:
            from puncture_rt.core.sample import SAMPLE_DTYPE

            return np.empty(0, dtype=SAMPLE_DTYPE)
        return np.concatenate(parts)

    def trace(self) -> np.ndarray | None:
        """The last ``keep_samples`` records, or ``None`` if none yet."""
        with self._cond:
            parts = list(self._trace)
        if not parts:
            return None
        return np.concatenate(parts)[-self._keep_samples:]

    def snapshot(self) -> dict[str, Any]:
        """JSON-ready summary: rig, counts, gaps, restarts, seconds since the last message."""
        with self._cond:
            st = self._st
            age = None if st.last_rx is None else time.monotonic() - st.last_rx
            return {
                "rig": st.rig,
                "samples": st.samples,
                "batches": st.batches,
                "next_seq": st.next_seq,
                "gaps": len(st.gaps),
                "lost": st.lost,
                "last_gap": None if not st.gaps else {"expected": st.gaps[-1].expected, "got": st.gaps[-1].got},
                "restarts": st.restarts,
                "missed_start": st.missed_start,
                "zenoh_missed": self._misses.missed,
                "source_zid": st.source_zid,
                "decode_errors": st.decode_errors,
                "status_count": st.status_count,
                "events_count": st.events_count,
                "phase_names": list(st.phase_names),
                "age_s": age,
            }

    def query_info(self, timeout: float = 2.0) -> dict[str, Any] | None:
        """Ask the followed rig's ``info`` queryable; ``None`` if nobody answers in time."""
        return query_info(self._session, self.rig or self._want or ANY_RIG, timeout=timeout)

    def close(self) -> None:
        """Undeclare the subscribers (the session stays open)."""
        for sub in self._subs:
            try:
                sub.undeclare()
            except zenoh.ZError:
                pass  # session already closed
        self._subs = []

    def __enter__(self) -> "TelemetrySubscriber":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def query_info(session: zenoh.Session, rig_name: str, *, timeout: float = 2.0) -> dict[str, Any] | None:
    """Get ``puncture/<rig>/info``; the first valid reply, or ``None``.

    Parameters
    ----------
    session
        Open Zenoh session.
    rig_name
        Rig name or ``"*"``.
    timeout
        Seconds to wait for a reply.
    """
    key = RigKeys(rig_name).info
    for reply in session.get(key, timeout=timeout):
        ok = reply.ok
        if ok is None:
            continue
        try:
            return decode_json(ok.payload.to_bytes(), key=str(ok.key_expr))
        except PayloadError:
            continue
    return None
