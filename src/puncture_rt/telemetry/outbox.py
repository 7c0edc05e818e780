"""The events' outbox: a thread that puts each event reliably, so no caller ever waits on Zenoh.

Events (command outcomes, faults, transitions) must reach every subscriber: an operator
must learn the outcome of the ``stop`` that ended a run. Put with ``CongestionControl.DROP``,
an event meeting a full transmit queue (a loaded host whose Zenoh thread did not run for a
millisecond, a flood of refused commands, a reader that lags) is dropped, and when the run
ends right after, the publisher is gone before any heartbeat could let the subscriber recover
it from the cache (``tests/test_telemetry.py::test_last_event_survives_a_congested_link``).
So events are put with ``BLOCK``; but the callers (the I/O process's drain loop, a Zenoh
callback refusing a command) must never block on a slow subscriber. They hand the event to
:class:`EventOutbox`, whose own thread does the blocking put, in order; closing drains it
(bounded), so the last events leave before the session closes.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

#: Events waiting for the outbox thread; more are dropped and counted (a flood of refusals).
OUTBOX_CAPACITY = 10_000
#: Longest wait for the outbox to drain at close, s: above Zenoh's default
#: ``transport.link.tx.queue.congestion_control.block.wait_before_close`` (5 s), after which
#: Zenoh closes a link that does not drain and the put returns.
DRAIN_TIMEOUT_S = 6.0


class EventOutbox:
    """Put payloads in order on a thread of its own.

    Parameters
    ----------
    put
        Does one (blocking) put; returns whether it succeeded.
    capacity
        Payloads waiting at most; :meth:`send` refuses more (counted in :attr:`dropped`).
    name
        The thread's name.
    """

    def __init__(self, put: Callable[[bytes], bool], *, capacity: int = OUTBOX_CAPACITY,
                 name: str = "puncture-events") -> None:
        self._put = put
        self._capacity = max(1, int(capacity))
        self._cond = threading.Condition()
        self._queue: deque[bytes] = deque()
        self._busy = False  # a put is in progress (the payload has left the queue, not Zenoh yet)
        self._closing = False
        #: payloads refused because the outbox was full, or still waiting when close gave up
        self.dropped = 0
        #: puts that raised (the put callable should count its own failures and return False)
        self.failed = 0
        self._thread = threading.Thread(target=self._serve, name=name, daemon=True)
        self._thread.start()

    def send(self, payload: bytes) -> bool:
        """Queue one payload (never blocks); False if the outbox is full or closed (counted)."""
        with self._cond:
            if self._closing or len(self._queue) >= self._capacity:
                self.dropped += 1
                return False
            self._queue.append(payload)
            self._cond.notify_all()
        return True

    @property
    def pending(self) -> int:
        """Payloads not yet handed to Zenoh (waiting, or in a put)."""
        with self._cond:
            return len(self._queue) + (1 if self._busy else 0)

    def drain(self, timeout_s: float = DRAIN_TIMEOUT_S) -> bool:
        """Wait until every payload sent so far has been put; False after ``timeout_s`` s."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._queue or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def close(self, timeout_s: float = DRAIN_TIMEOUT_S) -> bool:
        """Drain (bounded), then stop the thread; False if payloads were left unsent (counted)."""
        drained = self.drain(timeout_s)
        with self._cond:
            self._closing = True
            self.dropped += len(self._queue)
            self._queue.clear()
            self._cond.notify_all()
        if drained:
            self._thread.join(timeout_s)
        return drained

    def _serve(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    self._cond.wait()
                if not self._queue:
                    return
                payload = self._queue.popleft()
                self._busy = True
            try:
                self._put(payload)
            except Exception:  # noqa: BLE001 - the thread must outlive a failed put
                self.failed += 1
            with self._cond:
                self._busy = False
                self._cond.notify_all()
