"""``replay metrics``: tracking metrics of a recorded run (same numbers as ``simulate``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from puncture_rt.analysis.metrics import running_samples, summarize
from puncture_rt.recording.reader import read_recording


def metrics(
    path: str | Path, *, position_window: dict[str, tuple[float, float]] | None = None
) -> dict[str, Any]:
    """RMSE and MAX of force (µN, mN) and position (µm) errors of a recording.

    Parameters
    ----------
    path
        The ``.mcap`` recording.
    position_window
        Optional named time windows, s (see :func:`puncture_rt.analysis.metrics.summarize`).

    Returns
    -------
    dict
        JSON-ready: :func:`~puncture_rt.analysis.metrics.summarize`'s result plus
        ``"path"``, ``"truncated"`` and ``"warning"``.

    Raises
    ------
    RecordingError
        The file cannot be read.
    """
    rec = read_recording(path)
    out = summarize(running_samples(rec.samples), rec.phase_names, position_window=position_window)
    out["path"] = str(path)
    out["truncated"] = rec.truncated
    out["warning"] = rec.warning
    return out
