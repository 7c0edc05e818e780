"""Serve live Zenoh telemetry to the Foxglove app over its WebSocket protocol.

Each received sample becomes one message on ``/puncture/sample``: the same
``puncture_rt/msg/Sample`` ROS 2 schema and CDR bytes as in the MCAP recording, so a
Foxglove layout made for recordings (``docs/foxglove-layout.json``) works live, and its
Plot panel draws ``/puncture/sample.f_un`` against ``.f_ref_un`` and ``.x_um`` against
``.x_ref_um``. Status and events are forwarded as JSON on ``/puncture/status`` and
``/puncture/event``, under the JSON Schemas ``puncture_rt/Status`` and
``puncture_rt/Event`` of :mod:`puncture_rt.telemetry.schemas`.

Clients offering either subprotocol name, ``foxglove.sdk.v1`` (current Foxglove app,
foxglove-sdk) or ``foxglove.websocket.v1`` (``@foxglove/ws-protocol`` 0.8, Lichtblick,
older Foxglove Studio), are served: see :mod:`puncture_rt.telemetry.foxglove_relay`.

``foxglove-sdk`` is an optional extra (``pip install 'puncture-rt[foxglove]'``).
"""

from __future__ import annotations

import errno
import json
import os
import threading
import time
from pathlib import Path
from typing import Any

from puncture_rt.core.errors import PunctureError
from puncture_rt.recording.schema import (EVENT_ROS2MSG, EVENT_SCHEMA_NAME, ROS2MSG, SCHEMA_NAME, encode_cdr,
                                          encode_event_cdr)
from puncture_rt.telemetry.payloads import SampleBatch, encode_json
from puncture_rt.telemetry.schemas import EVENT_SCHEMA, STATUS_SCHEMA


class FoxgloveUnavailableError(PunctureError, ImportError):
    """The optional ``foxglove-sdk`` package is not installed."""

    exit_code = 3

    def __init__(self) -> None:
        super().__init__("foxglove-sdk is not installed: pip install 'puncture-rt[foxglove]'")


class BridgeListenError(PunctureError, OSError):
    """The bridge cannot listen where it was asked to (port in use, address not local, ...).

    Parameters
    ----------
    host, port
        The requested address.
    reason
        What the OS said.
    """

    exit_code = 2

    def __init__(self, *, host: str, port: int, reason: str) -> None:
        self.host, self.port, self.reason = host, port, reason
        super().__init__(f"cannot serve Foxglove on ws://{host}:{port}: {reason}")


def _foxglove() -> Any:
    try:
        import foxglove
    except ImportError:
        raise FoxgloveUnavailableError() from None
    return foxglove


#: Messages each Foxglove client may have queued, per second of the loop rate (see backlog_size).
BACKLOG_S = 5.0
#: Loop rate assumed for the backlog when the rig has not said its own, Hz.
DEFAULT_RATE_HZ = 10_000.0


