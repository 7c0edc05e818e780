"""Remote commands on ``puncture/<rig>/cmd/<stop|arm|start|recover>``.

Off by default (``Telemetry.commands_enabled``). Who may put on ``cmd/**`` is decided by
Zenoh access control (see ``configs/zenoh-acl-example.json5``): an unauthorized put is
dropped by Zenoh before it reaches this listener, so it cannot be logged here.

Payload: empty, or a JSON object ``{"cmd": "<name>"?, "id": str?, "from": str?, "reason": str?}``
(``cmd``, if given, must match the key; strings are valid UTF-8 and at most
:data:`MAX_FIELD_CHARS` long). Anything else is refused with a ``command_refused`` event;
no payload can raise out of the listener (``tests/test_telemetry.py`` fuzzes it).
Whether a valid command is allowed in the current lifecycle state is the caller's
decision: it calls :meth:`CommandListener.accept` or :meth:`CommandListener.refuse`,
which publish the outcome as an event.

Stop cannot be starved: ``stop`` commands wait in their own list, which
:meth:`CommandListener.take_stops` and :meth:`CommandListener.get` serve before anything
else, and the other commands share a bounded queue (:data:`MAX_QUEUED_COMMANDS`): a
flood of ``arm`` puts is refused ("command queue full"), never queued without end.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

import zenoh

from puncture_rt.core.errors import PunctureError
from puncture_rt.telemetry.keys import COMMANDS, RigKeys, split_key
from puncture_rt.telemetry.payloads import encode_json
from puncture_rt.telemetry.publisher import is_matching
from puncture_rt.telemetry.history import MissCounter, declare_history_subscriber

#: Longest command payload accepted, bytes.
MAX_COMMAND_BYTES = 4096
#: Longest ``id``/``from``/``reason`` string, characters.
MAX_FIELD_CHARS = 512
#: Commands other than stop waiting for the loop; more are refused ("command queue full").
MAX_QUEUED_COMMANDS = 16
#: Stops waiting for their outcome event; more still stop the run but share one outcome.
_MAX_QUEUED_STOPS = 64
_ALLOWED_FIELDS = {"cmd": str, "id": str, "from": str, "reason": str, "set": str}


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
    assignment: str | None = None  # ``set``: "gains.k1=20" (payload field "set")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        d: dict[str, Any] = {"cmd": self.name, "id": self.request_id, "from": self.sender, "reason": self.reason,
                             "received_wall_s": self.received_wall_s}
        if self.assignment is not None:
            d["set"] = self.assignment
        return d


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
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # RecursionError: nesting
        raise CommandRefused(f"payload is not JSON: {_short(exc)}") from None
    if not isinstance(body, dict):
        raise CommandRefused(f"payload must be a JSON object, got {type(body).__name__}")
    for k, v in body.items():
        if k not in _ALLOWED_FIELDS:
            raise CommandRefused(f"unknown field {k!r} (allowed: {', '.join(_ALLOWED_FIELDS)})")
        if not isinstance(v, _ALLOWED_FIELDS[k]):
            raise CommandRefused(f"field {k!r} must be a string")
        if len(v) > MAX_FIELD_CHARS:
            raise CommandRefused(f"field {k!r} is {len(v)} characters, limit {MAX_FIELD_CHARS}")
        try:
            v.encode("utf-8")
        except UnicodeEncodeError:  # a lone surrogate from a JSON \ud800 escape
            raise CommandRefused(f"field {k!r} is not valid UTF-8") from None
    if "cmd" in body and body["cmd"] != name:
        raise CommandRefused(f"payload cmd {body['cmd']!r} does not match key command {name!r}")
    if name == "set" and not body.get("set"):
        raise CommandRefused("set needs the payload field 'set', e.g. \"gains.k1=20\"")
    return RemoteCommand(name=name, request_id=body.get("id"), sender=body.get("from"), reason=body.get("reason"),
                         assignment=body.get("set"))


def _short(exc: BaseException | str) -> str:
    text = str(exc)
    return text if len(text) <= 120 else text[:117] + "..."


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
        Called with each valid :class:`RemoteCommand` on a Zenoh thread. ``None``: commands wait
        for :meth:`take_stops` / :meth:`get` (stops apart and first; the rest in a queue of at
        most ``max_queued``).
    max_queued
        Bound of the queue of non-stop commands.
    """

    def __init__(
        self,
        session: zenoh.Session,
        rig_name: str,
        *,
        enabled: bool,
        publish_event: Callable[[dict[str, Any]], None] | None = None,
        callback: Callable[[RemoteCommand], None] | None = None,
        max_queued: int = MAX_QUEUED_COMMANDS,
    ) -> None:
        self.keys = RigKeys(rig_name)
        self.enabled = enabled
        self._session = session
        self._publish_event = publish_event
        self._callback = callback
        self._max_queued = max_queued
        self._cond = threading.Condition()
        self._stops: deque[RemoteCommand] = deque()
        self._queue: deque[RemoteCommand] = deque()
        #: counters: valid commands received, malformed puts, refused because the queue was full
        self.stats = {"received": 0, "malformed": 0, "queue_full": 0}
        self._sub = session.declare_subscriber(self.keys.cmd_all, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            self.handle(str(sample.key_expr), sample.payload.to_bytes())
        except Exception:  # noqa: BLE001 - a put must never take the listener down
            self.stats["malformed"] += 1

    def handle(self, key: str, payload: bytes) -> RemoteCommand | None:
        """Validate one put and queue it (what the Zenoh callback does); the command, or None if refused."""
        try:
            cmd = parse_command(key, payload)
        except CommandRefused as exc:
            self.stats["malformed"] += 1
            self._emit({"kind": "command_refused", "cmd": _short(key.rsplit("/", 1)[-1]), "reason": str(exc),
                        "payload_bytes": len(payload)})
            return None
        if not self.enabled:
            self.refuse(cmd, "remote commands are disabled (telemetry.commands_enabled = false)")
            return None
        self.stats["received"] += 1
        if self._callback is not None:
            self._emit({"kind": "command_received", **cmd.as_dict()})
            self._callback(cmd)
            return cmd
        with self._cond:
            if cmd.name == "stop":
                full = len(self._stops) >= _MAX_QUEUED_STOPS
                if not full:
                    self._stops.append(cmd)
            else:
                full = len(self._queue) >= self._max_queued
                if not full:
                    self._queue.append(cmd)
            self._cond.notify_all()
        if full and cmd.name != "stop":
            self.stats["queue_full"] += 1
            self.refuse(cmd, f"command queue full ({self._max_queued} waiting); stop is never queued behind it")
            return None
        self._emit({"kind": "command_received", **cmd.as_dict()})
        return cmd

    def take_stops(self) -> list[RemoteCommand]:
        """Every stop received since the last call (stop has priority over everything)."""
        with self._cond:
            out = list(self._stops)
            self._stops.clear()
        return out

    @property
    def queued(self) -> int:
        """Commands waiting (stops included)."""
        with self._cond:
            return len(self._stops) + len(self._queue)

    def get(self, timeout: float | None = None) -> RemoteCommand | None:
        """Next valid command, stops first (``None`` after ``timeout`` s; ``0`` polls)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._stops and not self._queue:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._cond.wait(left)
            return self._stops.popleft() if self._stops else self._queue.popleft()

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


class Outcome(str, Enum):
    """What became of a command sent with :func:`send_command`."""

    ACCEPTED = "accepted"
    """The rig carried it out (``command_accepted``)."""
    REFUSED = "refused"
    """The rig refused it and changed nothing (``command_refused``, with the reason)."""
    NO_ANSWER = "no_answer"
    """A rig listens on the key but no outcome came in time (with access control: not allowed)."""
    NO_RIG = "no_rig"
    """No rig listens on the key: nothing was delivered."""


@dataclass(frozen=True)
class CommandResult:
    """The outcome of one remote command.

    Attributes
    ----------
    rig, command, key, request_id
        What was sent where, and the ``id`` the rig echoes.
    outcome
        :class:`Outcome`.
    reason
        The rig's reason for a refusal (``None`` otherwise).
    state
        Lifecycle state the rig reported with its outcome, if any.
    event
        The rig's outcome event as received, or ``None``.
    timeout_s
        How long the answer was awaited, s.
    events_missed
        The rig's events Zenoh reported lost while the answer was awaited: with ``no_answer``,
        the outcome may be among them (the rig answered, the answer did not arrive).
    """

    rig: str
    command: str
    key: str
    request_id: str
    outcome: Outcome
    reason: str | None = None
    state: str | None = None
    event: dict[str, Any] | None = None
    timeout_s: float = 0.0
    events_missed: int = 0

    @property
    def matched(self) -> bool:
        """Whether a rig listened on the command key (the put was delivered to someone)."""
        return self.outcome is not Outcome.NO_RIG

    @property
    def accepted(self) -> bool:
        """Whether the rig carried the command out."""
        return self.outcome is Outcome.ACCEPTED

    def message(self) -> str:
        """One line for the operator: accepted, or refused with the reason, or why there is no answer."""
        if self.outcome is Outcome.ACCEPTED:
            where = f" (state {self.state})" if self.state else ""
            return f"{self.command} accepted by {self.rig}{where}"
        if self.outcome is Outcome.REFUSED:
            where = f" in state {self.state}" if self.state else ""
            return f"{self.command} refused by {self.rig}{where}: {self.reason}"
        if self.outcome is Outcome.NO_RIG:
            return (f"no rig {self.rig!r} is listening for commands "
                    "(not running, or not reachable with this Zenoh config)")
        if self.events_missed:
            return (f"no answer from {self.rig!r} to {self.command} within {self.timeout_s:g} s, and "
                    f"{self.events_missed} of its events were lost on the way: the answer may be among them")
        return (f"no answer from {self.rig!r} to {self.command} within {self.timeout_s:g} s "
                "(with access control, this identity may not be allowed to send commands)")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``--json``)."""
        return {"rig": self.rig, "command": self.command, "key": self.key, "id": self.request_id,
                "outcome": self.outcome.value, "matched": self.matched, "reason": self.reason,
                "state": self.state, "event": self.event, "events_missed": self.events_missed}


#: Default wait for the rig's outcome event, s.
DEFAULT_OUTCOME_TIMEOUT_S = 3.0


# why: the library's keyword API (`puncture-rt cmd`, apps and tests call it so): one keyword per field or wait
def send_command(
    session: zenoh.Session,
    rig_name: str,
    command: str,
    *,
    request_id: str | None = None,
    sender: str | None = None,
    reason: str | None = None,
    match_timeout: float = 2.0,
    outcome_timeout: float = DEFAULT_OUTCOME_TIMEOUT_S,
    assignment: str | None = None,
) -> CommandResult:
    """Put one command and wait for the rig's answer (``puncture-rt cmd`` uses this).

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
    assignment
        For ``set``: the live change, ``"gains.k1=20"`` (payload field ``set``).
    match_timeout
        Wait up to this long, s, for the rig's command subscriber to be known to this session
        before putting (right after opening a session the route may not exist yet).
    outcome_timeout
        Wait up to this long, s, for the rig's ``command_accepted``/``command_refused``
        event carrying ``request_id``; ``0`` does not wait (outcome ``no_answer``).

    Returns
    -------
    CommandResult
        ``outcome`` is ``no_rig`` when no rig listens on the key (nothing was delivered).
        With access control, an unauthorized put looks matched but gets no answer.

    Notes
    -----
    The outcome is looked for with an advanced subscriber with history on the events key,
    so an answer published before this session's subscription reached the rig is still
    found in the rig's event cache.
    """
    import uuid

    keys = RigKeys(rig_name)
    key = keys.cmd(command)
    rid = request_id if request_id is not None else uuid.uuid4().hex[:12]
    body: dict[str, Any] = {"cmd": command, "id": rid}
    for k, v in (("from", sender), ("reason", reason), ("set", assignment)):
        if v is not None:
            body[k] = v
    watch = _AnswerWatch(rid)
    missed = MissCounter()
    listener = (declare_history_subscriber(session, keys.events, watch.on_event, on_miss=missed)
                if outcome_timeout > 0 else None)
    publisher = session.declare_publisher(key, encoding=zenoh.Encoding("application/json"),
                                          congestion_control=zenoh.CongestionControl.BLOCK,
                                          priority=zenoh.Priority.INTERACTIVE_HIGH)
    try:
        deadline = time.monotonic() + match_timeout
        while not is_matching(publisher) and time.monotonic() < deadline:
            time.sleep(0.01)
        matched = is_matching(publisher)
        publisher.put(encode_json(body))
        if matched and listener is not None:
            watch.got.wait(outcome_timeout)
    finally:
        publisher.undeclare()
        if listener is not None:
            listener.undeclare()
    ev = watch.outcome[0] if watch.outcome else None
    return replace(_result(rig_name, command, key, rid, matched, ev, outcome_timeout), events_missed=missed.missed)


class _AnswerWatch:
    """The rig's ``command_accepted``/``command_refused`` event for request ``rid``, once it comes."""

    def __init__(self, rid: str) -> None:
        self.rid = rid
        self.outcome: list[dict[str, Any]] = []
        self.got = threading.Event()

    def on_event(self, sample: zenoh.Sample) -> None:
        """A rig event: kept (and ``got`` set) when it answers this request."""
        try:
            ev = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        if isinstance(ev, dict) and ev.get("id") == self.rid and ev.get("kind") in ("command_accepted",
                                                                                     "command_refused"):
            self.outcome.append(ev)
            self.got.set()


def _result(rig_name: str, command: str, key: str, rid: str, matched: bool, ev: dict[str, Any] | None,
            outcome_timeout: float) -> CommandResult:
    """The command's outcome from whether a rig listened (``matched``) and its answer ``ev``."""
    if not matched and ev is None:
        res = Outcome.NO_RIG
    elif ev is None:
        res = Outcome.NO_ANSWER
    else:
        res = Outcome.ACCEPTED if ev.get("kind") == "command_accepted" else Outcome.REFUSED
    why = ev.get("reason") if ev is not None and res is Outcome.REFUSED else None
    st = ev.get("state") if ev is not None else None
    return CommandResult(rig=rig_name, command=command, key=key, request_id=rid, outcome=res,
                         reason=str(why) if why is not None else None, state=str(st) if st is not None else None,
                         event=ev, timeout_s=outcome_timeout)
