"""Serve live Zenoh telemetry to the Foxglove app over its WebSocket protocol.

Each received sample becomes one message on ``/puncture/sample``: the same
``puncture_rt/msg/Sample`` ROS 2 schema and CDR bytes as in the MCAP recording, so a
Foxglove layout made for recordings (``docs/foxglove-layout.json``) works live, and its
Plot panel draws ``/puncture/sample.f_un`` against ``.f_ref_un`` and ``.x_um`` against
``.x_ref_um``. Status and events are forwarded as JSON on ``/puncture/status`` and
``/puncture/event`` (status as JSON ``puncture_rt/Status``, events as the recordings'
``puncture_rt/msg/Event``). The bridge's own status, with each client's delivered and
dropped samples, goes out once a second on ``/puncture/bridge`` (JSON
``puncture_rt/BridgeStatus``, :mod:`puncture_rt.telemetry.schemas`).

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
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from puncture_rt.core.errors import PunctureError
from puncture_rt.recording.schema import (EVENT_ROS2MSG, EVENT_SCHEMA_NAME, ROS2MSG, SCHEMA_NAME, encode_cdr,
                                          encode_event_cdr)
from puncture_rt.telemetry.foxglove_drops import ClientDrops, DropEpisode, DropEpisodes
from puncture_rt.telemetry.payloads import SampleBatch, encode_json
from puncture_rt.telemetry.schemas import BRIDGE_STATUS_SCHEMA, STATUS_SCHEMA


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
#: Input gaps remembered per run (each one a span of seqs the bridge never received).
_MAX_GAPS = 1024
#: Where the bridge's own status goes, once per status period.
BRIDGE_TOPIC = "/puncture/bridge"
#: The channels the bridge publishes.
CHANNELS = ("/puncture/sample", "/puncture/status", "/puncture/event", BRIDGE_TOPIC)


def backlog_size(rate_hz: float | None, backlog_s: float = BACKLOG_S) -> int:
    """Per-client message backlog for the SDK server: ``backlog_s`` of samples at ``rate_hz``.

    foxglove-sdk's default (1024 messages, 0.1 s at 10 kHz) dropped ~10 % of the samples
    for an official client on this host. Status and events add ~1 %; a margin covers them.
    The same size bounds the relay's per-client queue (:class:`~.foxglove_relay.ClientQueue`).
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


def _json_schema(fg: Any, schema: dict[str, Any]) -> Any:
    return fg.Schema(name=str(schema["title"]), encoding="jsonschema", data=json.dumps(schema).encode())


@dataclass(frozen=True)
class BridgeOptions:
    """What the bridge follows and where it serves.

    Attributes
    ----------
    rig_name
        Rig to follow (None: the first one seen).
    zenoh_config
        Zenoh JSON5 config file (None: the local default session).
    zenoh_overrides
        Zenoh config overrides (``{"dotted/key": value}``), e.g. for a loopback test.
    host, port
        Where the Foxglove WebSocket server listens (port 0: any free port).
    duration_s
        Stop after this long, s (None: until ``stop`` is set or Ctrl-C).
    mcap_out
        Also record what Foxglove is sent to this MCAP file (the SDK's own writer).
    backlog_s
        Per-client queue, in seconds of samples at the rig's rate (:func:`backlog_size`).
    status_period_s
        Period of ``/puncture/bridge`` and of the status callback, s.
    episode_quiet_s
        A drop episode ends after this long without a drop, s (:mod:`.foxglove_drops`).
    """

    rig_name: str | None = None
    zenoh_config: str | Path | None = None
    zenoh_overrides: dict[str, Any] | None = None
    host: str = "127.0.0.1"
    port: int = 8765
    duration_s: float | None = None
    mcap_out: str | Path | None = None
    backlog_s: float = BACKLOG_S
    status_period_s: float = 1.0
    episode_quiet_s: float = 2.0


@dataclass(frozen=True)
class BridgeReady:
    """Clients can connect: where, with what per-client backlog (messages), on which channels."""

    host: str
    port: int
    backlog: int
    rate_hz: float | None
    channels: tuple[str, ...] = CHANNELS


@dataclass(frozen=True)
class RigFound:
    """The first message of the followed rig arrived (``rate_hz``: from its info, None if it did not say)."""

    rig: str
    rate_hz: float | None


