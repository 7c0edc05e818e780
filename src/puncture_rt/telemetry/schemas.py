"""JSON Schemas (draft 2020-12) generated from the pydantic models: the one source of docs/schemas/.

Every document comes from a model: the telemetry payloads of :mod:`puncture_rt.telemetry.wire`
(status, event, info, command, the samples batch's header) and the run and rig files of
:mod:`puncture_rt.config`. ``puncture-rt config schema --out docs/schemas`` rewrites the
files and ``puncture-rt config schema --kind status`` prints one;
``tests/test_telemetry_schemas.py`` fails when a committed file differs from what the
models generate. The Foxglove bridge names its status channels with :data:`STATUS_SCHEMA` and
:data:`BRIDGE_STATUS_SCHEMA`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Final

from pydantic import BaseModel
from pydantic.json_schema import GenerateJsonSchema

from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import RunConfig
from puncture_rt.core.output import write_text
from puncture_rt.telemetry import wire

_ID: Final = "https://puncture-rt.example/schemas/"
_DRAFT: Final = "https://json-schema.org/draft/2020-12/schema"

#: document name (``<kind>.schema.json``) -> the model it is generated from
MODELS: Final[dict[str, type[BaseModel]]] = {
    "status": wire.Status,
    "event": wire.Event,
    "info": wire.Info,
    "command": wire.Command,
    "samples-header": wire.SamplesHeader,
    "bridge-status": wire.BridgeStatus,
    "run": RunConfig,
    "rig": RigConfig,
}


class _Generator(GenerateJsonSchema):
    """pydantic's generator without a title per property (the names say it) or ``default: null``
    on an optional key (absent is how the payloads leave it out)."""

    def field_title_should_be_set(self, schema: Any) -> bool:
        return False

    def default_schema(self, schema: Any) -> Any:
        out = super().default_schema(schema)
        if out.get("default", 0) is None:
            del out["default"]
        return out


def schema_of(kind: str) -> dict[str, Any]:
    """The JSON Schema of one document.

    Parameters
    ----------
    kind
        A key of :data:`MODELS` (``status``, ``event``, ..., ``run``, ``rig``).

    Raises
    ------
    KeyError
        ``kind`` is not one of them.
    """
    body = MODELS[kind].model_json_schema(by_alias=True, schema_generator=_Generator, mode="validation")
    return {"$schema": _DRAFT, "$id": f"{_ID}{kind}.schema.json", **body}


def file_name(kind: str) -> str:
    """The document's file name under docs/schemas/."""
    return f"{kind}.schema.json"


def text(schema: dict[str, Any]) -> str:
    """The schema as the docs file holds it."""
    return json.dumps(schema, indent=2, ensure_ascii=False) + "\n"


def write(directory: str | Path) -> list[Path]:
    """Write every document into ``directory`` (replacing what is there); returns the files written."""
    d = Path(directory)
    out = []
    for kind in MODELS:
        p = d / file_name(kind)
        write_text(p, text(schema_of(kind)), force=True)
        out.append(p)
    return out


#: the documents as dicts, by file name
ALL: Final[dict[str, dict[str, Any]]] = {file_name(k): schema_of(k) for k in MODELS}
STATUS_SCHEMA: Final[dict[str, Any]] = ALL["status.schema.json"]
EVENT_SCHEMA: Final[dict[str, Any]] = ALL["event.schema.json"]
INFO_SCHEMA: Final[dict[str, Any]] = ALL["info.schema.json"]
COMMAND_SCHEMA: Final[dict[str, Any]] = ALL["command.schema.json"]
SAMPLES_HEADER_SCHEMA: Final[dict[str, Any]] = ALL["samples-header.schema.json"]
BRIDGE_STATUS_SCHEMA: Final[dict[str, Any]] = ALL["bridge-status.schema.json"]
