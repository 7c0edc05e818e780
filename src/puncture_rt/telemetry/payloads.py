"""Telemetry payload encoding.

Samples batch (``puncture/<rig>/samples``, encoding ``application/octet-stream;puncture-samples-v1``)
-----------------------------------------------------------------------------------------------
One UTF-8 JSON header line, a single ``\\n`` byte, then ``count`` raw records::

    {"v": 1, "first_seq": 1200, "count": 100, "itemsize": 132,
     "dtype": [["seq", "<u8"], ["t_ns", "<i8"], ...], "phase_names": ["approach", ...]}\\n
    <count * itemsize bytes: little-endian packed records of SAMPLE_DTYPE>

The header's ``dtype`` lists the fields in order with numpy type strings (``<u8`` = uint64 LE,
``<i8`` int64, ``<f8`` float64, ``|u1`` uint8); fields are packed without padding, so a reader in
any language can compute the offsets from the list. ``seq`` of record ``i`` is ``first_seq + i``
(a batch is always contiguous); a subscriber that sees ``first_seq`` ahead of the next expected
seq has lost the difference. ``phase`` indexes ``phase_names``.

Status, events and info are UTF-8 JSON objects (``application/json``); their JSON Schemas
are in :mod:`puncture_rt.telemetry.schemas` and ``docs/schemas/``. An event is flat: the
recorded event's ``detail`` fields sit beside ``kind``, ``t_ns`` and ``seq``
(:func:`flatten_event`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any, Final

import numpy as np

from puncture_rt.core.errors import PunctureError
from puncture_rt.core.sample import HIDDEN_FIELDS, SAMPLE_DTYPE

#: Version of the samples batch layout (header field ``v``).
SAMPLES_LAYOUT_VERSION: Final = 1
#: Zenoh encoding string of a samples batch.
SAMPLES_ENCODING: Final = "application/octet-stream;puncture-samples-v1"
JSON_ENCODING: Final = "application/json"


class PayloadError(PunctureError, ValueError):
    """A telemetry payload cannot be decoded.

    Parameters
    ----------
    key
        Key expression the payload arrived on (or ``"<payload>"``).
    reason
        What is wrong with it.
    """

    exit_code = 2

    def __init__(self, *, key: str, reason: str) -> None:
        self.key = key
        self.reason = reason
        super().__init__(f"{key}: {reason}")


@dataclass(frozen=True)
class SampleBatch:
    """A decoded samples batch.

    Attributes
    ----------
    first_seq
        ``seq`` of the first record.
    records
        SAMPLE_DTYPE array (read-only view on the payload bytes, or a copy).
    phase_names
        Names indexed by the ``phase`` field.
    """

    first_seq: int
    records: np.ndarray
    phase_names: tuple[str, ...]

    @property
    def count(self) -> int:
        """Number of records."""
        return int(self.records.shape[0])


def dtype_descr(dtype: np.dtype = SAMPLE_DTYPE) -> list[list[str]]:
    """``[[name, numpy type string], ...]`` of a structured dtype, in field order."""
    fields = dtype.fields
    if dtype.names is None or fields is None:
        raise PayloadError(key="<payload>", reason=f"{dtype} is not a structured dtype")
    return [[n, fields[n][0].str] for n in dtype.names]


def encode_samples(records: np.ndarray, phase_names: list[str] | tuple[str, ...]) -> bytes:
    """Encode one contiguous block of records as a samples batch.

    Parameters
    ----------
    records
        SAMPLE_DTYPE array whose ``seq`` runs ``first, first+1, ...``.
    phase_names
        Phase names indexed by the ``phase`` field.

    Raises
    ------
    PayloadError
        If the dtype differs from SAMPLE_DTYPE or the block is empty or not contiguous.
    """
    if records.dtype != SAMPLE_DTYPE:
        raise PayloadError(key="<payload>", reason=f"records have dtype {records.dtype}, expected SAMPLE_DTYPE")
    n = int(records.shape[0])
    if n == 0:
        raise PayloadError(key="<payload>", reason="empty batch")
    first = int(records["seq"][0])
    if int(records["seq"][-1]) - first != n - 1:
        raise PayloadError(key="<payload>", reason="batch seq is not contiguous")
    header = {
        "v": SAMPLES_LAYOUT_VERSION,
        "first_seq": first,
        "count": n,
        "itemsize": SAMPLE_DTYPE.itemsize,
        "dtype": dtype_descr(),
        "phase_names": list(phase_names),
    }
    return json.dumps(header, separators=(",", ":")).encode() + b"\n" + np.ascontiguousarray(records).tobytes()


def decode_samples(data: bytes | bytearray | memoryview, *, key: str = "<payload>") -> SampleBatch:
    """Decode a samples batch.

    The header's dtype is honoured, so a batch from a build with extra fields still decodes
    (into that dtype); records are a read-only view on ``data``.

    Raises
    ------
    PayloadError
        On a missing header line, bad JSON, or a body of the wrong size.
    """
    buf = bytes(data)
    nl = buf.find(b"\n")
    if nl < 0:
        raise PayloadError(key=key, reason="samples batch has no header line")
    try:
        header = json.loads(buf[:nl])
        first = int(header["first_seq"])
        count = int(header["count"])
        dtype = np.dtype([(str(n), str(t)) for n, t in header["dtype"]])
        names = tuple(str(p) for p in header.get("phase_names", ()))
    except (ValueError, KeyError, TypeError) as exc:
        raise PayloadError(key=key, reason=f"bad samples header: {exc}") from exc
    body = memoryview(buf)[nl + 1:]
    if len(body) != count * dtype.itemsize:
        raise PayloadError(
            key=key, reason=f"body is {len(body)} bytes, header says {count} x {dtype.itemsize}"
        )
    records = np.frombuffer(body, dtype=dtype, count=count)
    return SampleBatch(first_seq=first, records=records, phase_names=names)


def _json_default(obj: object) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Enum):
        return obj.value
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    if hasattr(obj, "model_dump"):  # pydantic models (resolved config)
        return obj.model_dump(mode="json")
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def _finite(obj: Any) -> Any:
    # JSON has no NaN/inf: map them to null so any JSON parser reads the payload.
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def encode_json(obj: dict[str, Any]) -> bytes:
    """Encode a status/event/info dict as UTF-8 JSON (NaN and inf become ``null``)."""
    plain = json.loads(json.dumps(obj, default=_json_default))
    return json.dumps(_finite(plain), separators=(",", ":"), allow_nan=False).encode()


def decode_json(data: bytes | bytearray | memoryview, *, key: str = "<payload>") -> dict[str, Any]:
    """Decode a JSON object payload.

    Raises
    ------
    PayloadError
        If the payload is not UTF-8 JSON or not an object.
    """
    try:
        obj = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise PayloadError(key=key, reason=f"not JSON: {exc}") from exc
    if not isinstance(obj, dict):
        raise PayloadError(key=key, reason=f"expected a JSON object, got {type(obj).__name__}")
    return obj


def flatten_event(event: dict[str, Any]) -> dict[str, Any]:
    """An event as it goes on the wire: the ``detail`` object's fields lifted beside ``kind``.

    ``{"kind": "transition", "t_ns": 5, "seq": 0, "detail": {"from": "armed", "to": "running"}}``
    becomes ``{"kind": "transition", "t_ns": 5, "seq": 0, "from": "armed", "to": "running"}``.
    A detail field whose name is taken by a different top-level value stays under ``detail``.
    """
    out = {k: v for k, v in event.items() if k != "detail"}
    detail = event.get("detail")
    if not isinstance(detail, dict):
        if detail is not None:
            out["detail"] = detail
        return out
    rest: dict[str, Any] = {}
    for k, v in detail.items():
        if k in out and out[k] != v:
            rest[k] = v
        else:
            out[k] = v
    if rest:
        out["detail"] = rest
    return out


def records_to_dicts(records: np.ndarray, phase_names: tuple[str, ...] | list[str]) -> list[dict[str, Any]]:
    """Records as plain dicts (for ``--json`` output), with ``phase_name`` added."""
    assert records.dtype.names is not None
    names = records.dtype.names
    out = []
    for row in records.tolist():
        d = {n: v for n, v in zip(names, row) if n not in HIDDEN_FIELDS}  # not the layout padding
        ph = d.get("phase")
        d["phase_name"] = phase_names[ph] if isinstance(ph, int) and 0 <= ph < len(phase_names) else None
        out.append(_finite(d))
    return out
