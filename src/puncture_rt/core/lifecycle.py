"""The run lifecycle: configured → armed → running → stopping → finished, or fault (latched)."""

from __future__ import annotations

from enum import Enum, IntEnum

from puncture_rt.core.errors import LifecycleError


class State(IntEnum):
    """Lifecycle state; the value is recorded with every sample."""

    CONFIGURED = 0
    ARMED = 1
    RUNNING = 2
    STOPPING = 3
    FINISHED = 4
    FAULT = 5


#: Lowercase names of the states, by value: what telemetry, events and replay show.
STATE_NAMES: tuple[str, ...] = tuple(st.name.lower() for st in State)


def state_name(value: int) -> str:
    """Name of a lifecycle state value (``"state_7"`` if unknown, e.g. from a damaged file)."""
    return STATE_NAMES[value] if 0 <= value < len(STATE_NAMES) else f"state_{value}"


class Command(str, Enum):
    """Lifecycle commands (local or remote): the one command set.

    The value is the name on the wire (the Zenoh key ``puncture/<rig>/cmd/<name>``);
    :attr:`code` is the integer the shared-memory ring carries (0: never sent, internal).
    """

    ARM = "arm"
    START = "start"
    STOP = "stop"
    RECOVER = "recover"
    FINISH = "finish"  # internal: the stop ramp reached the safe voltage
    TRIP = "trip"      # internal: the supervisor found a fault
    SET = "set"        # remote, not a transition: a live gain change (service.gains)

    @property
    def code(self) -> int:
        """Wire code in the ring's command mailbox and stop slot (0: internal, never sent)."""
        return _CODES.get(self, 0)

    @property
    def remote(self) -> bool:
        """Whether a remote operator may send it."""
        return self in _CODES


#: Wire codes of the remote commands (the ring's mailbox; stop also has the STOP_REQ slot).
_CODES: dict[Command, int] = {Command.STOP: 1, Command.ARM: 2, Command.START: 3, Command.RECOVER: 4, Command.SET: 5}
#: The commands a remote operator may send, in wire-code order.
REMOTE_COMMANDS: tuple[Command, ...] = tuple(sorted(_CODES, key=_CODES.__getitem__))
_BY_CODE: dict[int, Command] = {code: cmd for cmd, code in _CODES.items()}


def command_from_code(code: int) -> Command | None:
    """The remote command of a wire code, or None for an unknown code."""
    return _BY_CODE.get(code)


_TRANSITIONS: dict[tuple[State, Command], State] = {
    (State.CONFIGURED, Command.ARM): State.ARMED,
    (State.ARMED, Command.START): State.RUNNING,
    (State.ARMED, Command.STOP): State.FINISHED,
    (State.RUNNING, Command.STOP): State.STOPPING,
    (State.STOPPING, Command.FINISH): State.FINISHED,
    (State.FAULT, Command.RECOVER): State.ARMED,
    (State.ARMED, Command.TRIP): State.FAULT,
    (State.RUNNING, Command.TRIP): State.FAULT,
    (State.STOPPING, Command.TRIP): State.FAULT,
}


class Lifecycle:
    """A small state machine; every accepted transition is returned so it can be recorded."""

    __slots__ = ("state",)

    def __init__(self) -> None:
        self.state = State.CONFIGURED

    def allowed(self, command: Command) -> bool:
        """Whether ``command`` is valid in the current state."""
        return (self.state, command) in _TRANSITIONS

    def apply(self, command: Command) -> tuple[State, State]:
        """Apply ``command``; return (old, new). Raises LifecycleError when out of order."""
        new = _TRANSITIONS.get((self.state, command))
        if new is None:
            raise LifecycleError(command=command.value, state=self.state.name.lower())
        old = self.state
        self.state = new
        return old, new
