"""The results table of a sweep: one row per run, written as Parquet or CSV.

A row holds the run's index, controller, seed, every swept key (by its dotted name), the
M̃ it ran with, the metrics of :class:`~puncture_rt.apps.sweep.runner.Outcome`, the fault and
the code's git version. The wall time is left out of the rows on purpose: a row depends
only on the inputs and the code, so two engines (process pool, Ray) give equal tables.
"""

from __future__ import annotations

import csv
import math
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from puncture_rt.core.errors import RecordingError
from puncture_rt.core.output import atomic_output
from puncture_rt.apps.sweep.runner import Outcome, Task

#: Metric columns, in order (names and units as in Outcome).
METRIC_COLUMNS: tuple[str, ...] = ("force_rmse_uN", "force_max_uN", "position_rmse_um", "u_hf_rms_V",
                                   "fault", "fault_t_s", "ran_s", "planned_s", "error")
Row = dict[str, Any]


def git_version() -> str:
    """``<package version>+<git describe --always --dirty>`` of the installed source, or the version alone."""
    from puncture_rt import __version__

    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=12"], cwd=here,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return __version__
    desc = out.stdout.strip()
    return f"{__version__}+{desc}" if out.returncode == 0 and desc else __version__


def rows(tasks: Sequence[Task], outcomes: Sequence[Outcome], points: Sequence[Mapping[str, Any]],
         version: str) -> list[Row]:
    """One row per run (tasks, outcomes and points in the same order)."""
    out: list[Row] = []
    for task, o, point in zip(tasks, outcomes, points, strict=True):
        row: Row = {"run": task.key, "controller": o.controller, "seed": o.seed}
        row.update({k: point[k] for k in point})
        row["M_tilde"] = o.m_tilde
        row.update({c: getattr(o, c) for c in METRIC_COLUMNS})
        row["git_version"] = version
        out.append(row)
    return out


def _column_kind(values: Sequence[Any]) -> str:
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return "bool"
    if all(isinstance(v, int) and not isinstance(v, bool) for v in present) and present:
        return "int"
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return "float"
    return "str"


def _normalized(table: Sequence[Row]) -> tuple[list[str], dict[str, str], list[Row]]:
    cols = list(table[0]) if table else []
    kinds = {c: _column_kind([r.get(c) for r in table]) for c in cols}
    norm = []
    for r in table:
        n: Row = {}
        for c in cols:
            v = r.get(c)
            if v is None:
                n[c] = None
            elif kinds[c] == "float":
                n[c] = float(v)
            elif kinds[c] == "str":
                n[c] = str(v)
            else:
                n[c] = v
        norm.append(n)
    return cols, kinds, norm


def write_table(path: Path, table: Sequence[Row], metadata: Mapping[str, str], *, force: bool = False,
                inputs: Sequence[str | Path | None] = ()) -> str:
    """Write the rows to ``path`` (``.parquet`` or ``.csv``) by the output policy; returns the format.

    Never onto one of ``inputs``, an existing file only with ``force``, and through a
    temporary file (:func:`~puncture_rt.core.output.atomic_output`).

    Raises
    ------
    RecordingError
        The format is unknown or pyarrow is missing for Parquet.
    OutputError, WriteFailedError
        The policy refuses ``path``, or writing it failed (no partial file is left).
    """
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("parquet", "csv"):
        raise RecordingError(path=path, reason="results go to a .parquet or .csv file")
    cols, kinds, norm = _normalized(table)
    if fmt == "parquet":
        _pyarrow(path)
    with atomic_output(path, force=force, inputs=inputs) as tmp:
        if fmt == "parquet":
            _write_parquet(tmp, cols, kinds, norm, metadata)
        else:
            with tmp.open("w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(cols)
                for r in norm:
                    w.writerow(["" if r[c] is None else repr(r[c]) if isinstance(r[c], float) else r[c]
                                for c in cols])
    return fmt


def _pyarrow(path: Path) -> None:
    """RecordingError naming ``path`` when pyarrow is missing (checked before a file is created)."""
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        raise RecordingError(path=path, reason="Parquet needs pyarrow (pip install 'puncture-rt[sweep]'), "
                                               "or write a .csv") from None


def _write_parquet(path: Path, cols: list[str], kinds: dict[str, str], norm: list[Row],
                   metadata: Mapping[str, str]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    types = {"bool": pa.bool_(), "int": pa.int64(), "float": pa.float64(), "str": pa.string()}
    schema = pa.schema([pa.field(c, types[kinds[c]]) for c in cols],
                       metadata={k.encode(): v.encode() for k, v in metadata.items()})
    pq.write_table(pa.Table.from_pylist(norm, schema=schema), path)


def read_table(path: Path) -> list[Row]:
    """The rows of a results file written by :func:`write_table` (Parquet: pyarrow needed)."""
    if path.suffix.lower() == ".parquet":
        import pyarrow.parquet as pq

        return list(pq.read_table(path).to_pylist())
    with path.open(newline="") as fh:
        return [dict(r) for r in csv.DictReader(fh)]


def throughput(outcomes: Sequence[Outcome], wall_s: float) -> float:
    """Simulated seconds (under control) per wall-clock second of the whole sweep."""
    return sum(o.ran_s for o in outcomes) / wall_s if wall_s > 0 else math.nan
