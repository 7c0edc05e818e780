"""The telemetry payloads as pydantic models: the one source of their JSON Schemas.

``puncture/<rig>/status``, ``/events``, ``/info``, ``/cmd/<name>`` and the header line of a
``/samples`` batch are JSON; each has a model here. :mod:`puncture_rt.telemetry.schemas`
generates docs/schemas/ from them (``puncture-rt config schema --out docs/schemas``), and
``tests/test_telemetry_schemas.py`` validates every payload of a real ``run`` against both
the generated documents and these models. The code that builds the payloads (status.py,
payloads.py, commands.py, session.py) stays a plain dict builder: a model instance per
10 Hz status would buy nothing on the wire.

``seq`` is one type everywhere: a tick index, an unsigned 64-bit integer (``uint64`` in the
recorded ``puncture_rt/msg/Sample`` and ``Event``, ``minimum: 0`` here).
"""

from __future__ import annotations

from typing import Annotated, Any, Final, Literal

from pydantic import BaseModel, ConfigDict, Field

from puncture_rt.config import laws
from puncture_rt.core.lifecycle import STATE_NAMES

#: the default of an optional key that, when present, is never null (absent is how a payload leaves
#: it out); typed Any so that ``x: int = Field(ABSENT)`` says "int when given" to mypy and pydantic
ABSENT: Final[Any] = None
#: a tick index, as the recordings store it (uint64)
SEQ_MAX: Final = 2**64 - 1

_STATE_PATTERN: Final = "^(" + "|".join(STATE_NAMES) + r"|state_\d+)$"
#: the controller field's description: the package's laws from the registry (config.laws); a plugin's
#: law is any other registered name (left out here, so the documents do not depend on what is installed)
_CONTROLLERS: Final = ("a registered law (config.laws): " + ", ".join(x.name for x in laws.laws() if x.builtin)
                       + ", or a plugin's")
_FIELD_NAME: Final = "^[a-z](?:_?[a-z0-9]+)*$"


