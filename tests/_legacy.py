"""A recording in the version-1 layout (before the ROS 2 rename), written with the mcap library.

The old schema is copied here as it was: field names f_uN, f_ref_uN, u_V, u_raw_V, H_hat
and Xi, no comments, events as JSON with a JSON Schema, no schema_version in metadata.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.recording.schema import cdr_string

V1_FIELDS = (
    ("seq", "uint64"), ("t_ns", "int64"), ("lateness_ns", "int64"), ("t_s", "float64"), ("x_um", "float64"),
    ("f_uN", "float64"), ("x_ref_um", "float64"), ("f_ref_uN", "float64"), ("u_V", "float64"),
    ("u_raw_V", "float64"), ("s", "float64"), ("sigma", "float64"), ("k_hat", "float64"), ("H_hat", "float64"),
    ("Xi", "float64"), ("k_f", "float64"), ("phase", "uint8"), ("state", "uint8"), ("flags", "uint8"),
    ("pad", "uint8"),
)
V1_ROS2MSG = "\n".join(f"{t} {n}" for n, t in V1_FIELDS) + "\nstring phase_name\n"
V1_EVENT_JSONSCHEMA = json.dumps({
    "title": "puncture_rt/msg/Event", "type": "object",
    "properties": {"t_ns": {"type": "integer"}, "seq": {"type": "integer"}, "kind": {"type": "string"},
                   "detail": {"type": "object"}},
    "required": ["t_ns", "seq", "kind", "detail"],
})
V1_DTYPE = np.dtype([(n, {"uint64": "<u8", "int64": "<i8", "float64": "<f8", "uint8": "u1"}[t]) for n, t in V1_FIELDS])


def write_v1(path: Path, samples: np.ndarray, phase_names: list[str], events: list[dict], config: dict,
             t0_ns: int = 1_765_000_000_000_000_000) -> Path:
    """Write ``samples`` (current SAMPLE_DTYPE) as a version-1 file."""
    from mcap.writer import CompressionType, Writer

    old = samples.astype(SAMPLE_DTYPE).view(V1_DTYPE)  # same bytes, old names
    assert old.dtype.names is not None and "f_uN" in old.dtype.names
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="puncture-rt/0.1.0")
        sid = w.register_schema("puncture_rt/msg/Sample", "ros2msg", V1_ROS2MSG.encode())
        eid = w.register_schema("puncture_rt/msg/Event", "jsonschema", V1_EVENT_JSONSCHEMA.encode())
        sch = w.register_channel("/puncture/sample", "cdr", sid)
        ech = w.register_channel("/puncture/event", "json", eid)
        w.add_metadata("run", {"config": json.dumps(config), "software_version": json.dumps("0.1.0"),
                               "phase_names": json.dumps(phase_names), "start_time_ns": json.dumps(t0_ns)})
        for ev in events:
            t = t0_ns + int(ev["t_ns"])
            w.add_message(ech, t, json.dumps(ev).encode(), t, sequence=int(ev["seq"]))
        for rec in old:
            t = t0_ns + int(rec["t_ns"])
            data = b"\x00\x01\x00\x00" + rec.tobytes() + cdr_string(phase_names[int(rec["phase"])])
            w.add_message(sch, t, data, t, sequence=int(rec["seq"]) & 0xFFFFFFFF)
        w.add_metadata("summary", {"controller": json.dumps(config["run"]["controller"])})
        w.finish()
    return path
