"""One Foxglove channel message per telemetry message: samples and events as the recordings' CDR.

Samples and events use the recordings' ROS 2 schemas (``puncture_rt/msg/Sample`` and
``puncture_rt/msg/Event``, CDR), so a layout reads live and recorded data alike; status
is JSON (``puncture_rt/Status``). Used by :mod:`puncture_rt.telemetry.foxglove_bridge`.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from typing import Any

from puncture_rt.core.errors import PunctureError
from puncture_rt.recording.schema import (EVENT_ROS2MSG, EVENT_SCHEMA_NAME, ROS2MSG, SCHEMA_NAME, encode_cdr,
                                          encode_event_cdr)
from puncture_rt.telemetry.payloads import SampleBatch, encode_json
from puncture_rt.telemetry.schemas import STATUS_SCHEMA

#: Input gaps remembered per run (each one a span of seqs the bridge never received).
_MAX_GAPS = 1024


class FoxgloveUnavailableError(PunctureError, ImportError):
    """The optional ``foxglove-sdk`` package is not installed."""

    exit_code = 3

    def __init__(self) -> None:
        super().__init__("foxglove-sdk is not installed: pip install 'puncture-rt[foxglove]'")


def foxglove_module() -> Any:
    """The ``foxglove`` package (foxglove-sdk), or :class:`FoxgloveUnavailableError`."""
    try:
        import foxglove
    except ImportError:
        raise FoxgloveUnavailableError() from None
    return foxglove


class FoxgloveForwarder:
    """Turns telemetry messages into Foxglove channel messages (one per sample).

    Samples and events use the recordings' ROS 2 schemas (``puncture_rt/msg/Sample`` and
    ``puncture_rt/msg/Event``, CDR), so a layout reads live and recorded data alike; status is
    JSON (``puncture_rt/Status``). Log times are wall-clock ns: each run's offset is fixed
    at its first sample, and a new run (a new publisher, or seq going back) gets a new
    offset that never lies before the last log time, and is announced with a ``run_start``
    event (detail: ``run``, ``rig``, ``source_zid``).

    Parameters
    ----------
    context
        A ``foxglove.Context`` (None: the SDK's global context).
    clock_ns
        Wall clock, ns (injectable for tests).
    """

    def __init__(self, context: Any | None = None, clock_ns: Any = time.time_ns) -> None:
        fg = foxglove_module()
        schema = fg.Schema(name=SCHEMA_NAME, encoding="ros2msg", data=ROS2MSG.encode())
        self.samples = fg.Channel("/puncture/sample", schema=schema, message_encoding="cdr", context=context)
        self.status = fg.Channel("/puncture/status", schema=json_schema(fg, STATUS_SCHEMA),
                                 message_encoding="json", context=context)
        ev_schema = fg.Schema(name=EVENT_SCHEMA_NAME, encoding="ros2msg", data=EVENT_ROS2MSG.encode())
        self.events = fg.Channel("/puncture/event", schema=ev_schema, message_encoding="cdr", context=context)
        self._clock_ns = clock_ns
        self._t_offset_ns: int | None = None
        self._last_log_ns = 0
        self._last_t_ns = 0
        self._last_seq = 0
        self._next_seq: int | None = None
        self._source: str | None = None
        self._lock = threading.Lock()
        self.sample_messages = 0
        self.other_messages = 0
        #: runs seen (a new publisher, or seq going back, starts one)
        self.runs = 0
        #: samples of the current runs the bridge never received (seq gaps in its input)
        self.upstream_lost = 0
        self._gaps: deque[tuple[int, int]] = deque(maxlen=_MAX_GAPS)  # missing [start, end) of this run
        self._gaps_lock = threading.Lock()

    def __call__(self, kind: str, rig: str, payload: SampleBatch | dict[str, Any], source: str | None = None) -> None:
        """Telemetry callback (runs on a Zenoh thread); ``source`` is the publisher's Zenoh id, if known."""
        with self._lock:
            if isinstance(payload, SampleBatch):
                self._samples(rig, payload, source)
            elif kind == "status":
                self.status.log(encode_json({"rig": rig, **payload}), log_time=self._now_log())
                self.other_messages += 1
            else:
                self._event(rig, payload)

    def _samples(self, rig: str, batch: SampleBatch, source: str | None) -> None:
        recs = batch.records
        if not len(recs):
            return
        t = recs["t_ns"]
        new_run = (self._t_offset_ns is None or (source is not None and source != self._source)
                   or (self._next_seq is not None and batch.first_seq < self._next_seq))
        if new_run:
            # wall-clock dates, and never before what a client has already been sent
            self._t_offset_ns = max(self._clock_ns() - int(t[-1]), self._last_log_ns + 1 - int(t[0]))
            self._source = source
            self.runs += 1
            with self._gaps_lock:
                self._gaps.clear()
            self._log_event(int(t[0]), batch.first_seq, "run_start",
                            {"run": self.runs, "rig": rig, "source_zid": source})
        elif self._next_seq is not None and batch.first_seq > self._next_seq:
            with self._gaps_lock:
                self._gaps.append((self._next_seq, batch.first_seq))
            self.upstream_lost += batch.first_seq - self._next_seq
        off = self._t_offset_ns or 0
        log = self.samples.log
        for msg, tt in zip(encode_cdr(recs, list(batch.phase_names)), t.tolist(), strict=True):
            log(msg, log_time=off + tt)
        self._last_log_ns = max(self._last_log_ns, off + int(t[-1]))
        self._last_t_ns = int(t[-1])
        self._last_seq = batch.first_seq + batch.count - 1
        self._next_seq = batch.first_seq + batch.count
        self.sample_messages += len(recs)

    def _event(self, rig: str, event: dict[str, Any]) -> None:
        t_ns = event.get("t_ns")
        seq = event.get("seq")
        detail = {k: v for k, v in event.items()
                  if k not in ("kind", "t_ns", "seq", "detail", "rig", "wall_time_s", "event_seq")}
        if isinstance(event.get("detail"), dict):
            detail.update(event["detail"])
        detail.update({"rig": rig, "event_seq": event.get("event_seq"), "wall_time_s": event.get("wall_time_s")})
        self._log_event(int(t_ns) if isinstance(t_ns, int) else self._last_t_ns,
                        int(seq) if isinstance(seq, int) else self._last_seq, str(event.get("kind")), detail)

    def _log_event(self, t_ns: int, seq: int, kind: str, detail: dict[str, Any]) -> None:
        detail_json = json.dumps(detail, default=str, separators=(",", ":"))
        log_time = (self._t_offset_ns + t_ns) if self._t_offset_ns is not None else self._now_log()
        self.events.log(encode_event_cdr(t_ns, seq, kind, detail_json), log_time=max(log_time, 0))
        self.other_messages += 1

    def missing_between(self, last_seq: int, seq: int) -> int:
        """How many seqs strictly between ``last_seq`` and ``seq`` this run never received (any thread)."""
        with self._gaps_lock:
            return sum(max(0, min(b, seq) - max(a, last_seq + 1)) for a, b in self._gaps)

    def _now_log(self) -> int:
        if self._t_offset_ns is None:
            return self._clock_ns()
        return self._t_offset_ns + self._last_t_ns


def json_schema(fg: Any, schema: dict[str, Any]) -> Any:
    """A ``foxglove.Schema`` of a JSON Schema (named by its title)."""
    return fg.Schema(name=str(schema["title"]), encoding="jsonschema", data=json.dumps(schema).encode())