class _Closed(BaseModel):
    """A payload object with a fixed set of keys."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class _Open(BaseModel):
    """A payload object that may carry more keys than it names (why: see each subclass)."""

    model_config = ConfigDict(extra="allow", frozen=True)


def _seq(description: str) -> Any:
    return Field(ge=0, le=SEQ_MAX, description=description)


# --- status -----------------------------------------------------------------------------------

class Force(_Closed):
    """Force of the newest sample."""

    f_un: float | None = Field(description="measured force, µN")
    f_ref_un: float | None = Field(description="desired force f_d, µN")
    error_un: float | None = Field(description="f − f_d, µN")


class Position(_Closed):
    """Position of the newest sample."""

    x_um: float | None = Field(description="measured position, µm")
    x_ref_um: float | None = Field(description="desired position x_d, µm")
    error_um: float | None = Field(description="x − x_d, µm")


class Rmse(_Closed):
    """Running RMSE over the samples in state running."""

    force_un: float | None = Field(description="running force RMSE over the running samples, µN")
    position_um: float | None = Field(description="running position RMSE, µm")
    samples: int = Field(ge=0, description="running samples in the RMSE")


class Loop(_Closed):
    """Loop timing seen in the samples."""

    rate_hz: float | None = Field(description="loop rate, Hz")
    missed_deadlines: int | None = Field(ge=0, description="deadlines skipped since start (from the samples' "
                                                           "deadlines)")
    lateness_max_us: float = Field(description="largest tick lateness so far, µs")


class Drops(_Closed):
    """What was lost on the way."""

    ring: int = Field(ge=0, description="samples lost to a full ring")
    telemetry_put_errors: int = Field(ge=0, description="failed Zenoh puts")


class FaultStatus(_Closed):
    """The fault that stopped the run (kept in every later status)."""

    check: str = Field(description="supervisor check that tripped, e.g. force_limit")
    value: Any = Field(description="the measured value (number, or null when not finite)")
    limit: Any = Field(description="the limit it crossed")
    seq: int | None = Field(ge=0, le=SEQ_MAX, description="tick index of the fault")
    t_ns: int | None = Field(description="run time of the fault, ns")


class ReplayProgress(_Closed):
    """Replay publish only."""

    pass_: int = Field(alias="pass", ge=0, description="pass over the file (with --loop)")
    speed: float = Field(description="replay speed, × real time")


class Status(_Closed):
    """puncture/<rig>/status, ~10 Hz, at once on a transition or fault."""

    model_config = ConfigDict(extra="forbid", frozen=True, title="puncture_rt/Status")

    rig: str = Field(description="rig name (the key's <rig>)")
    wall_time_s: float = Field(description="when the status was sent, Unix time, s")
    source: Literal["run", "replay"]
    state: str = Field(pattern=_STATE_PATTERN, description="lifecycle state: " + ", ".join(STATE_NAMES))
    controller: str | None = Field(description=_CONTROLLERS)
    phase: str | None = Field(description="scenario phase of the newest sample")
    phase_index: int | None = Field(ge=0, description="index of that phase")
    seq: int | None = _seq("tick index of the newest sample")
    t_s: float | None = Field(description="run time of the newest sample, s")
    samples: int = Field(ge=0, description="samples drained from the ring so far")
    force: Force | None
    position: Position | None
    u_v: float | None = Field(description="piezo command of the newest sample, V")
    rmse: Rmse
    loop: Loop
    drops: Drops
    fault: FaultStatus | None
    final: bool = Field(description="true once: the terminal status after the run ended")
    replay: ReplayProgress | None = None


# --- events -----------------------------------------------------------------------------------

class Event(_Open):
    """puncture/<rig>/events: the recorded event, its detail fields flattened beside kind.

    Open (``extra="allow"``) because a kind's detail fields are its own: they sit beside
    ``kind`` on the wire, and a plugin's or a newer version's kinds bring new ones.
    """

    model_config = ConfigDict(extra="allow", frozen=True, title="puncture_rt/Event")

    rig: str = Field(description="rig name")
    wall_time_s: float = Field(description="when the event was sent, Unix time, s")
    event_seq: int = Field(ge=1, description="1, 2, ... per publisher: a gap is a lost event")
    kind: str = Field(description="transition, fault, phase, phase_end, overrun, command_received, "
                                  "command_accepted, command_refused, ...")
    t_ns: int = Field(ABSENT, description="loop events: run time, ns")
    seq: int = Field(ABSENT, ge=0, le=SEQ_MAX, description="loop events: tick index")
    from_: str | None = Field(ABSENT, alias="from", description="transition: previous state; command: sender")
    to: str = Field(ABSENT, description="transition: new state")
    reason: str | None = Field(ABSENT, description="why (transition, refusal)")
    command: str | None = Field(ABSENT, description="transition: lifecycle command that caused it")
    check: str = Field(ABSENT, description="fault: the supervisor check")
    value: Any = Field(ABSENT, description="fault: measured value")
    limit: Any = Field(ABSENT, description="fault: limit crossed")
    cmd: str = Field(ABSENT, description="command events: stop, arm, start, recover, set")
    id: str | None = Field(ABSENT, description="command events: the request id")
    state: str | None = Field(ABSENT, description="command events: lifecycle state then")
    replay: bool = Field(ABSENT, description="true for events sent by replay publish")
    detail: dict[str, Any] = Field(ABSENT, description="detail fields whose names collide with the ones above")


# --- info -------------------------------------------------------------------------------------

class Software(_Closed):
    """What sent the payloads."""

    software: Literal["puncture-rt"]
    version: str
    python: str
    zenoh: str


class Info(_Open):
    """Reply of the puncture/<rig>/info queryable.

    Open because a replay adds its recording's fields and a run may add its own.
    """

    model_config = ConfigDict(extra="allow", frozen=True, title="puncture_rt/Info")

    rig: str = Field(description="rig name")
    source: Literal["run", "replay"]
    software: Software
    phase_names: list[str] = Field(description="the scenario's phase names, indexed by a sample's phase")
    config: dict[str, Any] = Field(ABSENT, description="the resolved run + rig configuration")
    start_wall_s: float = Field(description="run start, Unix time, s")
    start_time_ns: int = Field(ABSENT, description="run start, ns since the Unix epoch")
    start_time_iso: str = Field(ABSENT, description="run start, ISO 8601 UTC")
    clock: str = Field(ABSENT, description="the loop's clock")
    file: str = Field(ABSENT, description="replay: the recording")
    speed: float = Field(ABSENT, description="replay: speed, × real time")
    loop: bool = Field(ABSENT, description="replay: --loop")
    truncated: bool = Field(ABSENT, description="replay: the recording was not closed")
    metadata: dict[str, Any] = Field(ABSENT, description="replay: the recording's metadata")
    zid: str = Field(description="Zenoh id of the rig's session: the source_id of its samples")
    endpoints: list[str] = Field(description="where the rig listens")
    status: dict[str, Any] | None = Field(ABSENT, description="the last status sent (puncture_rt/Status)")


# --- commands ---------------------------------------------------------------------------------

class Command(_Closed):
    """A put on puncture/<rig>/cmd/<stop|arm|start|recover|set>: empty, or this object.

    Strings are at most 512 characters (telemetry.commands.MAX_FIELD_CHARS); the payload
    at most 4096 bytes.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, title="puncture_rt/Command")

    cmd: str = Field(ABSENT, max_length=512, description="must match the key's command if given")
    id: str = Field(ABSENT, max_length=512, description="request id, echoed in the outcome event")
    from_: str = Field(ABSENT, alias="from", max_length=512, description="sender (informational)")
    reason: str = Field(ABSENT, max_length=512, description="free text")
    set: str = Field(ABSENT, max_length=512, description="cmd/set: one gain assignment, e.g. gains.k1=20")