@dataclass(frozen=True)
class BridgeStatus:
    """The bridge now: forwarded counts and each client's drops (what ``/puncture/bridge`` carries)."""

    uptime_s: float
    rig: str | None
    backlog: int
    sample_messages: int
    other_messages: int
    runs: int
    upstream_lost: int
    clients: tuple[ClientDrops, ...]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready, as the ``puncture_rt/BridgeStatus`` schema says."""
        return {"wall_time_s": time.time(), "uptime_s": round(self.uptime_s, 3), "rig": self.rig,
                "backlog": self.backlog, "sample_messages": self.sample_messages,
                "other_messages": self.other_messages, "runs": self.runs, "upstream_lost": self.upstream_lost,
                "clients": [c.as_dict() for c in self.clients]}


@dataclass(frozen=True)
class BridgeSummary:
    """What the bridge did, at its end (the ``foxglove --json`` summary)."""

    host: str
    port: int
    backlog: int
    sample_messages: int
    other_messages: int
    runs: int
    upstream_lost: int
    connections: int
    legacy_connections: int
    clients: tuple[dict[str, Any], ...]
    drop_episodes: tuple[DropEpisode, ...]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: ``clients`` (per client: delivered and dropped by topic), ``drop_episodes``."""
        return {"host": self.host, "port": self.port, "backlog": self.backlog,
                "sample_messages": self.sample_messages, "other_messages": self.other_messages, "runs": self.runs,
                "upstream_lost": self.upstream_lost, "connections": self.connections,
                "legacy_connections": self.legacy_connections, "clients": list(self.clients),
                "dropped_samples": sum(int(c["dropped"]) for c in self.clients),
                "drop_episodes": [e.as_dict() for e in self.drop_episodes]}


@dataclass(frozen=True)
class BridgeHooks:
    """Callbacks of a running bridge (each None: not called); they run on the bridge's threads."""

    on_ready: Callable[[BridgeReady], None] | None = None
    on_rig: Callable[[RigFound], None] | None = None
    on_wait: Callable[[], None] | None = None
    on_status: Callable[[BridgeStatus], None] | None = None
    on_episode: Callable[[DropEpisode], None] | None = None


@dataclass
class _Served:
    """The running parts: the SDK's context, server and writer, the forwarder, the relay."""

    relay: Any
    ctx: Any
    fwd: FoxgloveForwarder
    bridge_channel: Any
    server: Any = None
    writer: Any = None
    backlog: int = 0
    rate_hz: float | None = None
    rig: list[str] = field(default_factory=list)


def run_foxglove_bridge(options: BridgeOptions, hooks: BridgeHooks | None = None,
                        stop: threading.Event | None = None) -> BridgeSummary:
    """Start the Foxglove WebSocket server and forward telemetry until stopped.

    Parameters
    ----------
    options
        What to follow, where to serve, how long.
    hooks
        Callbacks: ready, rig found, waiting for a rig, status (each period), drop episode (once
        each, when it ends).
    stop
        Set to stop the bridge.

    Returns
    -------
    BridgeSummary
        Forwarded counts, the server address, each client's delivered and dropped messages and
        every drop episode.

    Raises
    ------
    BridgeListenError
        The address cannot be listened on (e.g. the port is in use).
    """
    hooks = hooks or BridgeHooks()
    stop = stop or threading.Event()
    session = _open(options, hooks)  # first: a bad config binds no port
    try:
        served = _listen(options, session)  # then the public port: a busy port is one line before anything starts
    except BaseException:
        session.close()
        raise
    episodes = DropEpisodes(options.episode_quiet_s)
    try:
        _start(options, session, served)
        _follow(options, hooks, stop, session, served, episodes)
    finally:
        _shut(session, served)
    for ep in episodes.close_all():
        _tell_episode(hooks, served, ep)
    return BridgeSummary(
        host=options.host, port=served.relay.port, backlog=served.backlog, sample_messages=served.fwd.sample_messages,
        other_messages=served.fwd.other_messages, runs=served.fwd.runs, upstream_lost=served.fwd.upstream_lost,
        connections=served.relay.connections, legacy_connections=served.relay.legacy_connections,
        clients=tuple(c.as_dict() for c in served.relay.clients), drop_episodes=tuple(episodes.closed))


def _open(options: BridgeOptions, hooks: BridgeHooks) -> Any:
    from puncture_rt.telemetry.session import open_session

    return open_session(options.zenoh_config, overrides=options.zenoh_overrides, rig=options.rig_name,
                        wait_s=options.duration_s, on_wait=hooks.on_wait)