def backlog_size(rate_hz: float | None, backlog_s: float = BACKLOG_S) -> int:
    """Per-client message backlog for the SDK server: ``backlog_s`` of samples at ``rate_hz``.

    foxglove-sdk's default (1024 messages, 0.1 s at 10 kHz) dropped ~10 % of the samples
    for an official client on this host. Status and events add ~1 %; a margin covers them.
    """
    rate = rate_hz if rate_hz and rate_hz > 0 else DEFAULT_RATE_HZ
    return int(rate * backlog_s * 1.05) + 1024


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
        fg = _foxglove()
        schema = fg.Schema(name=SCHEMA_NAME, encoding="ros2msg", data=ROS2MSG.encode())
        self.samples = fg.Channel("/puncture/sample", schema=schema, message_encoding="cdr", context=context)
        self.status = fg.Channel("/puncture/status", schema=_json_schema(fg, STATUS_SCHEMA),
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
            self._log_event(int(t[0]), batch.first_seq, "run_start",
                            {"run": self.runs, "rig": rig, "source_zid": source})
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


    def _now_log(self) -> int:
        if self._t_offset_ns is None:
            return self._clock_ns()
        return self._t_offset_ns + self._last_t_ns


def _json_schema(fg: Any, schema: dict[str, Any]) -> Any:
    return fg.Schema(name=str(schema["title"]), encoding="jsonschema", data=json.dumps(schema).encode())


def run_foxglove_bridge(
    *,
    rig_name: str | None,
    zenoh_config: str | Path | None,
    host: str = "127.0.0.1",
    port: int = 8765,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    mcap_out: str | Path | None = None,
    zenoh_overrides: dict[str, Any] | None = None,
    on_ready: Any | None = None,
    on_rig: Any | None = None,
    on_wait: Any | None = None,
    on_drops: Any | None = None,
) -> dict[str, Any]:
    """Start the Foxglove WebSocket server and forward telemetry until stopped.

    Parameters
    ----------
    rig_name
        Rig to follow (None: the first one seen).
    zenoh_config
        Zenoh JSON5 config file (None: a default peer session).
    host, port
        Where the Foxglove WebSocket server listens (port 0: any free port).
    duration_s
        Stop after this long, s (None: until ``stop`` is set or Ctrl-C).
    stop
        Set to stop the bridge.
    mcap_out
        Also record what Foxglove is sent to this MCAP file (the SDK's own writer).
    zenoh_overrides
        Zenoh config overrides (``{"dotted/key": value}``), e.g. for a loopback test.
    on_ready
        Called with ``{"host", "port", "backlog", "channels"}`` once clients can connect.
    on_rig
        Called once with ``{"rig", "rate_hz"}`` when the first message of a rig arrives.
    on_wait
        Called if the local default session has to wait for a rig to appear.
    on_drops
        Called with ``{"client", "dropped"}`` when the samples the SDK dropped for a client
        (its queue full: seq gaps in what it was sent) grow.

    Returns
    -------
    dict
        Counts of forwarded messages, the server address and the client connections
        (``connections``, ``legacy_connections``: those offering ``foxglove.websocket.v1``).

    Raises
    ------
    BridgeListenError
        The address cannot be listened on (e.g. the port is in use).
    """
    fg = _foxglove()
    from puncture_rt.telemetry.session import open_session
    from puncture_rt.telemetry.subscriber import TelemetrySubscriber

    from puncture_rt.telemetry.foxglove_relay import SubprotocolRelay

    stop = stop or threading.Event()
    # first: a bad config binds no port
    session = open_session(zenoh_config, overrides=zenoh_overrides, rig=rig_name, wait_s=duration_s,
                           on_wait=on_wait)
    try:  # then the public port: a busy port is a one-line error before anything starts
        relay = SubprotocolRelay(host, port)
    except OSError as exc:
        session.close()
        reason = os.strerror(exc.errno) if exc.errno else str(exc)
        if exc.errno == errno.EADDRINUSE:
            reason += " (another Foxglove bridge or server listens there; choose another port)"
        raise BridgeListenError(host=host, port=port, reason=reason) from None
    ctx = fg.Context()
    fwd = FoxgloveForwarder(context=ctx)
    writer = None
    server = None
    backlog = 0
    try:
        if mcap_out is not None:
            writer = fg.open_mcap(str(mcap_out), allow_overwrite=True, context=ctx)
        rate_hz = _rig_rate_hz(session, rig_name)
        backlog = backlog_size(rate_hz)
        server = fg.start_server(name="puncture-rt", host="127.0.0.1", port=0, context=ctx,
                                 message_backlog_size=backlog)
        relay.start(int(server.port))
        t_end = None if duration_s is None else time.monotonic() + duration_s
        found = threading.Event()

        def forward(kind: str, rig: str, payload: Any) -> None:
            if not found.is_set():
                found.set()
                if on_rig is not None:
                    on_rig({"rig": rig, "rate_hz": rate_hz})
            fwd(kind, rig, payload)

        with TelemetrySubscriber(session, rig_name, on_message=forward):
            if on_ready is not None:
                on_ready({"host": host, "port": relay.port, "backlog": backlog,
                          "channels": ["/puncture/sample", "/puncture/status", "/puncture/event"]})
            reported: dict[int, int] = {}
            while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
                stop.wait(0.1)
                _report_drops(relay, reported, on_drops)
    finally:
        relay.stop()
        if server is not None:
            server.stop()
        session.close()
        if writer is not None:
            writer.close()
    return {"host": host, "port": relay.port, "sample_messages": fwd.sample_messages,
            "other_messages": fwd.other_messages, "runs": fwd.runs, "backlog": backlog,
            "clients": [c.as_dict() for c in relay.clients], "connections": relay.connections,
            "legacy_connections": relay.legacy_connections}


def _rig_rate_hz(session: Any, rig_name: str | None) -> float | None:
    """The followed rig's loop rate from its info reply (``None``: no rig answered)."""
    from puncture_rt.telemetry.subscriber import query_info

    info = query_info(session, rig_name or "*", timeout=1.0) or {}
    status = info.get("status") if isinstance(info.get("status"), dict) else None
    rate = ((status or {}).get("loop") or {}).get("rate_hz")
    if isinstance(rate, int | float) and rate > 0:
        return float(rate)
    gains = ((info.get("config") or {}).get("run") or {}).get("gains") or {}
    dt = gains.get("dt_s") if isinstance(gains, dict) else None
    return 1.0 / dt if isinstance(dt, int | float) and dt > 0 else None


def _report_drops(relay: Any, reported: dict[int, int], on_drops: Any | None) -> None:
    """Tell ``on_drops`` about each client whose dropped-sample count grew since the last call."""
    if on_drops is None:
        return
    for c in list(relay.clients):
        if c.dropped > reported.get(c.client_id, 0):
            reported[c.client_id] = c.dropped
            on_drops({"client": c.client_id, "dropped": c.dropped})