# --- samples ----------------------------------------------------------------------------------

class SamplesHeader(_Closed):
    """The JSON line before the raw records of a puncture/<rig>/samples batch."""

    model_config = ConfigDict(extra="forbid", frozen=True, title="puncture_rt/SamplesHeader")

    v: Literal[1] = Field(description="header version")
    first_seq: int = _seq("tick index of the first record")
    count: int = Field(ge=1, le=4096, description="records in the batch")
    itemsize: int = Field(ge=1, description="bytes per record (the stride)")
    dtype: list[tuple[Annotated[str, Field(pattern=_FIELD_NAME)], Literal["<u8", "<i8", "<f8", "|u1"]]] = Field(
        description="(name, numpy type) of each field, in order (the records may end in padding: "
                    "itemsize is the stride)")
    phase_names: list[str] = Field(description="phase names, indexed by a record's phase")


# --- Foxglove bridge --------------------------------------------------------------------------

class ClientDrops(_Closed):
    """One Foxglove client of the bridge."""

    client: int = Field(ge=1, description="client number, in connection order")
    connected: bool = Field(description="still connected")
    delivered_samples: int = Field(ge=0, description="samples handed to its socket")
    dropped: int = Field(ge=0, description="samples not sent to it (it read too slowly)")
    episodes: int = Field(ge=0, description="drop episodes so far")
    dropping: bool = Field(description="a drop episode is going on")


class BridgeStatus(_Closed):
    """/puncture/bridge of the Foxglove bridge, once a second: each client's delivered and dropped samples."""

    model_config = ConfigDict(extra="forbid", frozen=True, title="puncture_rt/BridgeStatus")

    wall_time_s: float = Field(description="when the status was sent, Unix time, s")
    uptime_s: float = Field(ge=0, description="since the bridge started, s")
    rig: str | None = Field(description="the rig followed (null: none seen yet)")
    backlog: int = Field(ge=1, description="data messages each client may have queued")
    sample_messages: int = Field(ge=0, description="samples forwarded")
    other_messages: int = Field(ge=0, description="status and events forwarded")
    runs: int = Field(ge=0, description="runs seen (each announced by a run_start event)")
    upstream_lost: int = Field(ge=0, description="samples the bridge never received from the rig (seq gaps)")
    clients: list[ClientDrops] = Field(description="every client so far")
