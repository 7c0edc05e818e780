"""Remote commands on ``puncture/<rig>/cmd/<stop|arm|start|recover>``.

Off by default (``Telemetry.commands_enabled``). Who may put on ``cmd/**`` is decided by
Zenoh access control (see ``configs/zenoh-acl-example.json5``): an unauthorized put is
dropped by Zenoh before it reaches this listener, so it cannot be logged here.

Payload: empty, or a JSON object ``{"cmd": "<name>"?, "id": str?, "from": str?, "reason": str?}``
(``cmd``, if given, must match the key). Anything else is refused with a
``command_refused`` event. Whether a valid command is allowed in the current lifecycle
state is the caller's decision: it calls :meth:`CommandListener.accept` or
:meth:`CommandListener.refuse`, which publish the outcome as an event.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from puncture_rt.errors import PunctureError
from puncture_rt.telemetry.keys import COMMANDS, RigKeys, split_key
from puncture_rt.telemetry.payloads import encode_json
from puncture_rt.telemetry.publisher import is_matching

#: Longest command payload accepted, bytes.
MAX_COMMAND_BYTES = 4096
_ALLOWED_FIELDS = {"cmd": str, "id": str, "from": str, "reason": str}


@dataclass(frozen=True)
class RemoteCommand:
    """A validated remote command.

    Attributes
    ----------
    name
        One of ``stop``, ``arm``, ``start``, ``recover``.
    request_id
        The sender's ``id`` (echoed in the outcome event), or ``None``.
    sender
        The sender's self-declared ``from`` (informational; identity comes from Zenoh auth).
    reason
        Free text from the sender.
    received_wall_s
        Unix time of arrival.
    """

    name: str
    request_id: str | None = None
    sender: str | None = None
    reason: str | None = None
    received_wall_s: float = field(default_factory=time.time)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"cmd": self.name, "id": self.request_id, "from": self.sender, "reason": self.reason,
                "received_wall_s": self.received_wall_s}


class CommandRefused(PunctureError, ValueError):
    """Internal: a command payload failed validation (becomes a ``command_refused`` event)."""


def parse_command(key: str, payload: bytes) -> RemoteCommand:
    """Validate one command put.

    Raises
    ------
    CommandRefused
        If the key is not a known command or the payload is malformed.
    """
    parts = split_key(key)
    if parts is None or not parts[1].startswith("cmd/"):
        raise CommandRefused(f"not a command key: {key}")
    name = parts[1][len("cmd/"):]
    if name not in COMMANDS:
        raise CommandRefused(f"unknown command {name!r} (known: {', '.join(COMMANDS)})")
    if len(payload) > MAX_COMMAND_BYTES:
        raise CommandRefused(f"payload is {len(payload)} bytes, limit {MAX_COMMAND_BYTES}")
    if not payload.strip():
        return RemoteCommand(name=name)
    try:
        body = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise CommandRefused(f"payload is not JSON: {exc}") from exc
    if not isinstance(body, dict):
        raise CommandRefused(f"payload must be a JSON object, got {type(body).__name__}")
    for k, v in body.items():
        if k not in _ALLOWED_FIELDS:
            raise CommandRefused(f"unknown field {k!r} (allowed: {', '.join(_ALLOWED_FIELDS)})")
        if not isinstance(v, _ALLOWED_FIELDS[k]):
            raise CommandRefused(f"field {k!r} must be a string")
    if "cmd" in body and body["cmd"] != name:
        raise CommandRefused(f"payload cmd {body['cmd']!r} does not match key command {name!r}")
    return RemoteCommand(name=name, request_id=body.get("id"), sender=body.get("from"), reason=body.get("reason"))


class CommandListener:
    """Receive ``cmd/*`` puts, validate them, hand valid ones on; refuse the rest with an event.

    Parameters
    ----------
    session
        Open Zenoh session (owned by the caller).
    rig_name
        Rig whose ``cmd/*`` keys to listen on.
    enabled
        ``Telemetry.commands_enabled``. When false the listener still subscribes, but refuses
        every command ("remote commands disabled") so the sender sees why nothing happened.
    publish_event
        Where outcome events go, normally ``TelemetryPublisher.publish_event``; ``None``
        publishes directly on ``puncture/<rig>/events`` with the session.
    callback
        Called with each valid :class:`RemoteCommand` on a Zenoh thread. ``None``: commands are put
        on a thread-safe queue read with :meth:`get`.
    """

    def __init__(
        self,
        session: zenoh.Session,
        rig_name: str,
        *,
        enabled: bool,
        publish_event: Callable[[dict[str, Any]], None] | None = None,
        callback: Callable[[RemoteCommand], None] | None = None,
    ) -> None:
        self.keys = RigKeys(rig_name)
        self.enabled = enabled
        self._session = session
        self._publish_event = publish_event
        self._callback = callback
        self._queue: queue.Queue[RemoteCommand] = queue.Queue()
        self._sub = session.declare_subscriber(self.keys.cmd_all, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        try:
            cmd = parse_command(key, payload)
        except CommandRefused as exc:
            self._emit({"kind": "command_refused", "cmd": key.rsplit("/", 1)[-1], "reason": str(exc),
                        "payload_bytes": len(payload)})
            return
        if not self.enabled:
            self.refuse(cmd, "remote commands are disabled (telemetry.commands_enabled = false)")
            return
        self._emit({"kind": "command_received", **cmd.as_dict()})
        if self._callback is not None:
            self._callback(cmd)
        else:
            self._queue.put(cmd)

    def get(self, timeout: float | None = None) -> RemoteCommand | None:
        """Next valid command from the queue (``None`` after ``timeout`` s; ``0`` polls)."""
        try:
            if timeout == 0:
                return self._queue.get_nowait()
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def accept(self, cmd: RemoteCommand, *, state: str | None = None) -> None:
        """Report that the caller carried out ``cmd`` (publishes ``command_accepted``)."""
        self._emit({"kind": "command_accepted", "state": state, **cmd.as_dict()})

    def refuse(self, cmd: RemoteCommand, reason: str, *, state: str | None = None) -> None:
        """Report that ``cmd`` was refused and changed nothing (publishes ``command_refused``).

        Parameters
        ----------
        cmd
            The command.
        reason
            Why, e.g. ``str(LifecycleError(...))``.
        state
            Lifecycle state at the time, if known.
        """
        self._emit({"kind": "command_refused", "state": state, **cmd.as_dict(), "reason": reason})

    def _emit(self, event: dict[str, Any]) -> None:
        if self._publish_event is not None:
            self._publish_event(event)
            return
        msg = {"rig": self.keys.rig, "wall_time_s": time.time(), **event}
        try:
            self._session.put(self.keys.events, encode_json(msg), encoding=zenoh.Encoding("application/json"),
                              congestion_control=zenoh.CongestionControl.DROP)
        except zenoh.ZError:
            pass  # session closing: the event is lost, nothing else to do

    def close(self) -> None:
        """Undeclare the subscriber."""
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass  # session already closed

    def __enter__(self) -> "CommandListener":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def send_command(
    session: zenoh.Session,
    rig_name: str,
    command: str,
    *,
    request_id: str | None = None,
    sender: str | None = None,
    reason: str | None = None,
    match_timeout: float = 2.0,
    outcome_timeout: float = 0.0,
) -> dict[str, Any]:
    """Put one command (``puncture-rt stop --rig NAME`` uses this with ``"stop"``).

    Parameters
    ----------
    session
        Open Zenoh session (with the operator's credentials when the rig uses access control).
    rig_name
        Target rig.
    command
        One of :data:`~puncture_rt.telemetry.keys.COMMANDS`.
    request_id
        Echoed in the rig's outcome events; a random one is made if ``None``.
    sender, reason
        Informational fields of the payload.
    match_timeout
        Wait up to this long for the rig's command subscriber to be known to this session
        before putting (right after opening a session the route may not exist yet).
    outcome_timeout
        If > 0, wait up to this long for the rig's ``command_accepted``/``command_refused``
        event carrying ``request_id``.

    Returns
    -------
    dict
        ``{"key", "payload", "matched", "outcome"}``: ``matched`` is false when no rig
        listens on the key (nothing was delivered); ``outcome`` is the outcome event or
        ``None``. With access control, an unauthorized put looks matched but has no outcome.
    """
    import uuid

    keys = RigKeys(rig_name)
    key = keys.cmd(command)
    rid = request_id if request_id is not None else uuid.uuid4().hex[:12]
    body: dict[str, Any] = {"cmd": command, "id": rid}
    for k, v in (("from", sender), ("reason", reason)):
        if v is not None:
            body[k] = v
    outcome: list[dict[str, Any]] = []
    got = threading.Event()

    def on_event(sample: zenoh.Sample) -> None:
        try:
            ev = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        if isinstance(ev, dict) and ev.get("id") == rid and ev.get("kind") in ("command_accepted", "command_refused"):
            outcome.append(ev)
            got.set()

    listener = session.declare_subscriber(keys.events, on_event) if outcome_timeout > 0 else None
    publisher = session.declare_publisher(key, encoding=zenoh.Encoding("application/json"),
                                          congestion_control=zenoh.CongestionControl.BLOCK,
                                          priority=zenoh.Priority.INTERACTIVE_HIGH)
    try:
        deadline = time.monotonic() + match_timeout
        while not is_matching(publisher) and time.monotonic() < deadline:
            time.sleep(0.01)
        matched = is_matching(publisher)
        if matched and listener is not None:
            time.sleep(0.05)  # let our events subscription reach the rig
        publisher.put(encode_json(body))
        if matched and listener is not None:
            got.wait(outcome_timeout)
    finally:
        publisher.undeclare()
        if listener is not None:
            listener.undeclare()
    return {"key": key, "payload": body, "matched": matched, "outcome": outcome[0] if outcome else None}
