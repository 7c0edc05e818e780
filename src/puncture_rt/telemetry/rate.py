"""Message rates of a rig's topics, like ``ros2 topic hz``: ``puncture-rt hz``."""

from __future__ import annotations

import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from puncture_rt.telemetry.payloads import SampleBatch

#: Arrivals kept per topic for the rate and the interval statistics.
WINDOW = 1000


@dataclass(frozen=True)
class TopicRate:
    """Rate of one topic over the last :data:`WINDOW` arrivals.

    Attributes
    ----------
    topic
        ``samples``, ``status`` or ``event``.
    messages
        Messages received since the start.
    rate_hz
        Messages per second over the window (``None`` with fewer than two).
    min_interval_ms, max_interval_ms, std_interval_ms
        Arrival intervals over the window, ms.
    samples_hz
        For ``samples``: records per second over the window (the loop rate as seen remotely).
    lost
        For ``samples``: records missing from the seq sequence since the start.
    """

    topic: str
    messages: int
    rate_hz: float | None
    min_interval_ms: float | None
    max_interval_ms: float | None
    std_interval_ms: float | None
    samples_hz: float | None = None
    lost: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return dict(self.__dict__)

    def line(self) -> str:
        """One line: ``samples: 100.0 Hz (10000 samples/s)  min 8.1 ms max 12.0 ms std 0.9 ms  lost 0``."""
        if self.rate_hz is None:
            return f"{self.topic}: {self.messages} messages, too few for a rate"
        extra = f" ({self.samples_hz:.0f} samples/s, lost {self.lost})" if self.samples_hz is not None else ""
        return (f"{self.topic}: {self.rate_hz:.1f} Hz{extra}  interval min {self.min_interval_ms:.1f} ms  "
                f"max {self.max_interval_ms:.1f} ms  std {self.std_interval_ms:.1f} ms  (n={self.messages})")


class RateMeter:
    """Count arrivals per topic; hand it to ``TelemetrySubscriber(on_message=meter)``.

    Parameters
    ----------
    clock
        Monotonic clock, s (injectable for tests).
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._arrivals: dict[str, deque[tuple[float, int]]] = {}
        self._counts: dict[str, int] = {}
        self._next_seq: int | None = None
        self._lost = 0
        self._first: float | None = None

    @property
    def first_arrival(self) -> float | None:
        """When the first message of any topic arrived (the clock's s), or None before one."""
        return self._first

    def __call__(self, kind: str, _rig: str, payload: Any) -> None:
        now = self._clock()
        n = 1
        with self._lock:
            if self._first is None:
                self._first = now
            if kind == "samples" and isinstance(payload, SampleBatch):
                n = payload.count
                if self._next_seq is not None and payload.first_seq > self._next_seq:
                    self._lost += payload.first_seq - self._next_seq
                self._next_seq = payload.first_seq + payload.count
            self._arrivals.setdefault(kind, deque(maxlen=WINDOW)).append((now, n))
            self._counts[kind] = self._counts.get(kind, 0) + 1

    def rates(self) -> list[TopicRate]:
        """The current rate of every topic seen, in a fixed order."""
        out = []
        with self._lock:
            for topic in ("samples", "status", "event"):
                if topic not in self._arrivals:
                    continue
                arr = list(self._arrivals[topic])
                out.append(_rate(topic, self._counts[topic], arr, self._lost if topic == "samples" else 0))
        return out


def _rate(topic: str, count: int, arr: list[tuple[float, int]], lost: int) -> TopicRate:
    if len(arr) < 2:
        return TopicRate(topic, count, None, None, None, None, None, lost)
    times = [t for t, _ in arr]
    span = times[-1] - times[0]
    gaps = [(b - a) * 1e3 for a, b in zip(times, times[1:])]
    rate = (len(arr) - 1) / span if span > 0 else None
    samples = sum(n for _, n in arr[1:]) / span if topic == "samples" and span > 0 else None
    return TopicRate(topic, count, rate, min(gaps), max(gaps), statistics.pstdev(gaps), samples, lost)
