"""MCAP constants and the numpy layout of one Message record, shared by writer and reader."""

from __future__ import annotations

import json
from typing import Final

import numpy as np

from puncture_rt.recording.schema import CDR_HEADER, SAMPLE_DTYPE, cdr_string

SAMPLE_TOPIC: Final = "/puncture/sample"
EVENT_TOPIC: Final = "/puncture/event"
EVENT_SCHEMA_NAME: Final = "puncture_rt/msg/Event"
PROFILE: Final = "ros2"
MCAP_MAGIC: Final = b"\x89MCAP0\r\n"

#: JSON schema of ``/puncture/event`` messages.
EVENT_JSONSCHEMA: Final[str] = json.dumps(
    {
        "title": EVENT_SCHEMA_NAME,
        "type": "object",
        "properties": {
            "t_ns": {"type": "integer", "description": "event time, ns since run start"},
            "seq": {"type": "integer", "description": "tick index at the event"},
            "kind": {"type": "string", "description": "event kind, e.g. 'transition', 'fault'"},
            "detail": {"type": "object", "description": "free-form detail"},
        },
        "required": ["t_ns", "seq", "kind", "detail"],
    },
    indent=None,
)

MSG_OPCODE: Final = 0x05
REC_SIZE: Final = SAMPLE_DTYPE.itemsize


class PhaseLayout:
    """Precomputed message layout for one phase name (dtype and a filled template)."""

    __slots__ = ("dtype", "template")

    def __init__(self, name: str, channel_id: int) -> None:
        encoded = cdr_string(name)
        # one MCAP Message record: opcode, length, channel_id, sequence, log/publish time, data
        self.dtype = np.dtype([
            ("opcode", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
            ("log_time", "<u8"), ("publish_time", "<u8"), ("cdr_header", f"V{len(CDR_HEADER)}"),
            ("record", f"V{REC_SIZE}"), ("phase_name", f"V{len(encoded)}"),
        ])
        tmpl = np.zeros(1, dtype=self.dtype)
        tmpl["opcode"] = MSG_OPCODE
        tmpl["length"] = self.dtype.itemsize - 9
        tmpl["channel"] = channel_id
        tmpl["cdr_header"] = np.void(CDR_HEADER)
        tmpl["phase_name"] = np.void(encoded)
        self.template = tmpl
