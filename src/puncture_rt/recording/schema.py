"""The sample record, defined once.

One numpy structured dtype gives the shared-memory ring's record, the MCAP message
(ROS 2 ``.msg`` schema, CDR encoded) and the Zenoh batch layout.

CDR of a struct of fixed-size primitives is a 4-byte encapsulation header followed by
the fields in order, each aligned to its own size relative to the end of the header.
The dtype below is laid out so that its packed bytes *are* that CDR body: 8-byte fields
first, then 1-byte fields, and then the phase name as a CDR string (uint32 length
including the NUL, the bytes, NUL), which is appended per message.
"""

from __future__ import annotations

from typing import Final

import numpy as np

#: (name, numpy type, ROS 2 type, unit/description)
FIELDS: Final[tuple[tuple[str, str, str, str], ...]] = (
    ("seq", "<u8", "uint64", "tick index since start"),
    ("t_ns", "<i8", "int64", "sample time, ns since start (monotonic)"),
    ("lateness_ns", "<i8", "int64", "tick start minus its deadline, ns (0 in lockstep)"),
    ("t_s", "<f8", "float64", "sample time, s since start"),
    ("x_um", "<f8", "float64", "measured position fed to the controller, µm"),
    ("f_un", "<f8", "float64", "measured force fed to the controller, µN"),
    ("x_ref_um", "<f8", "float64", "desired position x_d, µm"),
    ("f_ref_un", "<f8", "float64", "desired force f_d, µN"),
    ("u_v", "<f8", "float64", "command written (after limits), piezo V"),
    ("u_raw_v", "<f8", "float64", "controller output before limits, V"),
    ("s", "<f8", "float64", "sliding variable s"),
    ("sigma", "<f8", "float64", "σ (ARETDIC) or z (others) or ė_p (TDIC)"),
    ("k_hat", "<f8", "float64", "adaptive gain k̂, µm/s²"),
    ("h_hat", "<f8", "float64", "TDE estimate Ĥ, µm/s²"),
    ("xi", "<f8", "float64", "Ξ(t−Δt) = Ĥ − Ĥ(t−Δt), µm/s²"),
    ("k_f", "<f8", "float64", "force-error weight in force"),
    ("phase", "u1", "uint8", "phase index (names in metadata)"),
    ("state", "u1", "uint8", "lifecycle state (puncture_rt.loop.lifecycle.State)"),
    ("flags", "u1", "uint8", "bit0 x_valid, bit1 f_valid, bit2 read_error, bit3 write_error, bit4 limited"),
    ("pad", "u1", "uint8", "reserved, 0"),
)

SAMPLE_DTYPE: Final[np.dtype] = np.dtype([(n, t) for n, t, _, _ in FIELDS])
FIELD_NAMES: Final[tuple[str, ...]] = tuple(n for n, _, _, _ in FIELDS)

FLAG_X_VALID: Final = 1
FLAG_F_VALID: Final = 2
FLAG_READ_ERROR: Final = 4
FLAG_WRITE_ERROR: Final = 8
FLAG_LIMITED: Final = 16

#: ROS 2 message definition of ``puncture_rt/msg/Sample`` (what Foxglove and `mcap cat` decode).
SCHEMA_NAME: Final = "puncture_rt/msg/Sample"
ROS2MSG: Final[str] = "\n".join(f"{rt} {n}" for n, _, rt, _ in FIELDS) + "\nstring phase_name\n"

CDR_HEADER: Final = b"\x00\x01\x00\x00"  # CDR little-endian, no options


def _check_layout() -> None:
    # The packed numpy layout must equal CDR alignment; fail at import if someone reorders.
    off = 0
    fields = SAMPLE_DTYPE.fields
    assert fields is not None
    for name, _, _, _ in FIELDS:
        size = fields[name][0].itemsize
        off = (off + size - 1) // size * size
        if fields[name][1] != off:
            raise AssertionError(f"sample field {name} breaks CDR alignment")
        off += size
    if SAMPLE_DTYPE.itemsize % 4:
        raise AssertionError("sample record must end 4-byte aligned for the trailing string")


_check_layout()


def cdr_string(text: str) -> bytes:
    """CDR encoding of a string field: uint32 length (with NUL), UTF-8 bytes, NUL."""
    raw = text.encode()
    return (len(raw) + 1).to_bytes(4, "little") + raw + b"\x00"


def encode_cdr(records: np.ndarray, phase_names: list[str]) -> list[bytes]:
    """Encode a block of records as one CDR message each."""
    suffix = [cdr_string(n) for n in phase_names]
    buf = records.tobytes()
    size = SAMPLE_DTYPE.itemsize
    phases = records["phase"].tolist()
    return [CDR_HEADER + buf[i * size:(i + 1) * size] + suffix[ph] for i, ph in enumerate(phases)]


def decode_cdr(data: bytes | memoryview) -> tuple[np.void, str]:
    """Decode one CDR message into (record, phase name)."""
    size = SAMPLE_DTYPE.itemsize
    body = memoryview(data)[4:]
    rec = np.frombuffer(body[:size], dtype=SAMPLE_DTYPE)[0]
    n = int.from_bytes(body[size:size + 4], "little")
    name = bytes(body[size + 4:size + 4 + n - 1]).decode()
    return rec, name
