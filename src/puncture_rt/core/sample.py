"""The sample record, defined once: the ring's record, the MCAP message body and the Zenoh batch.

One numpy structured dtype. Field names follow ROS 2's rule ``^[a-z](?:_?[a-z0-9]+)*$``;
each field's unit is in its name's suffix (``_un`` µN, ``_um`` µm, ``_v`` V, ``_ns``,
``_s``) and, spelled out, in the ``.msg`` comment that :mod:`puncture_rt.recording.schema`
generates from :data:`FIELDS`. The layout is CDR's (8-byte fields first, then 1-byte
fields), so the packed bytes are the CDR body (see that module).

It lives on the lowest floor because the tick writes it, the ring carries it, and the
recorder, the telemetry and the analysis read it.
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
    ("state", "u1", "uint8", "lifecycle state (puncture_rt.core.lifecycle.State)"),
    ("flags", "u1", "uint8", "bit0 x_valid, bit1 f_valid, bit2 read_error, bit3 write_error, bit4 limited"),
    ("pad", "u1", "uint8", "layout padding, 0: not in the .msg (CDR aligns the phase_name string to 4 bytes)"),
)

SAMPLE_DTYPE: Final[np.dtype] = np.dtype([(n, t) for n, t, _, _ in FIELDS])
FIELD_NAMES: Final[tuple[str, ...]] = tuple(n for n, _, _, _ in FIELDS)
#: The unit of each field, as a user reads it ("" for counts, indices and dimensionless values):
#: the column headers of ``replay export`` and the axis labels of plots.
FIELD_UNITS: Final[dict[str, str]] = {
    "seq": "", "t_ns": "ns", "lateness_ns": "ns", "t_s": "s", "x_um": "µm", "f_un": "µN", "x_ref_um": "µm",
    "f_ref_un": "µN", "u_v": "V", "u_raw_v": "V", "s": "", "sigma": "", "k_hat": "µm/s²", "h_hat": "µm/s²",
    "xi": "µm/s²", "k_f": "", "phase": "", "state": "", "flags": "", "pad": "",
}
#: Fields a user never needs to see (layout padding): left out of the ``.msg`` (so of every
#: MCAP tool and Foxglove view), of exports and of echoes. The byte stays in the record: the
#: 16 eight-byte and 3 one-byte fields end at 131, and the ``phase_name`` string's uint32
#: length that follows in CDR is 4-byte aligned, so CDR itself puts one padding byte there;
#: keeping it in the dtype is what lets the ring's, the Zenoh batch's and the recording's
#: records be the same 132 bytes (recording/schema.py checks it at import).
HIDDEN_FIELDS: Final[frozenset[str]] = frozenset({"pad"})

FLAG_X_VALID: Final = 1
FLAG_F_VALID: Final = 2
FLAG_READ_ERROR: Final = 4
FLAG_WRITE_ERROR: Final = 8
FLAG_LIMITED: Final = 16

#: Version of the recorded schemas (Sample and Event), stored in metadata ``"run"`` as ``schema_version``.
#: 1: field names with upper-case unit letters (f_uN, u_V, H_hat, Xi, ...), up to 0.1.0
#: before the ROS 2 rename; 2: ROS 2-valid names, unit in the comment; 3: ``pad`` left out of
#: the Sample ``.msg`` (CDR's alignment keeps the byte) and the Event's ``seq`` uint64 like the
#: Sample's (it was int64). The bytes of a sample are the same in all three, so an older file
#: is read by renaming its fields; an older event's seq is read as the int64 it was.
SCHEMA_VERSION: Final = 3
#: version-1 name -> current name, for reading old recordings
LEGACY_NAMES: Final[dict[str, str]] = {
    "f_uN": "f_un", "f_ref_uN": "f_ref_un", "u_V": "u_v", "u_raw_V": "u_raw_v", "H_hat": "h_hat", "Xi": "xi",
}


if set(FIELD_UNITS) != set(FIELD_NAMES):  # fail at import if a field is added without its unit
    raise AssertionError("FIELD_UNITS must name every sample field")
