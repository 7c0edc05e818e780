"""``replay metrics``: tracking metrics of a recorded run (same numbers as ``simulate``)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from puncture_rt.analysis.metrics import running_samples, summarize
from puncture_rt.analysis.session import SessionSummary, session_summary
from puncture_rt.config.scenario import Scenario
from puncture_rt.recording.reader import Recording, read_ours
from puncture_rt.replay.info import config_summary
from puncture_rt.telemetry.status import state_name


def run_identity(rec: Recording) -> dict[str, Any]:
    """Controller, scenario, rig, final state and fault of a recording.

    From metadata ``"summary"`` (what the run itself reported) where present, else from
    metadata ``"run"``'s config; the final state of a file without a summary (cut short)
    is the last sample's lifecycle state.
    """
    done = rec.metadata.get("summary") or {}
    cfg = config_summary(rec)
    last_state = state_name(int(rec.samples["state"][-1])) if len(rec.samples) else None
    return {
        "controller": done.get("controller") or cfg["controller"],
        "scenario": done.get("scenario") or cfg["scenario"],
        "rig": done.get("rig") or cfg["rig_name"],
        "final_state": done.get("final_state") or last_state,
        "fault": done.get("fault"),
        "samples_recorded": int(len(rec.samples)),
    }


def metrics(
    path: str | Path, *, position_window: dict[str, tuple[float, float]] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """RMSE and MAX of force (µN, mN) and position (µm) errors of a recording.

    Parameters
    ----------
    path
        The ``.mcap`` recording.
    position_window
        Optional named time windows, s (see :func:`puncture_rt.analysis.metrics.summarize`).
    progress
        Called with (bytes read, file size) while reading.

    Returns
    -------
    dict
        JSON-ready: :func:`~puncture_rt.analysis.metrics.summarize`'s result plus
        :func:`run_identity` (``controller``, ``scenario``, ``rig``, ``final_state``,
        ``fault``, ``samples_recorded``), ``"path"``, ``"truncated"`` and ``"warning"``.

    Raises
    ------
    RecordingError
        The file cannot be read.
    """
    return recording_metrics(read_ours(path, progress=progress), path, position_window=position_window)


def _scenario(rec: Recording) -> Scenario | None:
    """The recorded run's scenario (metadata ``"run"``'s config), or None when it is missing or unreadable."""
    run_meta = rec.metadata.get("run", {})
    cfg = run_meta.get("config", {}) if isinstance(run_meta, dict) else {}
    run = cfg.get("run") if isinstance(cfg, dict) else None
    raw = run.get("scenario") if isinstance(run, dict) else None
    if not isinstance(raw, dict):
        return None
    try:
        return Scenario.model_validate(raw)
    except ValueError:  # an older or foreign file: no per-embryo summary, the metrics still stand
        return None


def recording_session(path: str | Path) -> SessionSummary | None:
    """The per-embryo summary of a recording (None when its scenario is not a puncture session)."""
    rec = read_ours(path)
    scenario = _scenario(rec)
    if scenario is None:
        return None
    phases = summarize(running_samples(rec.samples), rec.phase_names)["phases"]
    return session_summary(rec.samples, rec.phase_names, scenario, phases)


def recording_metrics(rec: Recording, path: str | Path, *,
                      position_window: dict[str, tuple[float, float]] | None = None) -> dict[str, Any]:
    """:func:`metrics` of a recording already read (``path``: where it came from, for the result)."""
    out = summarize(running_samples(rec.samples), rec.phase_names, position_window=position_window)
    scenario = _scenario(rec)
    session = None if scenario is None else session_summary(rec.samples, rec.phase_names, scenario, out["phases"])
    out["session"] = None if session is None else session.model_dump(mode="python")
    out.update(run_identity(rec))
    out["path"] = str(path)
    out["truncated"] = rec.truncated
    out["warning"] = rec.warning
    return out