def _listen(options: BridgeOptions, session: Any) -> _Served:
    """Bind the public port and ask the rig its rate (the queue sizes follow from it)."""
    from puncture_rt.telemetry.foxglove_relay import SubprotocolRelay

    fg = _foxglove()
    try:
        relay = SubprotocolRelay(options.host, options.port)
    except OSError as exc:
        reason = os.strerror(exc.errno) if exc.errno else str(exc)
        if exc.errno == errno.EADDRINUSE:
            reason += " (another Foxglove bridge or server listens there; choose another port)"
        raise BridgeListenError(host=options.host, port=options.port, reason=reason) from None
    rate_hz = _rig_rate_hz(session, options.rig_name)
    backlog = backlog_size(rate_hz, options.backlog_s)
    relay.backlog = backlog
    ctx = fg.Context()
    channel = fg.Channel(BRIDGE_TOPIC, schema=_json_schema(fg, BRIDGE_STATUS_SCHEMA), message_encoding="json",
                         context=ctx)
    return _Served(relay=relay, ctx=ctx, fwd=FoxgloveForwarder(context=ctx), bridge_channel=channel,
                   backlog=backlog, rate_hz=rate_hz)


def _start(options: BridgeOptions, session: Any, served: _Served) -> None:
    """The MCAP writer (if asked), the SDK server on a private port, then the relay in front of it."""
    fg = _foxglove()
    if options.mcap_out is not None:
        served.writer = fg.open_mcap(str(options.mcap_out), allow_overwrite=True, context=served.ctx)
    served.server = fg.start_server(name="puncture-rt", host="127.0.0.1", port=0, context=served.ctx,
                                    message_backlog_size=served.backlog)
    served.relay.start(int(served.server.port), upstream_gaps=served.fwd.missing_between)


def _follow(options: BridgeOptions, hooks: BridgeHooks, stop: threading.Event, session: Any, served: _Served,
            episodes: DropEpisodes) -> None:
    """Forward the rig's messages; each status period, publish the bridge's status and close episodes."""
    from puncture_rt.telemetry.subscriber import TelemetrySubscriber

    t0 = time.monotonic()
    t_end = None if options.duration_s is None else t0 + options.duration_s

    def forward(kind: str, rig: str, payload: Any) -> None:
        if not served.rig:
            served.rig.append(rig)
            if hooks.on_rig is not None:
                hooks.on_rig(RigFound(rig, served.rate_hz))
        served.fwd(kind, rig, payload)

    with TelemetrySubscriber(session, options.rig_name, on_message=forward):
        if hooks.on_ready is not None:
            hooks.on_ready(BridgeReady(options.host, served.relay.port, served.backlog, served.rate_hz))
        next_status = t0
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            stop.wait(min(0.1, options.status_period_s))
            now = time.monotonic()
            for ep in episodes.update(now - t0, list(served.relay.clients)):
                _tell_episode(hooks, served, ep)
            if now >= next_status:
                next_status = now + options.status_period_s
                status = _status(served, episodes, now - t0)
                served.bridge_channel.log(encode_json(status.as_dict()))
                if hooks.on_status is not None:
                    hooks.on_status(status)


def _status(served: _Served, episodes: DropEpisodes, uptime_s: float) -> BridgeStatus:
    fwd = served.fwd
    return BridgeStatus(uptime_s=uptime_s, rig=served.rig[0] if served.rig else None, backlog=served.backlog,
                        sample_messages=fwd.sample_messages, other_messages=fwd.other_messages, runs=fwd.runs,
                        upstream_lost=fwd.upstream_lost, clients=episodes.clients())


def _tell_episode(hooks: BridgeHooks, served: _Served, ep: DropEpisode) -> None:
    """One drop episode, once: the hook, and a warning in the Foxglove app's problems list while it runs."""
    if hooks.on_episode is not None:
        hooks.on_episode(ep)
    server = served.server
    if server is not None:
        try:
            fg = _foxglove()
            server.publish_status(f"client {ep.client}: {ep.dropped} samples dropped in {ep.end_s - ep.start_s:.1f} s "
                                  "(it reads slower than the rig publishes)", fg.websocket.StatusLevel.Warning,
                                  id=f"drops-{ep.client}")
        except Exception:  # noqa: BLE001 - a server already stopped: the hook has told it
            pass


def _shut(session: Any, served: _Served) -> None:
    served.relay.stop()
    if served.server is not None:
        served.server.stop()
    session.close()
    if served.writer is not None:
        served.writer.close()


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
