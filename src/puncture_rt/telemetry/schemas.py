"""JSON Schemas (draft 2020-12) of the telemetry payloads, the single source of docs/schemas/.

``python -m puncture_rt.telemetry.schemas docs/schemas`` rewrites the files;
``tests/test_telemetry_schemas.py`` fails when they differ from these and checks real
payloads of a ``run`` against them. The Foxglove bridge names its status and event
channels with the same schemas.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Final

from puncture_rt.config import laws
from puncture_rt.telemetry.status import STATE_NAMES

_ID: Final = "https://puncture-rt.example/schemas/"
_NUM_OR_NULL: Final = {"type": ["number", "null"]}
_STATE: Final = {"type": "string", "description": "lifecycle state: " + ", ".join(STATE_NAMES),
                 "pattern": "^(" + "|".join(STATE_NAMES) + r"|state_\d+)$"}


#: the controller field's description: the package's laws from the registry (config.laws); a plugin's
#: law is any other registered name (left out here, so the documents do not depend on what is installed)
_CONTROLLERS: Final = ("a registered law (config.laws): " + ", ".join(x.name for x in laws.laws() if x.builtin)
                       + ", or a plugin's")


def _obj(props: dict[str, Any], required: list[str] | None = None, *, extra: bool = False,
         title: str | None = None, description: str | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "object"}
    if title:
        out["title"] = title
    if description:
        out["description"] = description
    out["properties"] = props
    out["required"] = list(props) if required is None else required
    out["additionalProperties"] = extra
    return out


STATUS_SCHEMA: Final[dict[str, Any]] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": _ID + "status.schema.json",
    **_obj({
        "rig": {"type": "string", "description": "rig name (the key's <rig>)"},
        "wall_time_s": {"type": "number", "description": "when the status was sent, Unix time, s"},
        "source": {"enum": ["run", "replay"]},
        "state": _STATE,
        "controller": {"type": ["string", "null"], "description": _CONTROLLERS},
        "phase": {"type": ["string", "null"], "description": "scenario phase of the newest sample"},
        "phase_index": {"type": ["integer", "null"], "minimum": 0},
        "seq": {"type": ["integer", "null"], "minimum": 0, "description": "tick index of the newest sample"},
        "t_s": {**_NUM_OR_NULL, "description": "run time of the newest sample, s"},
        "samples": {"type": "integer", "minimum": 0, "description": "samples drained from the ring so far"},
        "force": {"oneOf": [{"type": "null"}, _obj({
            "f_un": {**_NUM_OR_NULL, "description": "measured force, µN"},
            "f_ref_un": {**_NUM_OR_NULL, "description": "desired force f_d, µN"},
            "error_un": {**_NUM_OR_NULL, "description": "f − f_d, µN"},
        })]},
        "position": {"oneOf": [{"type": "null"}, _obj({
            "x_um": {**_NUM_OR_NULL, "description": "measured position, µm"},
            "x_ref_um": {**_NUM_OR_NULL, "description": "desired position x_d, µm"},
            "error_um": {**_NUM_OR_NULL, "description": "x − x_d, µm"},
        })]},
        "u_v": {**_NUM_OR_NULL, "description": "piezo command of the newest sample, V"},
        "rmse": _obj({
            "force_un": {**_NUM_OR_NULL, "description": "running force RMSE over the running samples, µN"},
            "position_um": {**_NUM_OR_NULL, "description": "running position RMSE, µm"},
            "samples": {"type": "integer", "minimum": 0, "description": "running samples in the RMSE"},
        }),
        "loop": _obj({
            "rate_hz": _NUM_OR_NULL,
            "missed_deadlines": {"type": ["integer", "null"], "minimum": 0,
                                 "description": "deadlines skipped since start (from the samples' deadlines)"},
            "lateness_max_us": {"type": "number", "description": "largest tick lateness so far, µs"},
        }),
        "drops": _obj({
            "ring": {"type": "integer", "minimum": 0, "description": "samples lost to a full ring"},
            "telemetry_put_errors": {"type": "integer", "minimum": 0, "description": "failed Zenoh puts"},
        }),
        "fault": {"oneOf": [{"type": "null"}, _obj({
            "check": {"type": "string", "description": "supervisor check that tripped, e.g. force_limit"},
            "value": {"description": "the measured value (number, or null when not finite)"},
            "limit": {"description": "the limit it crossed"},
            "seq": {"type": ["integer", "null"]},
            "t_ns": {"type": ["integer", "null"]},
        })]},
        "final": {"type": "boolean", "description": "true once: the terminal status after the run ended"},
        "replay": _obj({"pass": {"type": "integer", "minimum": 0}, "speed": {"type": "number"}},
                       description="replay publish only"),
    }, required=["rig", "wall_time_s", "source", "state", "controller", "phase", "phase_index", "seq", "t_s",
                 "samples", "force", "position", "u_v", "rmse", "loop", "drops", "fault", "final"],
       title="puncture_rt/Status", description="puncture/<rig>/status, ~10 Hz, at once on a transition or fault"),
}

EVENT_SCHEMA: Final[dict[str, Any]] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": _ID + "event.schema.json",
    **_obj({
        "rig": {"type": "string"},
        "wall_time_s": {"type": "number", "description": "when the event was sent, Unix time, s"},
        "event_seq": {"type": "integer", "minimum": 1, "description": "1, 2, ... per publisher: a gap is a lost event"},
        "kind": {"type": "string", "description": "transition, fault, phase, phase_end, overrun, command_received, "
                                                  "command_accepted, command_refused, ..."},
        "t_ns": {"type": "integer", "description": "loop events: run time, ns"},
        "seq": {"type": "integer", "description": "loop events: tick index"},
        "from": {"type": ["string", "null"], "description": "transition: previous state; command: sender"},
        "to": {"type": "string", "description": "transition: new state"},
        "reason": {"type": ["string", "null"]},
        "command": {"type": ["string", "null"], "description": "transition: lifecycle command that caused it"},
        "check": {"type": "string", "description": "fault: the supervisor check"},
        "value": {"description": "fault: measured value"},
        "limit": {"description": "fault: limit crossed"},
        "cmd": {"type": "string", "description": "command events: stop, arm, start, recover"},
        "id": {"type": ["string", "null"], "description": "command events: the request id"},
        "state": {"type": ["string", "null"], "description": "command events: lifecycle state then"},
        "replay": {"type": "boolean", "description": "true for events sent by replay publish"},
        "detail": {"type": "object", "description": "detail fields whose names collide with the ones above"},
    }, required=["rig", "wall_time_s", "event_seq", "kind"], extra=True,
       title="puncture_rt/Event", description="puncture/<rig>/events: the recorded event, its detail fields "
                                              "flattened beside kind"),
}

INFO_SCHEMA: Final[dict[str, Any]] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": _ID + "info.schema.json",
    **_obj({
        "rig": {"type": "string"},
        "source": {"enum": ["run", "replay"]},
        "software": _obj({"software": {"const": "puncture-rt"}, "version": {"type": "string"},
                          "python": {"type": "string"}, "zenoh": {"type": "string"}}),
        "phase_names": {"type": "array", "items": {"type": "string"}},
        "config": {"type": "object", "description": "the resolved run + rig configuration"},
        "start_wall_s": {"type": "number"},
        "start_time_ns": {"type": "integer"},
        "start_time_iso": {"type": "string"},
        "clock": {"type": "string"},
        "file": {"type": "string", "description": "replay: the recording"},
        "speed": {"type": "number"}, "loop": {"type": "boolean"}, "truncated": {"type": "boolean"},
        "metadata": {"type": "object", "description": "replay: the recording's metadata"},
        "zid": {"type": "string", "description": "Zenoh id of the rig's session: the source_id of its samples"},
        "endpoints": {"type": "array", "items": {"type": "string"}, "description": "where the rig listens"},
        "status": {"type": ["object", "null"], "description": "the last status sent (puncture_rt/Status)"},
    }, required=["rig", "source", "software", "phase_names", "start_wall_s", "zid", "endpoints"], extra=True,
       title="puncture_rt/Info", description="reply of the puncture/<rig>/info queryable"),
}

SAMPLES_HEADER_SCHEMA: Final[dict[str, Any]] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": _ID + "samples-header.schema.json",
    **_obj({
        "v": {"const": 1},
        "first_seq": {"type": "integer", "minimum": 0},
        "count": {"type": "integer", "minimum": 1, "maximum": 4096},
        "itemsize": {"type": "integer", "minimum": 1},
        "dtype": {"type": "array", "items": {"type": "array", "prefixItems": [
            {"type": "string", "pattern": "^[a-z](?:_?[a-z0-9]+)*$"},
            {"enum": ["<u8", "<i8", "<f8", "|u1"]}], "minItems": 2, "maxItems": 2}},
        "phase_names": {"type": "array", "items": {"type": "string"}},
    }, title="puncture_rt/SamplesHeader",
       description="the JSON line before the raw records of a puncture/<rig>/samples batch"),
}

_CLIENT_DROPS: Final = _obj({
    "client": {"type": "integer", "minimum": 1, "description": "client number, in connection order"},
    "connected": {"type": "boolean"},
    "delivered_samples": {"type": "integer", "minimum": 0, "description": "samples handed to its socket"},
    "dropped": {"type": "integer", "minimum": 0, "description": "samples not sent to it (it read too slowly)"},
    "episodes": {"type": "integer", "minimum": 0, "description": "drop episodes so far"},
    "dropping": {"type": "boolean", "description": "a drop episode is going on"},
})

BRIDGE_STATUS_SCHEMA: Final[dict[str, Any]] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": _ID + "bridge-status.schema.json",
    **_obj({
        "wall_time_s": {"type": "number", "description": "when the status was sent, Unix time, s"},
        "uptime_s": {"type": "number", "minimum": 0, "description": "since the bridge started, s"},
        "rig": {"type": ["string", "null"], "description": "the rig followed (null: none seen yet)"},
        "backlog": {"type": "integer", "minimum": 1, "description": "data messages each client may have queued"},
        "sample_messages": {"type": "integer", "minimum": 0, "description": "samples forwarded"},
        "other_messages": {"type": "integer", "minimum": 0, "description": "status and events forwarded"},
        "runs": {"type": "integer", "minimum": 0, "description": "runs seen (each announced by a run_start event)"},
        "upstream_lost": {"type": "integer", "minimum": 0,
                          "description": "samples the bridge never received from the rig (seq gaps)"},
        "clients": {"type": "array", "items": _CLIENT_DROPS},
    }, title="puncture_rt/BridgeStatus",
       description="/puncture/bridge of the Foxglove bridge, once a second: each client's delivered and dropped samples"),
}

ALL: Final[dict[str, dict[str, Any]]] = {
    "status.schema.json": STATUS_SCHEMA,
    "event.schema.json": EVENT_SCHEMA,
    "info.schema.json": INFO_SCHEMA,
    "samples-header.schema.json": SAMPLES_HEADER_SCHEMA,
    "bridge-status.schema.json": BRIDGE_STATUS_SCHEMA,
}


def text(schema: dict[str, Any]) -> str:
    """The schema as the docs file holds it."""
    return json.dumps(schema, indent=2, ensure_ascii=False) + "\n"


def write(directory: str | Path) -> list[Path]:
    """Write every schema into ``directory``; returns the files written."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    out = []
    for name, schema in ALL.items():
        p = d / name
        p.write_text(text(schema), encoding="utf-8", newline="\n")
        out.append(p)
    return out


if __name__ == "__main__":  # python -m puncture_rt.telemetry.schemas docs/schemas
    for path in write(sys.argv[1] if len(sys.argv) > 1 else "docs/schemas"):
        print(path)
