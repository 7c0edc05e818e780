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
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from puncture_rt.core.errors import PunctureError
from puncture_rt.telemetry.foxglove_drops import ClientDrops, DropEpisode, DropEpisodes
from puncture_rt.telemetry.foxglove_forwarder import FoxgloveForwarder, FoxgloveUnavailableError
from puncture_rt.telemetry.foxglove_forwarder import foxglove_module as _foxglove
from puncture_rt.telemetry.foxglove_forwarder import json_schema as _json_schema
from puncture_rt.telemetry.payloads import encode_json
from puncture_rt.telemetry.schemas import BRIDGE_STATUS_SCHEMA

__all__ = ["BACKLOG_S", "BridgeHooks", "BridgeListenError", "BridgeOptions", "BridgeReady", "BridgeStatus",
           "BridgeSummary", "FoxgloveForwarder", "FoxgloveUnavailableError", "RigFound", "backlog_size",
           "run_foxglove_bridge"]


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


#: Messages each Foxglove client may have queued, per second of the loop rate (see backlog_size).
BACKLOG_S = 5.0
#: Loop rate assumed for the backlog when the rig has not said its own, Hz.
DEFAULT_RATE_HZ = 10_000.0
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
    """Start the Foxglove WebSocket server and forward telemetry until stopped (``stop``, the duration, Ctrl-C).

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
    # the SDK's server talks only to the relay: its "connection reset by 127.0.0.1:<relay port>" when a
    # client leaves names a socket the user never saw; what a client got and lost is the relay's to say
    logging.getLogger("foxglove.websocket.connected_client").setLevel(logging.CRITICAL)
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
        try:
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
        except KeyboardInterrupt:  # Ctrl-C stops the bridge in order: its summary still comes
            pass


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
