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
import os
import threading
import time
from pathlib import Path
from typing import Any

from puncture_rt.core.errors import PunctureError
from puncture_rt.recording.schema import ROS2MSG, SCHEMA_NAME, encode_cdr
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


class FoxgloveForwarder:
    """Turns telemetry messages into Foxglove channel messages (one per sample).

    Parameters
    ----------
    context
        A ``foxglove.Context`` (None: the SDK's global context).
    """

    def __init__(self, context: Any | None = None) -> None:
        fg = _foxglove()
        schema = fg.Schema(name=SCHEMA_NAME, encoding="ros2msg", data=ROS2MSG.encode())
        self.samples = fg.Channel("/puncture/sample", schema=schema, message_encoding="cdr", context=context)
        self.status = fg.Channel("/puncture/status", schema=_json_schema(fg, STATUS_SCHEMA),
                                 message_encoding="json", context=context)
        self.events = fg.Channel("/puncture/event", schema=_json_schema(fg, EVENT_SCHEMA),
                                 message_encoding="json", context=context)
        self._t_offset_ns: int | None = None
        self._lock = threading.Lock()
        self.sample_messages = 0
        self.other_messages = 0

    def __call__(self, kind: str, rig: str, payload: SampleBatch | dict[str, Any]) -> None:
        """Telemetry callback (runs on a Zenoh thread)."""
        with self._lock:
            if isinstance(payload, SampleBatch):
                recs = payload.records
                if self._t_offset_ns is None and len(recs):
                    # log times on the wall clock, so Foxglove shows real dates
                    self._t_offset_ns = time.time_ns() - int(recs["t_ns"][-1])
                off = self._t_offset_ns or 0
                log = self.samples.log
                for msg, t in zip(encode_cdr(recs, list(payload.phase_names)), recs["t_ns"].tolist(), strict=True):
                    log(msg, log_time=off + t)
                self.sample_messages += len(recs)
            elif kind == "status":
                self.status.log(encode_json({"rig": rig, **payload}))
                self.other_messages += 1
            else:
                self.events.log(encode_json({"rig": rig, **payload}))
                self.other_messages += 1


def _json_schema(fg: Any, schema: dict[str, Any]) -> Any:
    import json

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
        Called with ``{"host", "port"}`` once clients can connect.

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
    session = open_session(zenoh_config, overrides=zenoh_overrides)  # first: a bad config binds no port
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
    try:
        if mcap_out is not None:
            writer = fg.open_mcap(str(mcap_out), allow_overwrite=True, context=ctx)
        server = fg.start_server(name="puncture-rt", host="127.0.0.1", port=0, context=ctx)
        relay.start(int(server.port))
        t_end = None if duration_s is None else time.monotonic() + duration_s
        with TelemetrySubscriber(session, rig_name, on_message=fwd):
            if on_ready is not None:
                on_ready({"host": host, "port": relay.port})
            while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
                stop.wait(0.1)
    finally:
        relay.stop()
        if server is not None:
            server.stop()
        session.close()
        if writer is not None:
            writer.close()
    return {"host": host, "port": relay.port, "sample_messages": fwd.sample_messages,
            "other_messages": fwd.other_messages, "connections": relay.connections,
            "legacy_connections": relay.legacy_connections}
