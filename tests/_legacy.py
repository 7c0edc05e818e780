"""Recordings in older layouts, written with the mcap library.

Version 1 (before the ROS 2 rename), copied here as it was: field names f_uN, f_ref_uN, u_V,
u_raw_V, H_hat and Xi, no comments, events as JSON with a JSON Schema, no schema_version in
metadata. Version 2 (up to issue 22): ROS 2 names, the padding byte named ``uint8 pad`` in the
Sample ``.msg`` and the Event's ``seq`` int64; its two ``.msg`` texts are copied verbatim from
the writer of that version.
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


V2_ROS2MSG = (
    '# puncture_rt/msg/Sample, schema version 2: one loop tick of puncture-rt\n'
    'uint64 seq         # tick index since start\n'
    'int64 t_ns         # sample time, ns since start (monotonic)\n'
    'int64 lateness_ns  # tick start minus its deadline, ns (0 in lockstep)\n'
    'float64 t_s        # sample time, s since start\n'
    'float64 x_um       # measured position fed to the controller, µm\n'
    'float64 f_un       # measured force fed to the controller, µN\n'
    'float64 x_ref_um   # desired position x_d, µm\n'
    'float64 f_ref_un   # desired force f_d, µN\n'
    'float64 u_v        # command written (after limits), piezo V\n'
    'float64 u_raw_v    # controller output before limits, V\n'
    'float64 s          # sliding variable s\n'
    'float64 sigma      # σ (ARETDIC) or z (others) or ė_p (TDIC)\n'
    'float64 k_hat      # adaptive gain k̂, µm/s²\n'
    'float64 h_hat      # TDE estimate Ĥ, µm/s²\n'
    'float64 xi         # Ξ(t−Δt) = Ĥ − Ĥ(t−Δt), µm/s²\n'
    'float64 k_f        # force-error weight in force\n'
    'uint8 phase        # phase index (names in metadata)\n'
    'uint8 state        # lifecycle state (puncture_rt.core.lifecycle.State)\n'
    'uint8 flags        # bit0 x_valid, bit1 f_valid, bit2 read_error, bit3 write_error, bit4 limited\n'
    'uint8 pad          # reserved, 0\n'
    'string phase_name  # phase name (same as phase, for viewers)\n'
)
V2_EVENT_ROS2MSG = (
    '# puncture_rt/msg/Event, schema version 2: a lifecycle event of puncture-rt\n'
    'int64 t_ns          # event time, ns since run start (monotonic)\n'
    'int64 seq           # tick index at the event\n'
    'string kind         # event kind: transition, fault, phase_end, overrun, ...\n'
    'string detail_json  # the event\'s detail as a JSON object, e.g. {"from":"armed","to":"running"}\n'
)


def _v2_event_cdr(t_ns: int, seq: int, kind: str, detail: dict) -> bytes:
    body = int(t_ns).to_bytes(8, "little", signed=True) + int(seq).to_bytes(8, "little", signed=True)
    body += cdr_string(kind)
    body += b"\x00" * (-len(body) % 4)
    return b"\x00\x01\x00\x00" + body + cdr_string(json.dumps(detail, separators=(",", ":")))


def write_v2(path: Path, samples: np.ndarray, phase_names: list[str], events: list[dict], config: dict,
             t0_ns: int = 1_765_000_000_000_000_000) -> Path:
    """Write ``samples`` (SAMPLE_DTYPE) and ``events`` as a version-2 file (pad in the .msg, int64 event seq)."""
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="puncture-rt/0.2.0")
        sid = w.register_schema("puncture_rt/msg/Sample", "ros2msg", V2_ROS2MSG.encode())
        eid = w.register_schema("puncture_rt/msg/Event", "ros2msg", V2_EVENT_ROS2MSG.encode())
        sch = w.register_channel("/puncture/sample", "cdr", sid)
        ech = w.register_channel("/puncture/event", "cdr", eid)
        w.add_metadata("run", {"config": json.dumps(config), "software_version": json.dumps("0.2.0"),
                               "schema_version": json.dumps(2), "phase_names": json.dumps(phase_names),
                               "start_time_ns": json.dumps(t0_ns)})
        for i, ev in enumerate(events):
            t = t0_ns + int(ev["t_ns"])
            w.add_message(ech, t, _v2_event_cdr(ev["t_ns"], ev["seq"], ev["kind"], ev["detail"]), t, sequence=i)
        for rec in samples.astype(SAMPLE_DTYPE):
            t = t0_ns + int(rec["t_ns"])
            data = b"\x00\x01\x00\x00" + rec.tobytes() + cdr_string(phase_names[int(rec["phase"])])
            w.add_message(sch, t, data, t, sequence=int(rec["seq"]) & 0xFFFFFFFF)
        w.add_metadata("summary", {"controller": json.dumps(config["run"]["controller"])})
        w.finish()
    return path
