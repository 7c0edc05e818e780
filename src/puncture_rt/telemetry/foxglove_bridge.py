"""Serve live Zenoh telemetry to the Foxglove app over its WebSocket protocol.

Each received sample becomes one message on ``/puncture/sample``: the same
``puncture_rt/msg/Sample`` ROS 2 schema and CDR bytes as in the MCAP recording, so a
Foxglove layout made for recordings works live, and its Plot panel draws
``/puncture/sample.f_uN`` against ``.f_ref_uN`` and ``.x_um`` against ``.x_ref_um``.
Status and events are forwarded as JSON on ``/puncture/status`` and ``/puncture/event``.

``foxglove-sdk`` is an optional extra (``pip install 'puncture-rt[foxglove]'``).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

from puncture_rt.errors import PunctureError
from puncture_rt.recording.schema import ROS2MSG, SCHEMA_NAME, encode_cdr
from puncture_rt.telemetry.payloads import SampleBatch


class FoxgloveUnavailableError(PunctureError, ImportError):
    """The optional ``foxglove-sdk`` package is not installed."""

    exit_code = 3

    def __init__(self) -> None:
        super().__init__("foxglove-sdk is not installed: pip install 'puncture-rt[foxglove]'")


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
        self.status = fg.Channel("/puncture/status", context=context)
        self.events = fg.Channel("/puncture/event", context=context)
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
                self.status.log({"rig": rig, **payload})
                self.other_messages += 1
            else:
                self.events.log({"rig": rig, **payload})
                self.other_messages += 1


def run_foxglove_bridge(
    *,
    rig_name: str | None,
    zenoh_config: str | Path | None,
    host: str = "127.0.0.1",
    port: int = 8765,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    mcap_out: str | Path | None = None,
) -> dict[str, Any]:
    """Start the Foxglove WebSocket server and forward telemetry until stopped.

    Parameters
    ----------
    rig_name
        Rig to follow (None: the first one seen).
    zenoh_config
        Zenoh JSON5 config file (None: a default peer session).
    host, port
        Where the Foxglove WebSocket server listens.
    duration_s
        Stop after this long, s (None: until ``stop`` is set or Ctrl-C).
    stop
        Set to stop the bridge.
    mcap_out
        Also record what Foxglove is sent to this MCAP file (the SDK's own writer).

    Returns
    -------
    dict
        Counts of forwarded messages and the server address.
    """
    fg = _foxglove()
    from puncture_rt.telemetry.session import open_session
    from puncture_rt.telemetry.subscriber import TelemetrySubscriber

    stop = stop or threading.Event()
    fwd = FoxgloveForwarder()
    session = open_session(zenoh_config)  # first: a bad config must not leave the server bound
    writer = fg.open_mcap(str(mcap_out), allow_overwrite=True) if mcap_out is not None else None
    server = fg.start_server(name="puncture-rt", host=host, port=port)
    t_end = None if duration_s is None else time.monotonic() + duration_s
    bound_port = int(server.port)
    try:
        with TelemetrySubscriber(session, rig_name, on_message=fwd):
            while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
                stop.wait(0.1)
    finally:
        server.stop()
        session.close()
        if writer is not None:
            writer.close()
    return {"host": host, "port": bound_port,
            "sample_messages": fwd.sample_messages, "other_messages": fwd.other_messages}
