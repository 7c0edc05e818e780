"""The sample record and the event message, defined once.

One numpy structured dtype gives the shared-memory ring's record, the MCAP message
(ROS 2 ``.msg`` schema, CDR encoded) and the Zenoh batch layout. Field names follow
ROS 2's rule ``^[a-z](?:_?[a-z0-9]+)*$``; each field's unit is in its name's suffix
(``_un`` µN, ``_um`` µm, ``_v`` V, ``_ns``, ``_s``) and, spelled out, in the ``.msg``
comment generated from :data:`FIELDS`.

CDR of a struct of fixed-size primitives is a 4-byte encapsulation header followed by
the fields in order, each aligned to its own size relative to the end of the header.
The dtype below is laid out so that its packed bytes *are* that CDR body: 8-byte fields
first, then 1-byte fields, and then the phase name as a CDR string (uint32 length
including the NUL, the bytes, NUL), which is appended per message.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from puncture_rt.core.sample import FIELD_NAMES, FIELDS, HIDDEN_FIELDS, LEGACY_NAMES, SAMPLE_DTYPE, SCHEMA_VERSION

#: the fields of the ``.msg`` (the layout padding is CDR's own, not a field)
MSG_FIELDS: Final = tuple(f for f in FIELDS if f[0] not in HIDDEN_FIELDS)


def _msg_names(msg_text: str) -> list[str]:
    """The field names of a ``.msg`` text, in order."""
    names = []
    for line in msg_text.splitlines():
        code = line.split("#", 1)[0].split()
        if len(code) >= 2:
            names.append(code[1])
    return names


def sample_schema_version(msg_text: str) -> int:
    """The version of a recorded ``puncture_rt/msg/Sample`` definition (1, 2 or 3).

    Parameters
    ----------
    msg_text
        The ``.msg`` text from the file's Schema record.

    Raises
    ------
    ValueError
        The fields are none of those versions' (another layout).
    """
    names = _msg_names(msg_text)
    if names == [n for n, _, _, _ in MSG_FIELDS] + ["phase_name"]:
        return SCHEMA_VERSION
    with_pad = [*FIELD_NAMES, "phase_name"]  # versions 1 and 2 named the padding byte
    if names == with_pad:
        return 2
    if [LEGACY_NAMES.get(n, n) for n in names] == with_pad and any(n in LEGACY_NAMES for n in names):
        return 1
    raise ValueError(f"unknown sample fields {names[:4]}... (expected {with_pad[:4]}...)")


def event_seq_signed(msg_text: str) -> bool:
    """Whether a recorded ``puncture_rt/msg/Event`` definition has the int64 ``seq`` of version 2."""
    for line in msg_text.splitlines():
        code = line.split("#", 1)[0].split()
        if len(code) >= 2 and code[1] == "seq":
            return code[0] == "int64"
    return False


def _msg_text(title: str, fields: list[tuple[str, str, str]]) -> str:
    """A ROS 2 ``.msg`` definition: one ``type name  # comment`` line per field."""
    width = max(len(f"{rt} {n}") for rt, n, _ in fields)
    lines = [f"# {title}"]
    lines += [f"{f'{rt} {n}':<{width}}  # {c}" for rt, n, c in fields]
    return "\n".join(lines) + "\n"


#: ROS 2 message definition of ``puncture_rt/msg/Sample`` (what Foxglove and `mcap cat` decode).
SCHEMA_NAME: Final = "puncture_rt/msg/Sample"
ROS2MSG: Final[str] = _msg_text(
    f"puncture_rt/msg/Sample, schema version {SCHEMA_VERSION}: one loop tick of puncture-rt",
    [(rt, n, c) for n, _, rt, c in MSG_FIELDS] + [("string", "phase_name", "phase name (same as phase, for viewers)")],
)

#: ROS 2 message definition of ``puncture_rt/msg/Event`` (lifecycle transitions, faults, phases).
EVENT_SCHEMA_NAME: Final = "puncture_rt/msg/Event"
EVENT_ROS2MSG: Final[str] = _msg_text(
    f"puncture_rt/msg/Event, schema version {SCHEMA_VERSION}: a lifecycle event of puncture-rt",
    [
        ("int64", "t_ns", "event time, ns since run start (monotonic)"),
        ("uint64", "seq", "tick index at the event (the Sample's seq)"),
        ("string", "kind", "event kind: transition, fault, phase_end, overrun, ..."),
        ("string", "detail_json", "the event's detail as a JSON object, e.g. {\"from\":\"armed\",\"to\":\"running\"}"),
    ],
)

CDR_HEADER: Final = b"\x00\x01\x00\x00"  # CDR little-endian, no options


def _check_layout() -> None:
    # The packed numpy layout must equal CDR alignment of the .msg's fields, and the padding the
    # dtype names must be exactly what CDR puts before the phase_name string's 4-byte length;
    # fail at import if someone reorders.
    off = 0
    fields = SAMPLE_DTYPE.fields
    assert fields is not None
    for name, _, _, _ in MSG_FIELDS:
        size = fields[name][0].itemsize
        off = (off + size - 1) // size * size
        if fields[name][1] != off:
            raise AssertionError(f"sample field {name} breaks CDR alignment")
        off += size
    if (off + 3) // 4 * 4 != SAMPLE_DTYPE.itemsize:
        raise AssertionError("the hidden fields must be CDR's alignment padding before the trailing string")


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


def encode_event_cdr(t_ns: int, seq: int, kind: str, detail_json: str) -> bytes:
    """CDR encoding of one ``puncture_rt/msg/Event`` (:data:`EVENT_ROS2MSG`)."""
    body = int(t_ns).to_bytes(8, "little", signed=True) + int(seq).to_bytes(8, "little", signed=False)
    body += cdr_string(kind)
    body += b"\x00" * (-len(body) % 4)  # the next string's uint32 length is 4-byte aligned
    body += cdr_string(detail_json)
    return CDR_HEADER + body


def decode_event_cdr(data: bytes | memoryview, *, seq_signed: bool = False) -> tuple[int, int, str, str]:
    """Decode one ``puncture_rt/msg/Event`` CDR message into (t_ns, seq, kind, detail_json).

    ``seq_signed``: the message is of schema version 2, whose ``seq`` was int64
    (:func:`event_seq_signed` of the file's definition).

    Raises
    ------
    ValueError
        The message is shorter than its strings say.
    """
    body = bytes(memoryview(data)[4:])
    t_ns = int.from_bytes(body[0:8], "little", signed=True)
    seq = int.from_bytes(body[8:16], "little", signed=seq_signed)
    pos = 16
    out: list[str] = []
    for _ in range(2):
        pos += -pos % 4
        n = int.from_bytes(body[pos:pos + 4], "little")
        if n < 1 or pos + 4 + n > len(body):
            raise ValueError("event message is truncated")
        out.append(body[pos + 4:pos + 4 + n - 1].decode())
        pos += 4 + n
    return t_ns, seq, out[0], out[1]
