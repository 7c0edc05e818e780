"""``replay compare``: two recordings' tracking metrics side by side, and one figure of both."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.recording.reader import read_ours
from puncture_rt.replay.metrics import recording_metrics


@dataclass(frozen=True)
class Comparison:
    """The metrics of recordings A and B (each :func:`~puncture_rt.replay.metrics.metrics`'s result)."""

    a: dict[str, Any]
    b: dict[str, Any]
    samples_a: np.ndarray
    samples_b: np.ndarray

    def delta(self) -> dict[str, dict[str, float | None]]:
        """B − A of force and position RMSE and MAX per phase both have (µN, µm); None where one is missing."""
        out: dict[str, dict[str, float | None]] = {}
        rows_a, rows_b = _rows(self.a), _rows(self.b)
        for name in [n for n in rows_a if n in rows_b]:
            cells: dict[str, float | None] = {}
            for group, key in (("force", "rmse_uN"), ("force", "max_uN"), ("position", "rmse_um"),
                               ("position", "max_um")):
                va = (rows_a[name].get(group) or {}).get(key)
                vb = (rows_b[name].get(group) or {}).get(key)
                ok = isinstance(va, float | int) and isinstance(vb, float | int)
                cells[f"{group}_{key}"] = float(vb) - float(va) if ok else None  # type: ignore[arg-type]
            out[name] = cells
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``{"a": metrics, "b": metrics, "delta_b_minus_a": {phase: {...}}}``."""
        return {"a": self.a, "b": self.b, "delta_b_minus_a": self.delta()}


def _rows(summary: dict[str, Any]) -> dict[str, dict[str, Any]]:
    rows: dict[str, dict[str, Any]] = {"overall": summary.get("overall") or {}}
    rows.update(summary.get("phases") or {})
    return rows


def compare(path_a: str | Path, path_b: str | Path) -> Comparison:
    """Read two recordings and compute both metrics (the numbers ``replay metrics`` prints).

    Raises
    ------
    RecordingError
        Either file cannot be read.
    """
    rec_a, rec_b = read_ours(path_a), read_ours(path_b)  # a foreign file is refused, as by every replay command
    return Comparison(recording_metrics(rec_a, path_a), recording_metrics(rec_b, path_b), rec_a.samples,
                      rec_b.samples)


def plot_comparison(cmp: Comparison, out: str | Path, *, force: bool = False) -> None:
    """Force, force error and position of A and B on one figure (PNG).

    Raises
    ------
    PlotUnavailableError
        matplotlib is not installed.
    RecordingError
        The PNG cannot be written.
    """
    from puncture_rt.replay.plot import plot_overlay

    label_a = f"A: {Path(cmp.a['path']).name} ({cmp.a.get('controller')})"
    label_b = f"B: {Path(cmp.b['path']).name} ({cmp.b.get('controller')})"
    plot_overlay([(cmp.samples_a, label_a), (cmp.samples_b, label_b)], out, title="A vs B", force=force,
                 inputs=[cmp.a["path"], cmp.b["path"]])


__all__ = ["Comparison", "compare", "plot_comparison"]
