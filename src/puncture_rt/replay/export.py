"""``replay export``: a recording as CSV (one row per sample, streamed)."""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path
from typing import Any


from puncture_rt.core.lifecycle import state_name
from puncture_rt.core.output import atomic_output
from puncture_rt.core.sample import FIELD_NAMES, FIELD_UNITS, HIDDEN_FIELDS
from puncture_rt.recording.reader import read_ours

_BLOCK = 4096
#: the exported sample fields, in record order (layout padding left out)
COLUMNS: tuple[str, ...] = tuple(n for n in FIELD_NAMES if n not in HIDDEN_FIELDS)
_STATE = COLUMNS.index("state")


def column_header(name: str) -> str:
    """A CSV column title: the field name with its unit, ``f_un [µN]`` (a unitless field: the bare name)."""
    unit = FIELD_UNITS.get(name, "")
    return f"{name} [{unit}]" if unit else name


def export_csv(path: str | Path, out: str | Path, *, read_progress: Callable[[int, int], None] | None = None,
               write_progress: Callable[[int, int], None] | None = None, force: bool = False) -> dict[str, Any]:
    """Write every sample of a recording to a CSV file.

    The header row is the sample field names with their units (``seq``, ``t_ns [ns]``, ...,
    ``f_un [µN]``, ..., ``flags``; the layout padding ``pad`` is left out) plus
    ``phase_name``. ``state`` is the lifecycle state's name (``running``, ``fault``, ...),
    not its number. Rows are written in blocks, so memory does not grow with the file.
    Floats are written with ``repr`` precision (round-trip exact); lines end with LF
    (``\n``), as Unix tools and pandas expect, on every platform.

    Parameters
    ----------
    path
        The ``.mcap`` recording.
    out
        The CSV file to write.
    read_progress, write_progress
        Called with (bytes read, file size) while reading and (rows written, rows) while writing.
    force
        Replace an existing ``out`` (never the recording; see :mod:`puncture_rt.core.output`).

    Returns
    -------
    dict
        JSON-ready: ``{"path", "out", "rows", "columns", "truncated", "warning"}``.

    Raises
    ------
    RecordingError
        The recording cannot be read.
    OutputError, WriteFailedError
        ``out`` is refused by the output policy, or writing it failed (no partial file is left).
    """
    rec = read_ours(path, progress=read_progress)
    s = rec.samples
    names = list(rec.phase_names)
    header = [*(column_header(n) for n in COLUMNS), "phase_name"]
    with atomic_output(out, force=force, inputs=[path]) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        for a in range(0, len(s), _BLOCK):
            block = s[a:a + _BLOCK]
            cols = [block[name].tolist() for name in COLUMNS]
            cols[_STATE] = [state_name(v) for v in cols[_STATE]]
            phase = block["phase"].tolist()
            cols.append([names[p] if p < len(names) else f"phase{p}" for p in phase])
            w.writerows(zip(*cols))
            if write_progress is not None:
                write_progress(a + len(block), len(s))
    return {
        "path": str(path),
        "out": str(out),
        "rows": int(len(s)),
        "columns": header,
        "truncated": rec.truncated,
        "warning": rec.warning,
    }


__all__ = ["COLUMNS", "column_header", "export_csv"]
